"""Scoring a model on a dataset split: per-view metrics and their tables.

  model = jaxsc.load_model("runs/trinary/model_best.npz")
  rows = evaluation.evaluate_views(model, "data/mugs", split="test")
  means = evaluation.mean_view_metrics(rows)
  print(report.summary_table({"trinary": means}))

A view is what `data.pipeline.evaluation_dataset` yields: the input cloud in
the net frame (with Algorithm 1's noise, as the official evaluation, and
resampled to the model's input size, both seeded per view) and every uniform
query point in the net cube with its label (0 free, 1 occupied, 2 uncertain).
For each view:

  * point metrics (`metrics.view_metrics`): IoU, precision, recall and F1
    of the occupied and the uncertain region, and the grasp risks GCR, GMR,
    GER, from the method's rule at the query points
    (`Method.regions`); rules that compare with a per-view "mean"
    (gradient norm, variance) take it over the API's dense reference grid,
    as the meshes do, so points and meshes agree;
  * Chamfer-L1 of the occupied mesh, extracted as `Model.complete` does
    (`Model.region_grids`, `completion.region_meshes`), against the ground-truth
    mesh rebuilt from the manifest's source; both are in the view's net
    frame and normalised by the ground truth's bounding box
    (`metrics.chamfer_l1`);
  * Chamfer-L1 of the uncertain region's mesh (as `complete` filters it)
    against the true region's mesh, rebuilt on a grid the way the labels
    were made (`uncertain_truth.UncertainTruth`), normalised by the same
    object box; NaN where the view has no true uncertain region.

An empty prediction scores as the failure it is (`metrics`' docstring):
IoU, precision, recall 0, CD `metrics.EMPTY_CHAMFER`; each row says how
many query points each region predicts, so reports count empty ones.

Values are fractions (CD in ground-truth extents); `report.summary_table`
prints percent and CD x100.

Threshold sweeps over the same views are in `jaxsc.evaluation.sweeps`.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import NamedTuple

import numpy as np
import trimesh

from jaxsc import completion
from jaxsc.completion import carving, methods
from jaxsc.completion import settings as settings_lib
from jaxsc.data import augment as augment_lib
from jaxsc.data import dataset as dataset_lib
from jaxsc.data import generation, objects, pipeline
from jaxsc.evaluation import bootstrap, metrics, uncertain_truth
from jaxsc.geometry import cameras, frames
from jaxsc.meshing import chunks
from jaxsc.types import PointCloud

# Short protocol names of the command line, and the dataset's own.
PROTOCOLS = {"view": "novel_view", "instance": "novel_instance",
             "novel_view": "novel_view", "novel_instance": "novel_instance"}


def protocol_name(protocol: str) -> str:
  """The dataset's protocol name of "view", "instance" or a full name."""
  if protocol not in PROTOCOLS:
    raise ValueError(f"protocol must be one of {sorted(PROTOCOLS)}, got "
                     f"{protocol!r}")
  return PROTOCOLS[protocol]


def pipeline_config(model: completion.Model, *, augment: bool = True,
                    seed: int = 0) -> pipeline.PipelineConfig:
  """The evaluation inputs a model was trained on: its size and padding."""
  return pipeline.PipelineConfig(
    batch_size=1, num_points=model.num_points, padding=model.padding,
    trinary=True, augment=augment_lib.AugmentConfig() if augment else None,
    seed=seed)


# Which views of a split to use: every one, or those drawn from one of the
# dataset's two view distributions (`DatasetConfig.view`, uniform over the
# upper hemisphere as the paper's; `DatasetConfig.hidden_view`, from the
# side opposite the handle).
VIEW_DISTRIBUTIONS = ("all", "uniform", "hidden")


def split_positions(root: str, protocol: str, split: str,
                    distribution: str = "all",
                    objects: str | None = None) -> np.ndarray:
  """Positions, in the split's order, of its views from `distribution`.

  Args:
    root: the dataset directory.
    protocol: "view", "instance" or a full protocol name.
    split: "train", "val" or "test".
    distribution: one of `VIEW_DISTRIBUTIONS`.
    objects: keep only the views of the objects of this novel-instance
      split ("train", "val", "test"), or None for every object. With the
      novel-view protocol, "train" gives new views of the objects that a
      novel-instance model was trained on.

  Returns:
    `(k,)` int64 positions into the split's views, ascending.
  """
  if distribution not in VIEW_DISTRIBUTIONS:
    raise ValueError(f"distribution must be one of {VIEW_DISTRIBUTIONS}, "
                     f"got {distribution!r}")
  if objects is not None and objects not in dataset_lib.SPLITS:
    raise ValueError(f"objects must be None or one of {dataset_lib.SPLITS}, "
                     f"got {objects!r}")
  dataset = dataset_lib.Dataset(root)
  indices = dataset.split(protocol_name(protocol), split)
  keep = np.ones(len(indices), bool)
  if objects is not None:
    owned = dataset.manifest["splits"]["novel_instance"][objects]["objects"]
    keep &= np.isin(indices // dataset.views_per_object, owned)
  if distribution != "all":
    hidden = np.array([generation.drawn_hidden(dataset.config, int(i))
                       for i in indices], bool)
    keep &= hidden if distribution == "hidden" else ~hidden
  return np.flatnonzero(keep)


def select_views(num_views: int, max_views: int | None) -> np.ndarray:
  """Positions of at most `max_views` views, evenly spread over the split.

  Spreading (rather than the first ones) covers as many objects as the
  budget allows, since a split lists each object's views together.

  Args:
    num_views: views in the split.
    max_views: the budget, or None for all.

  Returns:
    `(k,)` increasing int positions in `[0, num_views)`.
  """
  if max_views is not None and max_views < 1:
    raise ValueError(f"max_views must be None or >= 1, got {max_views}")
  if max_views is None or max_views >= num_views:
    return np.arange(num_views)
  return np.unique(np.round(np.linspace(0, num_views - 1, max_views))
                   ).astype(np.int64)


class GroundTruth:
  """Ground-truth meshes of a dataset's objects, each rebuilt once.

  Args:
    root: the dataset directory.
    cache_size: canonical meshes kept (a split lists an object's views
      together, so a few suffice).
  """

  def __init__(self, root: str, cache_size: int = 4):
    self.root = root
    self._sources = dataset_lib.read_manifest(root)["sources"]
    self._cache: collections.OrderedDict = collections.OrderedDict()
    self._cache_size = cache_size

  def canonical(self, obj: int) -> trimesh.Trimesh:
    """Object `obj`'s watertight mesh in its canonical frame."""
    if obj in self._cache:
      self._cache.move_to_end(obj)
      return self._cache[obj]
    try:
      mesh = objects.make_shape(self._sources[obj]).mesh
    except (ValueError, OSError) as err:
      raise dataset_lib.DatasetError(
        f"{self.root}: cannot rebuild object {obj}'s ground truth from "
        f"{self._sources[obj]} ({err})") from err
    self._cache[obj] = mesh
    if len(self._cache) > self._cache_size:
      self._cache.popitem(last=False)
    return mesh

  def net_mesh(self, element: Mapping) -> trimesh.Trimesh:
    """The object of an `evaluation_dataset` element in its net frame."""
    mesh = self.canonical(int(element["object"]))
    gravity = cameras.apply_transform(element["object_to_gravity"],
                                      mesh.vertices)
    vertices = frames.to_net(gravity, element["center"], element["scale"])
    return trimesh.Trimesh(vertices, mesh.faces, process=False)


@dataclasses.dataclass(frozen=True)
class ViewBatch:
  """Views stacked for one compiled call, padded to the batch size.

  Attributes:
    elements: the real views' `evaluation_dataset` elements, `k <= b`.
    cloud: `(b, n, 3)` net-frame inputs; rows past `k` repeat the last.
    queries: `(b, q, 3)` query points, each view's padded to the longest
      by repeating its last point.
    counts: `(k,)` each view's real number of queries.
  """

  elements: list
  cloud: PointCloud
  queries: np.ndarray
  counts: np.ndarray


def view_batches(root: str, protocol: str, split: str,
                 config: pipeline.PipelineConfig, *,
                 max_views: int | None = None, batch_size: int = 4,
                 max_queries: int | None = None,
                 distribution: str = "all",
                 objects: str | None = None) -> Iterator[ViewBatch]:
  """The views of a split in batches of `batch_size`.

  Args:
    root: the dataset directory.
    protocol: "view", "instance" or a full protocol name.
    split: "train", "val" or "test".
    config: see `pipeline_config`.
    max_views: evaluate at most this many views (`select_views`).
    batch_size: views per compiled call.
    max_queries: keep each view's first queries only (the stored order
      is random), or None for all.
    distribution: the views drawn from which view distribution
      (`split_positions`); `max_views` spreads over those.
    objects: only the views of this novel-instance split's objects
      (`split_positions`).

  Yields:
    `ViewBatch`es.
  """
  if not isinstance(batch_size, int) or batch_size < 1:
    raise ValueError(f"batch_size must be a positive integer, got "
                     f"{batch_size!r}")
  ds = pipeline.evaluation_dataset(root, protocol_name(protocol), split,
                                   config)
  candidates = split_positions(root, protocol, split, distribution, objects)
  positions = candidates[select_views(len(candidates), max_views)]
  for start in range(0, len(positions), batch_size):
    elements = [_truncate(ds[int(p)], max_queries)
                for p in positions[start:start + batch_size]]
    padded = elements + [elements[-1]] * (batch_size - len(elements))
    counts = np.array([len(e["labels"]) for e in elements])
    if not counts.all():
      empty = elements[int(np.argmin(counts))]["view"]
      raise ValueError(f"{root}: view {empty} has no query point in the "
                       "net cube")
    width = int(counts.max())
    queries = np.stack([np.pad(e["queries"], ((0, width - len(e["queries"])),
                                              (0, 0)), mode="edge")
                        for e in padded])
    yield ViewBatch(elements, PointCloud(
      points=np.stack([e["points"] for e in padded]),
      mask=np.stack([e["mask"] for e in padded])), queries, counts)


def _truncate(element: dict, max_queries: int | None) -> dict:
  if max_queries is None:
    return element
  return {**element, "queries": element["queries"][:max_queries],
          "labels": element["labels"][:max_queries],
          "handle": element["handle"][:max_queries]}


def query_outputs(model: completion.Model, fields: methods.RegionFields, state,
                  queries: np.ndarray):
  """A method's rule inputs (`RegionFields.outputs`) at query points.

  Args:
    model: the model.
    fields: its method's fields.
    state: `fields.prepare`'s result for the batch.
    queries: `(b, q, 3)` net-frame points.

  Returns:
    The outputs' pytree of numpy arrays, `(b, q, ...)`.
  """
  return chunks.query_in_chunks(
    lambda p: fields.outputs(model.params, state, p), queries,
    settings_lib.CHUNK_SIZE)


def evaluate_views(model: completion.Model, root: str, *,
                   protocol: str = "novel_view", split: str = "test",
                   method: str | None = None,
                   threshold: float | None = None,
                   uncertain_threshold: float | None = None,
                   resolution: int = 128, multires: bool = True,
                   chamfer: bool = True, chamfer_samples: int = 100_000,
                   uncertain_cells: int = 64, carve: bool = False,
                   max_views: int | None = None, batch_size: int = 4,
                   augment: bool = True, seed: int = 0,
                   distribution: str = "all",
                   objects: str | None = None,
                   truths: Truths | None = None,
                   progress: Callable[[int], None] | None = None
                   ) -> list[dict]:
  """Per-view metrics of a model and method on a dataset split.

  Args:
    model: the model.
    root: the dataset directory.
    protocol: "view", "instance" or a full protocol name.
    split: "train", "val" or "test".
    method: default the model's own.
    threshold: tau; default the model's tuned one.
    uncertain_threshold: tau_u; default the model's tuned one.
    resolution: voxels per axis of the mesh grid.
    multires: refine the grid near the surfaces only (as `complete`).
    chamfer: extract the meshes and score the occupied one; False skips
      the grid, leaving the point metrics.
    chamfer_samples: surface samples per mesh.
    uncertain_cells: grid nodes per object size of the true uncertain
      region's mesh; 0 skips the uncertain CD (NaN).
    carve: leave the space the camera saw as free out of the uncertain
      region, points and mesh (`completion.carving`, `jaxsc complete
      --carve`).
    max_views: at most this many views, evenly spread (`select_views`).
    batch_size: views per compiled call.
    augment: Algorithm 1's noise on the inputs.
    seed: seeds the inputs (with each view's index) and the sampling.
    distribution: only the views drawn from this view distribution
      (`split_positions`).
    objects: only the views of this novel-instance split's objects
      (`split_positions`).
    truths: the dataset's ground truths (`make_truths`), shared by the
      calls that score several models on the same views; default fresh
      ones.
    progress: called with the number of views done after each batch.

  Returns:
    One dict per view: `view`, `object`, `kind` and `tags` of its shape,
    `handle_view` ("hidden", "visible", "none"), `num_queries`,
    `num_uncertain` (ground-truth uncertain points),
    `num_predicted_occupied` and `num_predicted_uncertain` (predicted
    query points), the `metrics.view_metrics` and `metrics.handle_coverage`
    keys, `occupied/chamfer_l1`, `uncertain/chamfer_l1`, `occupied/faces`,
    `uncertain/faces` (NaN without `chamfer`) and `seconds`, plus the
    model id, method and thresholds.
  """
  settings = model.settings(method=method, threshold=threshold,
                            uncertain_threshold=uncertain_threshold,
                            resolution=resolution, multires=multires,
                            seed=seed,
                            carve=carve)
  if truths is None:
    truths = make_truths(root, chamfer, uncertain_cells)
  dataset = dataset_lib.Dataset(root)
  config = pipeline_config(model, augment=augment, seed=seed)
  rows = []
  for batch in view_batches(root, protocol, split, config,
                            max_views=max_views, batch_size=batch_size,
                            distribution=distribution, objects=objects):
    clock = time.perf_counter()
    if chamfer:
      encoded = grids = model.region_grids(batch.cloud, settings)
    else:
      encoded, grids = model.encode_views(batch.cloud, settings), None
    outputs = query_outputs(model, encoded.fields, encoded.state,
                            batch.queries)
    regions = methods.get(settings.method).regions(
      outputs, settings.threshold, settings.uncertain_threshold,
      encoded.reference)
    seconds = (time.perf_counter() - clock) / len(batch.elements)
    for i, element in enumerate(batch.elements):
      clock = time.perf_counter()
      count = int(batch.counts[i])
      params = dataset.object(int(element["object"])).meta.get("params")
      uncertain = regions.uncertain[i, :count]
      seen = camera_view(element) if settings.carve else None
      if seen is not None:
        uncertain = uncertain & ~carving.seen_free(seen,
                                                   batch.queries[i, :count])
      row = _point_row(model, settings, element,
                       regions.occupied[i, :count], uncertain, params or {})
      row.update(_mesh_row(model, settings, grids, i, element,
                           truths, chamfer_samples, seen))
      row["seconds"] = seconds + time.perf_counter() - clock
      rows.append(row)
    if progress is not None:
      progress(len(batch.elements))
  return rows


def mean_view_metrics(rows: Sequence[Mapping]) -> dict[str, float]:
  """Means over views of the metric columns ("region/name") of rows.

  Args:
    rows: `evaluate_views` rows.

  Returns:
    `metrics.mean_metrics` of the metric keys, NaN entries ignored.
  """
  return metrics.mean_metrics(metrics.metric_entries(rows))


def view_intervals(rows: Sequence[Mapping], samples: int = 1000,
                   seed: int = 0, by_object: bool = True
                   ) -> dict[str, bootstrap.Interval]:
  """`mean_view_metrics` with 95 % bootstrap intervals.

  The views of one object share its shape, so by default whole objects
  are resampled (every view of a drawn object with it): resampling single
  views would count eight views of one mug as eight independent draws.

  Args:
    rows: `evaluate_views` rows.
    samples: bootstrap resamples (0: means only).
    seed: seeds the resampling.
    by_object: resample the rows' objects (where every row names one),
      else the views.

  Returns:
    `bootstrap.bootstrap_intervals` of the metric keys.
  """
  objects = [row.get("object") for row in rows]
  groups = objects if by_object and None not in objects else None
  return bootstrap.bootstrap_intervals(metrics.metric_entries(rows),
                                     samples, seed, groups=groups)


def handle_view(element: Mapping) -> str:
  """"hidden", "visible" or "none": the view's handle, for reports."""
  if not element.get("has_handle", False):
    return "none"
  return "visible" if element["status"] == "handle_visible" else "hidden"


def shape_kind(params: Mapping) -> tuple[str, str]:
  """`(kind, tags)` of an object's shape parameters, for reports.

  Procedural vessels say their kind and tags (thin-walled, squat, ...);
  procedural mugs are "mug"; mesh files "mesh".
  """
  if "kind" in params:
    return str(params["kind"]), ";".join(params.get("tags", ()))
  return ("mug" if "handle" in params else "mesh"), ""


def object_kind(dataset: dataset_lib.Dataset, obj: int) -> str:
  """The shape kind of a dataset's object `obj` (`shape_kind`)."""
  return shape_kind(dataset.object_meta(obj).get("params") or {})[0]


def kind_shares(root: str, protocol: str = "instance") -> dict[str, float]:
  """`{kind: share}` of the shape kinds among a dataset's training objects.

  The family's composition as the model was trained on it (420 objects of
  the committed models' dataset), for weighing a smaller split's kinds.

  Args:
    root: the dataset directory.
    protocol: "view", "instance" or a full protocol name.

  Returns:
    The shares, summing to 1, in sorted kind order.
  """
  dataset = dataset_lib.Dataset(root)
  owned = dataset.manifest["splits"][protocol_name(protocol)]["train"][
    "objects"]
  kinds = [object_kind(dataset, int(o)) for o in owned]
  return {k: kinds.count(k) / len(kinds) for k in sorted(set(kinds))}


def _point_row(model, settings, element, occupied, uncertain,
               params) -> dict:
  labels = element["labels"]
  values = metrics.view_metrics(labels, occupied, uncertain)
  values.update(metrics.handle_coverage(labels, element["handle"],
                                        occupied, uncertain))
  kind, tags = shape_kind(params)
  return {"model": model.id, "method": settings.method,
          "threshold": settings.threshold,
          "uncertain_threshold": settings.uncertain_threshold,
          "view": int(element["view"]), "object": int(element["object"]),
          "kind": kind, "tags": tags, "handle_view": handle_view(element),
          "num_queries": len(labels),
          "num_uncertain": int(np.sum(labels == metrics.UNCERTAIN)),
          "num_predicted_occupied": int(np.sum(occupied)),
          "num_predicted_uncertain": int(np.sum(uncertain)),
          **{k: float(v) for k, v in values.items()}}


class Truths(NamedTuple):
  """What the meshes of a dataset's views are scored against.

  Attributes:
    mesh: the objects' solids; None when no mesh is scored.
    region: the views' true uncertain regions; None without their CD.
  """

  mesh: GroundTruth | None
  region: uncertain_truth.UncertainTruth | None


def make_truths(root: str, chamfer: bool = True, uncertain_cells: int = 64
                ) -> Truths:
  """The ground truths `evaluate_views` needs for its `chamfer` and
  `uncertain_cells` arguments; share one across models on one dataset."""
  return Truths(
    GroundTruth(root) if chamfer else None,
    uncertain_truth.UncertainTruth(root, uncertain_cells)
    if chamfer and uncertain_cells else None)


def _mesh_row(model, settings, grids, i, element, truths: Truths, samples,
              seen=None) -> dict:
  if grids is None:
    return {"occupied/chamfer_l1": math.nan,
            "uncertain/chamfer_l1": math.nan, "occupied/faces": math.nan,
            "uncertain/faces": math.nan}
  truth, region_truth = truths
  field = grids.uncertain[i]
  if seen is not None:  # carving: the view's `camera_view`
    field, _ = carving.carve_field(field, grids.fields.uncertain_level, seen,
                                   model.padding)
  occupied, uncertain = completion.region_meshes(
    grids.occupied[i], field, grids.fields, settings,
    padding=model.padding)
  solid = truth.net_mesh(element)
  region_cd = math.nan
  if region_truth is not None:
    region_cd = metrics.chamfer_l1(
      uncertain, region_truth.net_mesh(element, model.padding),
      num_samples=samples, seed=settings.seed, reference=solid.vertices)
  return {"occupied/chamfer_l1": metrics.chamfer_l1(
            occupied, solid, num_samples=samples, seed=settings.seed),
          "uncertain/chamfer_l1": region_cd,
          "occupied/faces": len(occupied.faces),
          "uncertain/faces": len(uncertain.faces)}


def camera_view(element: Mapping):
  """A view's `carving.camera_view`, from an `evaluation_dataset` element
  (its net-frame `points` and `mask`, the net frame's `center` and
  `scale`)."""
  return carving.camera_view(element["points"], element["mask"],
                             element["center"], float(element["scale"]))
