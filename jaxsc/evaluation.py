"""Scoring a model on a dataset split: per-view metrics and threshold sweeps.

  model = jaxsc.load_model("runs/trinary/model_best.npz")
  rows = evaluation.evaluate_views(model, "data/mugs", split="test")
  means = evaluation.mean_view_metrics(rows)
  print(metrics.summary_table({"trinary": means}))
  result = evaluation.sweep_split(model, "data/mugs", split="val")
  result.best                                  # (tau, tau_u)

A view is what `data.pipeline.evaluation_dataset` yields: the input cloud in
the net frame (with Algorithm 1's noise, as the official evaluation, and
resampled to the model's input size, both seeded per view) and every uniform
query point in the net cube with its label (0 free, 1 occupied, 2 uncertain).
For each view:

  * point metrics (`metrics.view_metrics`): IoU, precision, recall and F1
    of the occupied and the uncertain region, and the grasp risks GCR, GMR,
    GER, from the method's rule at the query points
    (`methods.point_regions`); rules that compare with a per-view "mean"
    (gradient norm, variance) take it over the API's dense reference grid,
    as the meshes do, so points and meshes agree;
  * Chamfer-L1 of the occupied mesh, extracted as `Model.complete` does
    (`Model.region_grids`, `api.region_meshes`), against the ground-truth
    mesh rebuilt from the manifest's source; both are in the view's net
    frame and normalised by the ground truth's bounding box
    (`metrics.chamfer_l1`).

Values are fractions (CD in ground-truth extents); `metrics.summary_table`
prints percent and CD x100.

A sweep runs the network once per view and applies the rule for every pair
of thresholds on the host (`uncertainty.thresholds.sweep_thresholds`).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import pathlib
import time
from collections.abc import Callable, Iterator, Mapping, Sequence

import numpy as np
import trimesh

from jaxsc import api, atomic, methods, metrics
from jaxsc.data import augment as augment_lib
from jaxsc.data import dataset as dataset_lib
from jaxsc.data import objects, pipeline
from jaxsc.geometry import cameras, frames
from jaxsc.meshing import chunks
from jaxsc.types import PointCloud
from jaxsc.uncertainty import thresholds

# Short protocol names of the command line, and the dataset's own.
PROTOCOLS = {"view": "novel_view", "instance": "novel_instance",
             "novel_view": "novel_view", "novel_instance": "novel_instance"}
DEFAULT_TAUS = tuple(np.round(np.arange(0.05, 0.951, 0.05), 2))
# tau_u grids: the official figures use 0.01-0.05 for the binary rule and
# ~0.2 for the trinary one (method brief section 5); the variance rule needs
# tau_u < 0.5 for its band [tau_u, sigmoid(logit(tau_u) / 2)] to exist.
DEFAULT_TAUS_U = {
  "trinary": DEFAULT_TAUS,
  "gradient": (0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3,
               0.4),
  "dropout": (0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.4),
  "vae": (0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.4),
}
GRADIENT_OF = ("logit", "prob")


def protocol_name(protocol: str) -> str:
  """The dataset's protocol name of "view", "instance" or a full name."""
  if protocol not in PROTOCOLS:
    raise ValueError(f"protocol must be one of {sorted(PROTOCOLS)}, got "
                     f"{protocol!r}")
  return PROTOCOLS[protocol]


def pipeline_config(model: api.Model, *, augment: bool = True,
                    seed: int = 0) -> pipeline.PipelineConfig:
  """The evaluation inputs a model was trained on: its size and padding."""
  return pipeline.PipelineConfig(
    batch_size=1, num_points=model.num_points, padding=model.padding,
    trinary=True, augment=augment_lib.AugmentConfig() if augment else None,
    seed=seed)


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
                 max_queries: int | None = None) -> Iterator[ViewBatch]:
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

  Yields:
    `ViewBatch`es.
  """
  if not isinstance(batch_size, int) or batch_size < 1:
    raise ValueError(f"batch_size must be a positive integer, got "
                     f"{batch_size!r}")
  ds = pipeline.evaluation_dataset(root, protocol_name(protocol), split,
                                   config)
  positions = select_views(len(ds), max_views)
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
          "labels": element["labels"][:max_queries]}


def query_outputs(model: api.Model, fields: methods.RegionFields, state,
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
    api.CHUNK_SIZE)


def evaluate_views(model: api.Model, root: str, *,
                   protocol: str = "novel_view", split: str = "test",
                   method: str | None = None,
                   threshold: float | None = None,
                   uncertain_threshold: float | None = None,
                   resolution: int = 128, multires: bool = True,
                   chamfer: bool = True, chamfer_samples: int = 100_000,
                   max_views: int | None = None, batch_size: int = 4,
                   augment: bool = True, seed: int = 0,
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
    max_views: at most this many views, evenly spread (`select_views`).
    batch_size: views per compiled call.
    augment: Algorithm 1's noise on the inputs.
    seed: seeds the inputs (with each view's index) and the sampling.
    progress: called with the number of views done after each batch.

  Returns:
    One dict per view: `view`, `object`, `num_queries`, `num_uncertain`
    (ground-truth uncertain points), the `metrics.view_metrics` keys,
    `occupied/chamfer_l1`, `occupied/faces`, `uncertain/faces` (NaN
    without `chamfer`) and `seconds`, plus the model id, method and
    thresholds.
  """
  settings = model.settings(method=method, threshold=threshold,
                            uncertain_threshold=uncertain_threshold,
                            resolution=resolution, multires=multires,
                            seed=seed)
  truth = GroundTruth(root) if chamfer else None
  config = pipeline_config(model, augment=augment, seed=seed)
  rows = []
  for batch in view_batches(root, protocol, split, config,
                            max_views=max_views, batch_size=batch_size):
    clock = time.perf_counter()
    if chamfer:
      encoded = grids = model.region_grids(batch.cloud, settings)
    else:
      encoded, grids = model.encode_views(batch.cloud, settings), None
    outputs = query_outputs(model, encoded.fields, encoded.state,
                            batch.queries)
    regions = methods.point_regions(settings.method, outputs,
                                    settings.threshold,
                                    settings.uncertain_threshold,
                                    encoded.reference)
    seconds = (time.perf_counter() - clock) / len(batch.elements)
    for i, element in enumerate(batch.elements):
      clock = time.perf_counter()
      count = int(batch.counts[i])
      row = _point_row(model, settings, element,
                       regions.occupied[i, :count],
                       regions.uncertain[i, :count])
      row.update(_mesh_row(model, settings, grids, i, element, truth,
                           chamfer_samples))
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
  return metrics.mean_metrics([{k: v for k, v in row.items() if "/" in k}
                               for row in rows])


def _point_row(model, settings, element, occupied, uncertain) -> dict:
  labels = element["labels"]
  values = metrics.view_metrics(labels, occupied, uncertain)
  return {"model": model.id, "method": settings.method,
          "threshold": settings.threshold,
          "uncertain_threshold": settings.uncertain_threshold,
          "view": int(element["view"]), "object": int(element["object"]),
          "num_queries": len(labels),
          "num_uncertain": int(np.sum(labels == metrics.UNCERTAIN)),
          **{k: float(v) for k, v in values.items()}}


def _mesh_row(model, settings, grids, i, element, truth, samples) -> dict:
  if grids is None:
    return {"occupied/chamfer_l1": math.nan, "occupied/faces": math.nan,
            "uncertain/faces": math.nan}
  occupied, uncertain = api.region_meshes(
    grids.occupied[i], grids.uncertain[i], grids.fields, settings,
    padding=model.padding)
  return {"occupied/chamfer_l1": metrics.chamfer_l1(
            occupied, truth.net_mesh(element), num_samples=samples,
            seed=settings.seed),
          "occupied/faces": len(occupied.faces),
          "uncertain/faces": len(uncertain.faces)}


@dataclasses.dataclass(frozen=True)
class PointOutputs:
  """A method's rule inputs at the labelled queries of `v` views.

  Views are padded to `m` points with free points that no threshold
  predicts: they add true negatives only, which IoU does not count, so
  the sweep's per-view IoU is that of the real points.

  Attributes:
    method: one of `methods.METHODS`.
    labels: `(v, m)` uint8, 0 free, 1 occupied, 2 uncertain.
    first: `(v, m)` float32: trinary `p(occupied)`, gradient logits,
      dropout and VAE mean probabilities.
    second: `(v, m)` float32: trinary `p(uncertain)`, gradient norms,
      variances.
    reference: `(v, 1)` per-view mean of the rule's statistic.
    counts: `(v,)` each view's real points; the rest is padding.
    gradient_of: "logit" or "prob" (gradient method), else None.
  """

  method: str
  labels: np.ndarray
  first: np.ndarray
  second: np.ndarray
  reference: np.ndarray
  counts: np.ndarray
  gradient_of: str | None = None

  def scores(self) -> np.ndarray:
    """`(v, m)` the probability the occupancy threshold compares with."""
    if self.method == "trinary":
      return self.first
    return methods.occupied_probability(self.method,
                                        (self.first, self.second))

  def uncertain(self, tau: float, tau_u: float) -> np.ndarray:
    """`(v, m)` the rule's uncertain region at `(tau, tau_u)`."""
    if self.method == "trinary":
      # `rules.trinary_rule` on the stored probabilities: the softmax is
      # taken once instead of once per threshold pair.
      return (self.second >= tau_u) & ~(self.first >= tau)
    return methods.point_regions(self.method, (self.first, self.second),
                                 tau, tau_u, self.reference).uncertain


# Stored at padded points: below every threshold in probability or logit.
_PAD_FIRST = {"trinary": 0.0, "gradient": -1e6, "dropout": 0.0, "vae": 0.0}


def collect_outputs(model: api.Model, root: str, *,
                    protocol: str = "novel_view", split: str = "val",
                    method: str | None = None,
                    gradient_of: str | None = None,
                    max_views: int | None = None,
                    max_queries: int | None = None, batch_size: int = 4,
                    augment: bool = True, seed: int = 0,
                    progress: Callable[[int], None] | None = None
                    ) -> PointOutputs:
  """Runs the network once over a split's views for a threshold sweep.

  Args:
    model: the model.
    root: the dataset directory.
    protocol: "view", "instance" or a full protocol name.
    split: usually "val".
    method: default the model's own.
    gradient_of: the gradient method's "logit" or "prob"; default the
      model's metadata (else "logit").
    max_views: at most this many views (`select_views`).
    max_queries: at most this many queries per view.
    batch_size: views per compiled call.
    augment: Algorithm 1's noise on the inputs.
    seed: seeds the inputs and the sampling.
    progress: called with the number of views done after each batch.

  Returns:
    The `PointOutputs`.
  """
  settings = model.settings(method=method, seed=seed)
  method = settings.method
  if gradient_of is None:
    gradient_of = str(model.metadata.get("gradient_of", "logit"))
  if gradient_of not in GRADIENT_OF:
    raise ValueError(f"gradient_of must be one of {GRADIENT_OF}, got "
                     f"{gradient_of!r}")
  fields = methods.region_fields(
    model.functions, method, settings.threshold,
    settings.uncertain_threshold,
    num_samples=int(model.metadata.get("num_samples", 20)),
    gradient_of=gradient_of)
  config = pipeline_config(model, augment=augment, seed=seed)
  views = []
  for batch in view_batches(root, protocol, split, config,
                            max_views=max_views, batch_size=batch_size,
                            max_queries=max_queries):
    encoded = model.encode_views(batch.cloud, settings, fields=fields)
    outputs = query_outputs(model, fields, encoded.state, batch.queries)
    first, second = _rule_inputs(method, outputs)
    for i, element in enumerate(batch.elements):
      count = int(batch.counts[i])
      views.append((element["labels"], first[i, :count], second[i, :count],
                    encoded.reference[i]))
    if progress is not None:
      progress(len(batch.elements))
  width = max(len(v[0]) for v in views)

  def stack(k, fill, dtype):
    return np.stack([np.pad(np.asarray(v[k], dtype), (0, width - len(v[k])),
                            constant_values=fill) for v in views])

  return PointOutputs(
    method, stack(0, metrics.FREE, np.uint8),
    stack(1, _PAD_FIRST[method], np.float32), stack(2, 0.0, np.float32),
    np.stack([np.asarray(v[3], np.float32) for v in views]),
    np.array([len(v[0]) for v in views]),
    gradient_of if method == "gradient" else None)


def _rule_inputs(method: str, outputs) -> tuple[np.ndarray, np.ndarray]:
  """The two `(b, q)` arrays `PointOutputs` stores."""
  if method != "trinary":
    return np.asarray(outputs[0]), np.asarray(outputs[1])
  logits = np.asarray(outputs, np.float64)
  probs = np.exp(logits - logits.max(axis=-1, keepdims=True))
  probs /= probs.sum(axis=-1, keepdims=True)
  return probs[..., 1], probs[..., 2]


def sweep_outputs(outputs: PointOutputs, taus: Sequence[float] | None = None,
                  taus_u: Sequence[float] | None = None
                  ) -> thresholds.ThresholdSweep:
  """Mean IoU of both regions over the threshold grid; the best pair.

  Args:
    outputs: from `collect_outputs`.
    taus: increasing occupancy thresholds, default `DEFAULT_TAUS`.
    taus_u: increasing uncertainty thresholds, default the method's
      `DEFAULT_TAUS_U`.

  Returns:
    The `ThresholdSweep` (pairs with `tau_u >= tau` skipped, except for
    the trinary rule, whose thresholds are independent).
  """
  method = outputs.method
  taus = DEFAULT_TAUS if taus is None else taus
  taus_u = DEFAULT_TAUS_U[method] if taus_u is None else taus_u
  if method in ("dropout", "vae") and not max(taus_u) < 0.5:
    raise ValueError(f"taus_u: the {method} rule needs thresholds below "
                     f"0.5, got {max(taus_u)}")
  return thresholds.sweep_thresholds(
    outputs.scores(), outputs.labels, outputs.uncertain, taus, taus_u,
    ordered=method != "trinary")


def best_uncertain_iou(sweep: thresholds.ThresholdSweep) -> float:
  """The uncertain IoU of a sweep's best pair (NaN if undefined)."""
  row = sweep.uncertain_iou[int(np.argmin(np.abs(sweep.taus
                                                 - sweep.best_tau)))]
  return float(np.nanmax(row)) if not np.isnan(row).all() else math.nan


@dataclasses.dataclass(frozen=True)
class SweepResult:
  """A method's threshold sweep on a split.

  Attributes:
    method: the method swept.
    sweep: the chosen sweep (for the gradient method, of the better
      `gradient_of`).
    gradient_of: the gradient method's better "logit" or "prob", else None.
    sweeps: every variant's sweep by `gradient_of` (`{None: sweep}` for
      the other methods).
    num_views: views swept.
  """

  method: str
  sweep: thresholds.ThresholdSweep
  gradient_of: str | None
  sweeps: dict
  num_views: int

  @property
  def best(self) -> tuple[float, float]:
    """`(tau, tau_u)` of maximum IoU (tau_u NaN if never defined)."""
    return self.sweep.best_tau, self.sweep.best_tau_u

  @property
  def occupied_iou(self) -> float:
    """The occupied IoU at the best tau."""
    return float(np.nanmax(self.sweep.occupied_iou))

  @property
  def uncertain_iou(self) -> float:
    """The uncertain IoU at the best pair (NaN if undefined)."""
    return best_uncertain_iou(self.sweep)


def sweep_split(model: api.Model, root: str, *, method: str | None = None,
                taus: Sequence[float] | None = None,
                taus_u: Sequence[float] | None = None,
                **kwargs) -> SweepResult:
  """Tunes a method's thresholds on a split, as the paper's Fig. "hyper".

  For the gradient method both the gradient of the logit (official code)
  and of the probability (paper) are swept; the one whose best pair has the
  higher uncertain IoU wins (the logit on ties). Their occupied curves are
  the same: the gradient only enters the uncertain rule.

  Args:
    model: the model.
    root: the dataset directory.
    method: default the model's own.
    taus: see `sweep_outputs`.
    taus_u: see `sweep_outputs`.
    **kwargs: `collect_outputs` keyword arguments (protocol, split,
      max_views, max_queries, batch_size, augment, seed, progress).

  Returns:
    The `SweepResult`.
  """
  method = method or model.default_method
  variants = GRADIENT_OF if method == "gradient" else (None,)
  sweeps, num_views = {}, 0
  for gradient_of in variants:
    outputs = collect_outputs(model, root, method=method,
                              gradient_of=gradient_of, **kwargs)
    sweeps[gradient_of] = sweep_outputs(outputs, taus, taus_u)
    num_views = len(outputs.labels)
  # max() keeps the first of equals: the logit, the official choice.
  chosen = max(variants, key=lambda v: _or_minus_inf(
    best_uncertain_iou(sweeps[v])))
  return SweepResult(method, sweeps[chosen], chosen, sweeps, num_views)


def _or_minus_inf(value: float) -> float:
  return -math.inf if math.isnan(value) else value


def store_thresholds(model: api.Model, result: SweepResult,
                     tuned_on: Mapping | None = None) -> pathlib.Path:
  """Writes the best pair into the model's sidecar `<model>.json`.

  Other keys are kept (and `num_points`, which a training run's
  `config.json` may have supplied, is written out, since a sidecar
  replaces that fallback). A tau_u that no view defined is left as it was.

  Args:
    model: the model swept.
    result: its `SweepResult`.
    tuned_on: provenance stored under "tuned_on" (dataset, split, ...).

  Returns:
    The sidecar's path (written to a temporary name, then renamed).
  """
  path = model.path.with_suffix(".json")
  data = dict(api.read_metadata(model.path))
  data["num_points"] = model.num_points
  tau, tau_u = result.best
  data["threshold"] = float(tau)
  if not math.isnan(tau_u):
    data["uncertain_threshold"] = float(tau_u)
  if result.gradient_of is not None:
    data["gradient_of"] = result.gradient_of
  data["tuned_on"] = dict(tuned_on or {}, method=result.method,
                          views=result.num_views,
                          occupied_iou=finite_or_none(result.occupied_iou),
                          uncertain_iou=finite_or_none(result.uncertain_iou))
  dataset_lib.write_json(str(path), data)
  return path


def finite_or_none(value) -> float | None:
  """A float for JSON, None for NaN (JSON has no NaN)."""
  value = float(value)
  return None if math.isnan(value) else value


def write_text(path, text: str) -> None:
  """Writes a text file under a temporary name in its folder, then renames.

  Args:
    path: the file.
    text: its content.
  """
  atomic.write_bytes(path, text.encode())


def summary_markdown(means: Mapping[str, Mapping[str, float]],
                     columns: Mapping[str, Mapping], info: Mapping) -> str:
  """`summary.md`: the settings, each column's model, the paper's table.

  Args:
    means: `{column: mean metrics}` (`metrics.mean_metrics`).
    columns: `{column: {"model", "method", "threshold",
      "uncertain_threshold", "views"}}`.
    info: `{name: value}` lines of the header (dataset, split, ...).

  Returns:
    Markdown text.
  """
  lines = ["# jaxsc evaluate", ""]
  lines += [f"- {key}: {value}" for key, value in info.items()]
  lines += ["", "| column | model | method | tau | tau_u | views |",
            "| --- | --- | --- | --- | --- | --- |"]
  for name, column in columns.items():
    lines.append(f"| {name} | {column['model']} | {column['method']} | "
                 f"{column['threshold']:.3g} | "
                 f"{column['uncertain_threshold']:.3g} | "
                 f"{column['views']} |")
  lines += ["", "Percent (CD x100), mean over views; * marks the best of "
            "each row and group.", "", "```text",
            metrics.summary_table(means), "```", ""]
  return "\n".join(lines)


def summary_json(means: Mapping[str, Mapping[str, float]],
                 columns: Mapping[str, Mapping], info: Mapping) -> str:
  """`summary.json`: what `summary_markdown` shows, NaN as null."""
  data = {"info": dict(info), "columns": {
    name: {**column, "metrics": {k: finite_or_none(v) for k, v in
                                 means[name].items()}}
    for name, column in columns.items()}}
  return json.dumps(data, indent=1) + "\n"
