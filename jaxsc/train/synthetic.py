"""Analytic shapes as training data: spheres and boxes seen from one side.

A stand-in for rendered views when no dataset is on disk (the `tiny` config
and the tests). Each shape is a sphere or an axis-aligned box in the net
frame. Its input cloud holds surface points facing the camera, which looks
along +x (the side hidden from it is towards +x, as in the net frame), padded
to a fixed count with a mask. Query labels are 1 inside the shape and 0
outside; for trinary training a slab just behind the shape's hidden side, at
mid height, is labelled 2, standing in for the handle that may be there.

Every draw is a pure function of `(seed, index)`, so an iterator's state is
the index of its next batch.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxsc.types import Batch, PointCloud


@dataclasses.dataclass(frozen=True)
class ShapeSpec:
  """One analytic shape.

  Attributes:
    is_box: a box (else a sphere).
    centre: `(3,)` centre in the net frame.
    half: `(3,)` box half-extents; a sphere's radius is `half[0]`.
  """

  is_box: bool
  centre: np.ndarray
  half: np.ndarray


def make_shape(seed: int, index: int) -> ShapeSpec:
  """The `index`-th shape of family `seed`."""
  rng = np.random.default_rng([seed, index, 0])
  is_box = bool(index % 2)
  # About unit size, as the net frame scales a view to unit extent.
  centre = rng.uniform(-0.1, 0.1, 3)
  half = (rng.uniform(0.35, 0.6, 3) if is_box
          else np.full(3, rng.uniform(0.45, 0.6)))
  return ShapeSpec(is_box, centre, half)


def contains(shape: ShapeSpec, points: np.ndarray) -> np.ndarray:
  """`(m,)` bool: which of `points` `(m, 3)` lie inside the shape."""
  d = points - shape.centre[None, :]
  if shape.is_box:
    return np.all(np.abs(d) <= shape.half[None, :], axis=-1)
  return np.linalg.norm(d, axis=-1) <= shape.half[0]


def uncertain(shape: ShapeSpec, points: np.ndarray) -> np.ndarray:
  """`(m,)` bool: the slab behind the hidden (+x) side, at mid height."""
  d = points - shape.centre[None, :]
  front = shape.half[0]
  return ((d[:, 0] > front) & (d[:, 0] < front + 0.25)
          & (np.abs(d[:, 1]) < 0.2) & (np.abs(d[:, 2]) < 0.5 * shape.half[2]))


def _surface(shape: ShapeSpec, rng: np.random.Generator,
             count: int) -> tuple[np.ndarray, np.ndarray]:
  """`count` surface samples `(count, 3)` and their outward normals."""
  if not shape.is_box:
    normals = rng.normal(size=(count, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    return shape.centre + shape.half[0] * normals, normals
  axis = rng.integers(0, 3, count)
  sign = rng.choice([-1.0, 1.0], count)
  unit = rng.uniform(-1.0, 1.0, (count, 3))
  unit[np.arange(count), axis] = sign
  normals = np.zeros((count, 3))
  normals[np.arange(count), axis] = sign
  return shape.centre + unit * shape.half, normals


def sample_view(shape: ShapeSpec, rng: np.random.Generator, *,
                num_points: int, num_queries: int, padding: float,
                trinary: bool) -> tuple[np.ndarray, ...]:
  """One partial view and its labelled queries.

  Args:
    shape: the shape.
    rng: the draw.
    num_points: n, the padded input size; between n/2 and n are real.
    num_queries: m; half uniform in the padded cube, half near the shape.
    padding: the model's padding; the cube is `[-(1+p)/2, (1+p)/2]^3`.
    trinary: label the uncertain slab 2.

  Returns:
    `(points (n, 3) f32, mask (n,) bool, queries (m, 3) f32, labels (m,)
    int32)`.
  """
  surface, normals = _surface(shape, rng, 4 * num_points)
  # The camera looks along +x, so it sees the faces whose normal points -x.
  visible = surface[normals[:, 0] < -0.2]
  real = int(rng.integers(num_points // 2, num_points + 1))
  picked = visible[rng.integers(0, len(visible), real)]
  points = np.zeros((num_points, 3), np.float32)
  points[:real] = picked
  mask = np.arange(num_points) < real
  half = 0.5 * (1.0 + padding)
  # Half the queries uniform in the cube, half in the shape's box grown by
  # 0.1, so that the boundary is well sampled though the shape is small.
  near = num_queries // 2
  grown = shape.half + 0.1
  queries = np.concatenate([
    rng.uniform(-half, half, (num_queries - near, 3)),
    shape.centre + rng.uniform(-grown, grown, (near, 3))])
  labels = contains(shape, queries).astype(np.int32)
  if trinary:
    labels[(labels == 0) & uncertain(shape, queries)] = 2
  return points, mask, queries.astype(np.float32), labels


@dataclasses.dataclass(frozen=True)
class SyntheticConfig:
  """The draws of a synthetic source.

  Attributes:
    seed: the family of shapes and draws.
    num_shapes: distinct shapes; views of them are drawn without end.
    batch_size: views per batch.
    num_points: n per input cloud (padded).
    num_queries: m per view.
    padding: the model's padding.
    trinary: label uncertain points 2.
  """

  seed: int
  num_shapes: int
  batch_size: int
  num_points: int
  num_queries: int
  padding: float
  trinary: bool


def _stack(views: list[tuple[np.ndarray, ...]]) -> Batch:
  """A batch of `sample_view` outputs."""
  points, mask, queries, labels = (np.stack([view[i] for view in views])
                                   for i in range(4))
  return Batch(cloud=PointCloud(points=points, mask=mask), queries=queries,
               labels=labels)


def make_batch(config: SyntheticConfig, index: int) -> Batch:
  """Batch `index` of the stream: a pure function of config and index."""
  rng = np.random.default_rng([config.seed, index, 1])
  ids = rng.integers(0, config.num_shapes, config.batch_size)
  views = [sample_view(make_shape(config.seed, int(i)), rng,
                       num_points=config.num_points,
                       num_queries=config.num_queries,
                       padding=config.padding, trinary=config.trinary)
           for i in ids]
  return _stack(views)


class SyntheticIterator:
  """An endless iterator of batches with a checkpointable state."""

  def __init__(self, config: SyntheticConfig):
    self.config = config
    self._next = 0

  def __iter__(self):
    return self

  def __next__(self) -> Batch:
    batch = make_batch(self.config, self._next)
    self._next += 1
    return batch

  def get_state(self) -> dict:
    """`{"next_index": k}`: the batch that `next` returns."""
    return {"next_index": self._next}

  def set_state(self, state: dict) -> None:
    """Resumes at the batch `get_state` named."""
    self._next = int(state["next_index"])


def eval_batches(config: SyntheticConfig, num_views: int) -> list[Batch]:
  """Fixed validation views: view i shows shape `i % num_shapes`.

  Returns:
    Batches of `config.batch_size` views (the last one may be smaller).
  """
  rng = np.random.default_rng([config.seed, 2])
  views = [sample_view(make_shape(config.seed, i % config.num_shapes), rng,
                       num_points=config.num_points,
                       num_queries=config.num_queries,
                       padding=config.padding, trinary=config.trinary)
           for i in range(num_views)]
  return [_stack(views[start:start + config.batch_size])
          for start in range(0, num_views, config.batch_size)]
