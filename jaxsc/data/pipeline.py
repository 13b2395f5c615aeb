"""Grain pipelines from a dataset on disk to fixed-shape batches.

Training:

  MapDataset.source(ViewSource) -> .seed -> .shuffle -> .repeat
    -> .random_map(AugmentCloud)     Algorithm 1's noise, camera frame
    [-> .random_map(StretchView)]    height / width ratio drawn anew
    -> .random_map(ResampleCloud)    exactly n points (+ mask when fewer)
    -> .map(ToNetFrame)              gravity-aligned, input-bbox normalised
    -> .random_map(SampleQueries)    crop to the net cube, m points, labels
    -> .map(pack)                    the Batch fields only
    [-> ProcessRows]                 this process's rows of each batch
    -> .batch(drop_remainder=True) -> .to_iter_dataset() [-> .mp_prefetch]

Every random step draws from the numpy generator grain derives from the
pipeline seed and the element's position, so a resumed iterator (its
`get_state` / `set_state`) replays the very same stream. Augmentation runs
before the net-frame normalisation because the noise changes the cloud and
so its bounding box, which defines the net frame.

Across processes each one reads and prepares only its own rows of every
global batch (`ProcessRows`, before `.batch`): since an element's draws
depend on its position in the global stream, the processes' rows together
are exactly the batch a single process would read.

Evaluation (`evaluation_dataset`): no shuffle, one element per view with
every query point in the net cube (or a fixed subset), its labels and what
metrics need to rebuild the ground truth (object index, object-to-gravity
transform, the net frame's centre and scale).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

import grain
import numpy as np

from jaxsc.data import augment as augment_lib
from jaxsc.data import queries as queries_lib
from jaxsc.data import uncertain as uncertain_lib
from jaxsc.data.dataset import Dataset
from jaxsc.geometry import cameras, frames

if TYPE_CHECKING:
  from jaxsc import types


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
  """What a training batch looks like and how it is drawn.

  Attributes:
    batch_size: views per global batch (over all processes).
    num_points: input points per cloud (resampled; padded with a mask).
    num_queries: query points per view (official: 2048).
    padding: the net cube is [-(1 + padding) / 2, (1 + padding) / 2]^3.
    query_kinds: which `QueryKind`s to draw from (default: uniform only,
      as the paper's configs).
    trinary: labels 0/1/2; False gives the true occupancy 0/1 (binary
      models learn the hidden handle as occupied).
    augment: Algorithm 1's noise, or None for clean clouds.
    candidates: queries drawn per kept query before the crop (official:
      5); all are used when too few of them survive.
    seed: seeds the shuffle and every random map.
    handle_fraction: the share of each view's queries drawn from those
      inside the object's handle (allowed kinds, in the net cube; with
      replacement when there are fewer), for objects with a known handle:
      a handle's thin section holds few uniform queries. 0 (default)
      draws every query alike.
    stretch: stretches each view's scene (cloud and queries alike) along
      the up axis by exp(u), u ~ U(-stretch, stretch), so that the net
      sees height / diameter ratios beyond the dataset's; 0 (default)
      leaves views as rendered.
    num_epochs: passes over the split; None repeats forever.
    read_threads: grain reading threads per process.
    workers: grain worker processes (`mp_prefetch`); 0 = none.
  """

  batch_size: int = 16
  num_points: int = 3000
  num_queries: int = 2048
  padding: float = 1.5
  query_kinds: tuple[int, ...] = (queries_lib.QueryKind.UNIFORM,)
  trinary: bool = True
  augment: augment_lib.AugmentConfig | None = augment_lib.AugmentConfig()
  candidates: int = 5
  seed: int = 0
  handle_fraction: float = 0.0
  stretch: float = 0.0
  num_epochs: int | None = None
  read_threads: int = 2
  workers: int = 0

  def __post_init__(self):
    for name in ("batch_size", "num_points", "num_queries", "candidates"):
      if getattr(self, name) < 1:
        raise ValueError(f"PipelineConfig.{name} must be >= 1, got "
                         f"{getattr(self, name)}")
    if not self.query_kinds:
      raise ValueError("PipelineConfig.query_kinds is empty")
    if not 0 <= self.handle_fraction < 1:
      raise ValueError(f"PipelineConfig.handle_fraction must lie in [0, 1),"
                       f" got {self.handle_fraction}")
    if not 0 <= self.stretch <= 1:
      raise ValueError(f"PipelineConfig.stretch must lie in [0, 1], got "
                       f"{self.stretch}")


class ViewSource:
  """Random access to a split's views: raw arrays, nothing computed.

  Args:
    root: the dataset directory.
    indices: global view indices (`Dataset.split`).
  """

  def __init__(self, root: str, indices: np.ndarray):
    self._dataset = Dataset(root)
    self._indices = np.asarray(indices, np.int64)
    if len(self._indices) == 0:
      raise ValueError(f"{root}: the split holds no view")

  def __len__(self) -> int:
    return len(self._indices)

  def __getitem__(self, i: int) -> dict:
    index = int(self._indices[i])
    view = self._dataset.view(index)
    obj = self._dataset.object(view.object_index)
    return {"index": index, "object": view.object_index,
            "points_cam": view.points, "normals_cam": view.normals,
            "camera_to_gravity": view.camera_to_gravity,
            "object_to_gravity": view.object_to_gravity,
            "queries": obj.queries, "kinds": obj.kinds,
            "occupancy": obj.occupancy, "uncertain": view.uncertain,
            "handle": obj.handle, "status": view.status}


class AugmentCloud(grain.transforms.RandomMap):
  """Algorithm 1's noise in the camera frame, then the gravity frame."""

  def __init__(self, config: augment_lib.AugmentConfig | None):
    self.config = config

  def random_map(self, element: dict, rng: np.random.Generator) -> dict:
    points = element["points_cam"]
    if self.config is not None:
      points = augment_lib.augment(points, element["normals_cam"], rng,
                                   self.config)
    cloud = cameras.apply_transform(element["camera_to_gravity"], points)
    return {**element, "cloud": cloud.astype(np.float32)}


class StretchView(grain.transforms.RandomMap):
  """Scales a view's gravity frame along its up axis (z), points and
  object pose alike.

  An affine map of the whole scene keeps every label exact (a query is in
  the solid iff its image is in the image of the solid) and keeps the
  uncertain labels too: the pose ambiguity is a set of turns about the up
  axis, which commute with this scaling. Lines stay lines, so the cloud is
  still what a pinhole camera (at the camera centre's image) would see of
  the stretched object. The net frame then normalises the cloud as usual.
  """

  def __init__(self, stretch: float):
    self.stretch = stretch

  def random_map(self, element: dict, rng: np.random.Generator) -> dict:
    factor = float(np.exp(rng.uniform(-self.stretch, self.stretch)))
    scale = np.diag([1.0, 1.0, factor, 1.0])
    return {**element,
            "cloud": (element["cloud"] * np.float32([1, 1, factor])
                      ).astype(np.float32),
            "object_to_gravity": scale @ element["object_to_gravity"]}


class ResampleCloud(grain.transforms.RandomMap):
  """A fixed number of input points per cloud."""

  def __init__(self, num_points: int):
    self.num_points = num_points

  def random_map(self, element: dict, rng: np.random.Generator) -> dict:
    cloud, mask = frames.resample(element["cloud"], self.num_points, rng)
    return {**element, "cloud": cloud, "mask": mask}


class ToNetFrame(grain.transforms.Map):
  """Centres on the input's bbox and divides by its max extent."""

  def map(self, element: dict) -> dict:
    center, scale = frames.net_normalisation(element["cloud"],
                                             element["mask"])
    cloud = frames.to_net(element["cloud"], center, scale)
    return {**element, "cloud": cloud.astype(np.float32),
            "center": center.astype(np.float64), "scale": float(scale)}


def net_queries(element: dict, index: np.ndarray) -> np.ndarray:
  """Net-frame coordinates of the object's queries `index`.

  Args:
    element: an element after `ToNetFrame`.
    index: `(p,)` indices into the object's queries.

  Returns:
    `(p, 3)` float64 points.
  """
  gravity = cameras.apply_transform(element["object_to_gravity"],
                                    element["queries"][index])
  return frames.to_net(gravity, element["center"], element["scale"])


def labels_at(element: dict, index: np.ndarray, trinary: bool) -> np.ndarray:
  """`(p,)` int32 labels of the queries `index` (0/1/2, or 0/1)."""
  occupancy = element["occupancy"][index]
  if not trinary:
    return occupancy.astype(np.int32)
  return uncertain_lib.labels_of(occupancy, element["uncertain"][index]
                                 ).astype(np.int32)


class SampleQueries(grain.transforms.RandomMap):
  """Crops the queries to the net cube and draws a fixed number.

  Like the official code, candidates are drawn first (`candidates` per
  kept point) and cropped; should too few survive, all of the object's
  queries are cropped and the survivors drawn with replacement.
  """

  def __init__(self, config: PipelineConfig):
    self.config = config

  def random_map(self, element: dict, rng: np.random.Generator) -> dict:
    allowed = np.flatnonzero(np.isin(element["kinds"],
                                     self.config.query_kinds))
    m = self.config.num_queries
    index = rng.choice(allowed, size=min(len(allowed),
                                         self.config.candidates * m),
                       replace=False)
    points = net_queries(element, index)
    inside = queries_lib.cube_mask(points, self.config.padding)
    if inside.sum() >= m:
      keep = np.flatnonzero(inside)[:m]
    else:
      index = allowed
      points = net_queries(element, index)
      survivors = np.flatnonzero(queries_lib.cube_mask(points,
                                                       self.config.padding))
      if len(survivors) == 0:
        raise ValueError(f"view {element['index']}: no query point lies in "
                         "the net cube")
      keep = rng.choice(survivors, size=m, replace=len(survivors) < m)
    chosen, net = index[keep], points[keep]
    if self.config.handle_fraction > 0 and element["handle"] is not None:
      chosen = self._with_handle(element, allowed, chosen, rng)
      net = net_queries(element, chosen)
    return {**element, "net_queries": net.astype(np.float32),
            "labels": labels_at(element, chosen, self.config.trinary)}

  def _with_handle(self, element: dict, allowed: np.ndarray,
                   chosen: np.ndarray, rng: np.random.Generator
                   ) -> np.ndarray:
    """`chosen` with its last `handle_fraction` replaced by handle
    queries (unchanged where the cube holds none)."""
    inside = allowed[element["handle"][allowed]]
    inside = inside[queries_lib.cube_mask(net_queries(element, inside),
                                          self.config.padding)]
    count = int(round(self.config.handle_fraction * len(chosen)))
    if len(inside) == 0 or count == 0:
      return chosen
    chosen = chosen.copy()
    chosen[len(chosen) - count:] = rng.choice(
      inside, size=count, replace=len(inside) < count)
    return chosen


def pack(element: dict) -> dict[str, np.ndarray]:
  """The fields of a `types.Batch` (and nothing else) of one element."""
  return {"points": element["cloud"], "mask": element["mask"],
          "queries": element["net_queries"], "labels": element["labels"]}


def to_batch(batch: dict[str, np.ndarray]) -> types.Batch:
  """A batched element dict as the typed `types.Batch`."""
  # Imported here: `types` pulls in jax and flax, which grain's worker
  # processes (they import this module) never need.
  from jaxsc import types
  return types.Batch(
    cloud=types.PointCloud(points=batch["points"], mask=batch["mask"]),
    queries=batch["queries"], labels=batch["labels"])


class ProcessRows(grain.MapDataset):
  """One process's rows of each global batch of a stream of elements.

  Element `i` of process `p` (of `count`, local batch `b = B / count`) is
  element `(i // b) * B + p * b + i % b` of the parent, so batching this
  by `b` gives rows `[p * b, (p + 1) * b)` of each global batch of `B`.
  The other rows are never read nor prepared.

  Args:
    parent: the global stream (before `.batch`).
    global_batch: `B`, the global batch size; divisible by `count`.
    index: this process, in `[0, count)`.
    count: the number of processes.
  """

  def __init__(self, parent: grain.MapDataset, global_batch: int,
               index: int, count: int):
    super().__init__(parent)
    if count < 1 or not 0 <= index < count or global_batch % count:
      raise ValueError(f"ProcessRows: process {index} of {count} cannot "
                       f"take an equal share of a batch of {global_batch}")
    self._global, self._index = global_batch, index
    self._local = global_batch // count

  def __len__(self) -> int:
    return len(self._parent) // self._global * self._local

  def _parent_index(self, i: int) -> int:
    batch, row = divmod(i, self._local)
    return batch * self._global + self._index * self._local + row

  def __getitem__(self, index):
    if isinstance(index, slice):
      return self.slice(index)
    return self._parent[self._parent_index(index)]

  def __str__(self) -> str:
    return (f"ProcessRows(process {self._index}, {self._local} of "
            f"{self._global} rows)")


def training_dataset(root: str | Sequence[str],
                     protocol: str = "novel_view", split: str = "train",
                     config: PipelineConfig = PipelineConfig(),
                     process: tuple[int, int] = (0, 1)
                     ) -> grain.IterDataset:
  """The training pipeline of a split; iterate it for batches.

  Args:
    root: the dataset directory, or several: their splits' views are
      drawn from as one set (e.g. a procedural dataset and one of the
      user's meshes, or more objects of the same family).
    protocol: "novel_view" or "novel_instance".
    split: "train", "val" or "test".
    config: batch shapes and randomness; `batch_size` is the global batch.
    process: `(index, count)` of this process in a multi-process run; it
      reads only its `b = batch_size / count` rows of each global batch.

  Returns:
    A grain `IterDataset` of dicts: points `(b, n, 3)` float32, mask
    `(b, n)` bool, queries `(b, m, 3)` float32 (net frame), labels `(b, m)`
    int32. `iter(...)` gives an iterator with `get_state`/`set_state`.
  """
  index, count = process
  roots = (root,) if isinstance(root, str) else tuple(root)
  sources = [grain.MapDataset.source(
    ViewSource(r, Dataset(r).split(protocol, split))) for r in roots]
  ds = (sources[0] if len(sources) == 1
        else grain.MapDataset.concatenate(sources))
  ds = (ds.seed(config.seed)
        .shuffle()
        .repeat(config.num_epochs)
        .random_map(AugmentCloud(config.augment)))
  if config.stretch > 0:  # leaves the stream of stretch=0 as it was
    ds = ds.random_map(StretchView(config.stretch))
  ds = (ds.random_map(ResampleCloud(config.num_points))
        .map(ToNetFrame())
        .random_map(SampleQueries(config))
        .map(pack))
  if count > 1:
    ds = ProcessRows(ds, config.batch_size, index, count)
  ds = ds.batch(config.batch_size // count, drop_remainder=True)
  out = ds.to_iter_dataset(grain.ReadOptions(
    num_threads=config.read_threads, prefetch_buffer_size=2))
  if config.workers > 0:
    out = out.mp_prefetch(grain.MultiprocessingOptions(
      num_workers=config.workers))
  return out


class EvaluationQueries(grain.transforms.Map):
  """Every query of the allowed kinds in the net cube, or a fixed number.

  Args:
    kinds: allowed `QueryKind`s.
    padding: the net cube's padding.
    num_queries: None keeps all (their number varies per view); else
      exactly this many: the first ones (the stored order is random) and,
      when the cube holds fewer, padding rows with label -1.
    trinary: as `PipelineConfig.trinary`.
  """

  def __init__(self, kinds: tuple[int, ...], padding: float,
               num_queries: int | None, trinary: bool):
    self.kinds, self.padding = kinds, padding
    self.num_queries, self.trinary = num_queries, trinary

  def map(self, element: dict) -> dict:
    index = np.flatnonzero(np.isin(element["kinds"], self.kinds))
    points = net_queries(element, index)
    inside = np.flatnonzero(queries_lib.cube_mask(points, self.padding))
    inside = inside[:self.num_queries]
    index = index[inside]
    handle = element["handle"]
    out = {"queries": points[inside].astype(np.float32),
           "labels": labels_at(element, index, self.trinary),
           "occupancy": element["occupancy"][index],
           "handle": (np.zeros(len(index), bool) if handle is None
                      else handle[index]),
           "query_index": index}
    if self.num_queries is not None:
      out = _pad_queries(out, self.num_queries)
    return {**out, "points": element["cloud"], "mask": element["mask"],
            "view": element["index"], "object": element["object"],
            "status": element["status"],
            "has_handle": element["handle"] is not None,
            "object_to_gravity": element["object_to_gravity"],
            "center": element["center"], "scale": element["scale"]}


def _pad_queries(fields: dict, size: int) -> dict:
  """Pads query fields to `size` rows: label and query_index -1."""
  missing = size - len(fields["labels"])
  fill = {"queries": 0.0, "labels": -1, "occupancy": False,
          "handle": False, "query_index": -1}
  return {k: np.concatenate([v, np.full((missing,) + v.shape[1:], fill[k],
                                        v.dtype)])
          for k, v in fields.items()}


def evaluation_dataset(root: str, protocol: str = "novel_view",
                       split: str = "test",
                       config: PipelineConfig = PipelineConfig(),
                       num_queries: int | None = None) -> grain.MapDataset:
  """One element per view of a split, in order, for metrics.

  The augmentation (as the official code, on at test time too unless
  `config.augment` is None) and the input resampling are seeded per view,
  so every evaluation sees the same inputs.

  Args:
    root: the dataset directory.
    protocol: "novel_view" or "novel_instance".
    split: "train", "val" or "test".
    config: input size, padding, query kinds, labels, augmentation, seed.
    num_queries: queries per view: None gives all in the cube (q varies
      per view); a number gives exactly q = num_queries, padded rows
      labelled -1 (so `.batch(...)` works).

  Returns:
    A grain `MapDataset` of dicts: points `(n, 3)`, mask `(n,)`, queries
    `(q, 3)` (net frame), labels `(q,)` int32, occupancy `(q,)` bool,
    handle `(q,)` bool (in the true handle part; all False, and has_handle
    False, where the object has no known handle), query_index `(q,)` (into
    the object's queries), view, object, status (`VIEW_STATUS`: "ok" for a
    view with a region, i.e. a hidden handle; "handle_visible"),
    object_to_gravity `(4, 4)`, center `(3,)`, scale: to rebuild the ground
    truth, map the object's mesh (`objects.make_shape` of its manifest
    source) by object_to_gravity, then `frames.to_net(., center, scale)`.
  """
  indices = Dataset(root).split(protocol, split)
  return (grain.MapDataset.source(ViewSource(root, indices))
          .seed(config.seed)
          .random_map(AugmentCloud(config.augment))
          .random_map(ResampleCloud(config.num_points))
          .map(ToNetFrame())
          .map(EvaluationQueries(config.query_kinds, config.padding,
                                 num_queries, config.trinary)))
