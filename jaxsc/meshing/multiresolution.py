"""Multiresolution evaluation of a scalar field near one of its level sets.

The idea of ONet/ConvONet's MISE, in numpy with no compiled extension:
evaluate a coarse lattice, and at each finer level evaluate only the points
inside cells whose corners straddle the level (plus `dilation` rings of
neighbouring cells); elsewhere take trilinear interpolation of the coarser
level, which never crosses the level inside a cell whose corners do not.

The lattices are subsets of the final `VoxelGrid`'s voxel centres: level
`l` holds every `s`-th centre per axis (`s = resolution / (base * 2^l)`)
plus the last one, so the finest level is the dense grid itself and the
values at evaluated points are exactly the dense grid's. Query sets are
padded to whole chunks by `query_in_chunks`, so a jitted field compiles
once for all levels; each shape of a batch refines its own cells.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable

import numpy as np
import scipy.ndimage

from jaxsc.meshing import chunks
from jaxsc.meshing.grid import VoxelGrid
from jaxsc.types import Lattice


@dataclasses.dataclass(frozen=True)
class MultiresGrid:
  """Field values on the fine grid after multiresolution evaluation.

  Attributes:
    values: `(r, r, r)` or `(b, r, r, r)` float32, exact where `evaluated`,
      interpolated elsewhere.
    evaluated: same shape, bool: where the query function was called.
  """

  values: np.ndarray
  evaluated: np.ndarray

  @property
  def num_evaluated(self) -> int:
    """Points the query function was evaluated at, over all shapes."""
    return int(self.evaluated.sum())


def lattice_indices(resolution: int, stride: int) -> np.ndarray:
  """Fine-grid indices of one level: every `stride`-th, plus the last."""
  return np.unique(np.r_[np.arange(0, resolution, stride), resolution - 1])


def _near_level(values: np.ndarray, level: float, margin: float
                ) -> np.ndarray:
  """`(b, n, n, n)` corner values -> `(b, n-1, n-1, n-1)` cells to refine.

  A cell is refined when the range of its corner values comes within
  `margin` of the level: `max >= level - margin` and `min < level +
  margin`; with margin 0, exactly the cells whose corners straddle it.
  """
  n = values.shape[1]
  high = np.full((values.shape[0],) + (n - 1,) * 3, -np.inf, values.dtype)
  low = np.full_like(high, np.inf)
  for dx, dy, dz in itertools.product((0, 1), repeat=3):
    corner = values[:, dx:n - 1 + dx, dy:n - 1 + dy, dz:n - 1 + dz]
    np.maximum(high, corner, out=high)
    np.minimum(low, corner, out=low)
  return (high >= level - margin) & (low < level + margin)


def axis_weights(coarse, fine) -> tuple[np.ndarray, np.ndarray]:
  """`(left, weight)`: each fine position's coarse interval and its
  float64 linear weight towards the interval's right end."""
  left = np.clip(np.searchsorted(coarse, fine, "right") - 1, 0,
                 len(coarse) - 2)
  weight = (fine - coarse[left]) / (coarse[left + 1] - coarse[left])
  return left, weight


def cell_pair(coarse, fine) -> tuple[np.ndarray, np.ndarray]:
  """`(c0, c1)`: the one or two coarse cells each fine position lies in."""
  c0 = np.clip(np.searchsorted(coarse, fine, "right") - 1, 0,
               len(coarse) - 2)
  # A point on a coarse lattice plane belongs to the cells on both sides.
  c1 = np.where((fine == coarse[c0]) & (c0 > 0), c0 - 1, c0)
  return c0, c1


def _interpolate_axis(values, coarse, fine, axis: int) -> np.ndarray:
  """Linear interpolation of a lattice axis at finer lattice positions.

  Positions on a coarse one (weight 0) are copied, the others computed as
  `a + w (b - a)`: the same values bit for bit as that formula everywhere
  (`multires_device` uses it), in about half the time.
  """
  left, weight = axis_weights(coarse, fine)
  shape = list(values.shape)
  shape[axis] = len(fine)
  out = np.empty(shape, values.dtype)

  def along(index):
    return (slice(None),) * axis + (index,)

  exact = weight == 0
  out[along(np.flatnonzero(exact))] = np.take(values, left[exact], axis=axis)
  between = np.flatnonzero(~exact)
  shape = [1] * values.ndim
  shape[axis] = len(between)
  w = weight[between].reshape(shape).astype(values.dtype)
  a = np.take(values, left[between], axis=axis)
  b = np.take(values, left[between] + 1, axis=axis)
  b -= a
  b *= w
  b += a
  out[along(between)] = b
  return out


def _upsample(values, coarse, fine) -> np.ndarray:
  """Trilinear interpolation from one level's lattice to the next's."""
  for axis in (1, 2, 3):
    values = _interpolate_axis(values, coarse, fine, axis)
  return values


def _embed(mask, coarse, fine) -> np.ndarray:
  """A coarse-lattice mask on the fine lattice, False at new points."""
  pos = np.searchsorted(fine, coarse)
  out = np.zeros((mask.shape[0],) + (len(fine),) * 3, bool)
  out[:, pos[:, None, None], pos[None, :, None], pos[None, None, :]] = mask
  return out


def _covered(opened, coarse, fine) -> np.ndarray:
  """Fine-lattice points inside (or on) an opened coarse cell."""
  c0, c1 = cell_pair(coarse, fine)
  # "Any of the 2 x 2 x 2 candidate cells" factors into one OR per axis.
  for axis in (1, 2, 3):
    opened = np.take(opened, c0, axis=axis) | np.take(opened, c1, axis=axis)
  return opened


def _lattice_points(grid, lattice, index) -> np.ndarray:
  """`(k, 3)` float32 points of flat indices into the `n^3` lattice."""
  n = len(lattice)
  ijk = lattice[np.stack(np.unravel_index(index, (n, n, n)), axis=-1)]
  return grid.index_to_points(ijk).astype(np.float32)


def _evaluate_points(fn, grid, todo, lattice, values, chunk_size,
                     batched) -> None:
  """Evaluates `fn` where `todo` and writes the results into `values`."""
  flat = todo.reshape(todo.shape[0], -1)
  counts = flat.sum(axis=1)
  width = int(counts.max())
  if width == 0:
    return
  rows = []
  for mask in flat:
    index = np.flatnonzero(mask)
    # Rows shorter than the widest repeat their last point (any point when
    # empty); the extra values are computed and dropped.
    index = np.resize(index, width) if index.size else np.zeros(width, int)
    rows.append(_lattice_points(grid, lattice, index))
  points = np.stack(rows)
  out = chunks.query_in_chunks(fn, points if batched else points[0],
                               chunk_size)
  if not isinstance(out, np.ndarray) or out.size != todo.shape[0] * width:
    raise ValueError("fn must return one scalar per point, (c,) or (b, c)")
  out = out.astype(np.float32).reshape(todo.shape[0], width)
  # Boolean indexing walks `todo` in C order: shape by shape, each in the
  # order of its flatnonzero, as the rows were built.
  values[todo] = np.concatenate(
    [out[row, :count] for row, count in enumerate(counts)])


def _evaluate_packed(row_fn, grid, todo, lattice, values,
                     chunk_size) -> None:
  """`_evaluate_points` for a batch through `row_fn`: each shape's points
  in rows of `chunk_size` (its last row padded by repeating its last
  point), `b` rows per call whatever shape each row belongs to, instead of
  every shape padded to the one with the most points."""
  b = todo.shape[0]
  flat = todo.reshape(b, -1)
  counts = flat.sum(axis=1)
  if not counts.any():
    return
  segments, owners, spans = [], [], []
  for shape, mask in enumerate(flat):
    index = np.flatnonzero(mask)
    if not index.size:
      continue
    rows = -(-index.size // chunk_size)
    index = np.resize(index, rows * chunk_size)
    index[counts[shape]:] = index[counts[shape] - 1]
    segments.append(_lattice_points(grid, lattice, index)
                    .reshape(rows, chunk_size, 3))
    owners += [shape] * rows
    spans.append((len(owners) - rows, len(owners), int(counts[shape])))
  points = np.concatenate(segments)
  owners = np.asarray(owners, np.int32)
  total = len(points)
  # Whole calls of `b` rows: the last call repeats the last row.
  calls = -(-total // b)
  keep = np.minimum(np.arange(calls * b), total - 1)
  points, owners = points[keep], owners[keep]
  # Every call is dispatched before the first result is read back.
  pending = [row_fn(points[k:k + b], owners[k:k + b])
             for k in range(0, calls * b, b)]
  out = np.concatenate([np.asarray(r, np.float32).reshape(b, chunk_size)
                        for r in pending])[:total]
  # Rows are shape by shape, each in its flatnonzero order, as `todo`'s
  # boolean index walks them.
  values[todo] = np.concatenate(
    [out[start:stop].reshape(-1)[:count] for start, stop, count in spans])


def check_levels(resolution: int, base_resolution: int) -> int:
  """Validates the resolutions; returns the stride of the base level."""
  for name, value in (("resolution", resolution),
                      ("base_resolution", base_resolution)):
    if not isinstance(value, int | np.integer) or value < 2:
      raise ValueError(f"{name} must be an integer >= 2, got {value!r}")
  stride = resolution // base_resolution
  if stride * base_resolution != resolution or stride & (stride - 1):
    raise ValueError(f"resolution must be base_resolution times a power of "
                     f"2, got resolution={resolution}, "
                     f"base_resolution={base_resolution}")
  return stride


def base_lattice(resolution: int = 128, base_resolution: int = 32,
                 padding: float = 1.5) -> Lattice:
  """The first level's lattice, `n` about `base_resolution + 1` points per
  axis: what `evaluate_multires` evaluates first.

  Several fields refined from the same coarse values (a method's occupied
  and uncertain fields) can evaluate them in one pass, on the lattice or on
  `base_points`, and hand them to `evaluate_multires` as `base_values`.
  """
  stride = check_levels(resolution, base_resolution)
  axis = VoxelGrid(resolution, padding).index_to_points(
    lattice_indices(resolution, stride)).astype(np.float32)
  return Lattice(x=axis, y=axis, z=axis)


def base_points(resolution: int = 128, base_resolution: int = 32,
                padding: float = 1.5) -> np.ndarray:
  """`base_lattice`'s points, `(n, n, n, 3)` float32."""
  lattice = base_lattice(resolution, base_resolution, padding)
  return lattice.points().reshape(*lattice.shape, 3)


def evaluate_multires(fn: Callable, level: float, *, resolution: int = 128,
                      base_resolution: int = 32, padding: float = 1.5,
                      chunk_size: int = 16384,
                      batch_size: int | None = None,
                      dilation: int = 1, margin: float = 0.0,
                      base_values: np.ndarray | None = None,
                      row_fn: Callable | None = None) -> MultiresGrid:
  """Evaluates a scalar field on the fine grid, densely only near a level.

  Args:
    fn: `(c, 3) -> (c,)`, or with `batch_size` `(b, c, 3) -> (b, c)`, the
      scalar field (occupancy logits, a class-vs-rest logit, a rule's
      `masked_field`); usually jitted.
    level: the iso-level whose neighbourhood is refined, in `fn`'s units
      (e.g. `logit(tau)`).
    resolution: final voxels per axis `r`, `base_resolution * 2^k`.
    base_resolution: cells per axis of the first, dense level.
    padding: cube side `1 + padding`.
    chunk_size: points per call of `fn`.
    batch_size: number of shapes `b`, or None for an unbatched `fn`.
    dilation: rings of neighbour cells refined around crossed cells; 1
      catches surfaces that cross a cell's faces between its corners.
    margin: also refine cells whose corner values come within `margin`
      of the level without crossing it (in `fn`'s units): a part thinner
      than a coarse cell shows only as corners just below the level.
    base_values: `fn` at `base_points(...)`, `(n, n, n)` (or `(b, n, n, n)`
      with `batch_size`), if already computed; else `fn` evaluates them.
    row_fn: with `batch_size` > 1, optionally the same field as
      `(points (b, c, 3), shapes (b,) int32) -> (b, c)`, row `k` evaluated
      for shape `shapes[k]` (`c = chunk_size`). The finer levels then pack
      each shape's points into whole rows instead of padding every shape
      to the one with the most points; the values are `fn`'s.

  Returns:
    A `MultiresGrid` on the `VoxelGrid(resolution, padding)` centres.
  """
  stride = check_levels(resolution, base_resolution)
  chunks.check_chunk_size(chunk_size)
  if not isinstance(dilation, int | np.integer) or dilation < 0:
    raise ValueError(f"dilation must be a non-negative integer, got "
                     f"{dilation!r}")
  if not margin >= 0:
    raise ValueError(f"margin must be >= 0, got {margin!r}")
  if batch_size is not None and (
      not isinstance(batch_size, int | np.integer) or batch_size < 1):
    raise ValueError(f"batch_size must be None or a positive integer, got "
                     f"{batch_size!r}")
  grid = VoxelGrid(resolution, padding)
  b = 1 if batch_size is None else batch_size
  lattice = lattice_indices(resolution, stride)
  shape = (b,) + (len(lattice),) * 3
  evaluated = np.ones(shape, bool)
  if base_values is None:
    values = np.zeros(shape, np.float32)
    _evaluate_points(fn, grid, evaluated, lattice, values, chunk_size,
                     batch_size is not None)
  else:
    values = np.asarray(base_values, np.float32)
    if values.shape != shape[batch_size is None:]:
      raise ValueError(f"base_values must have shape "
                       f"{shape[batch_size is None:]}, got {values.shape}")
    values = values.reshape(shape).copy()
  while stride > 1:
    opened = _near_level(values, level, margin)
    if dilation:
      opened = scipy.ndimage.binary_dilation(
        opened, np.ones((1, 3, 3, 3), bool), iterations=dilation)
    stride //= 2
    fine = lattice_indices(resolution, stride)
    values = _upsample(values, lattice, fine)
    evaluated = _embed(evaluated, lattice, fine)
    todo = _covered(opened, lattice, fine) & ~evaluated
    if row_fn is not None and b > 1:
      _evaluate_packed(row_fn, grid, todo, fine, values, chunk_size)
    else:
      _evaluate_points(fn, grid, todo, fine, values, chunk_size,
                       batch_size is not None)
    evaluated |= todo
    lattice = fine
  if batch_size is None:
    return MultiresGrid(values[0], evaluated[0])
  return MultiresGrid(values, evaluated)
