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

import jax
import numpy as np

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


def dilate_cells(mask: np.ndarray, rings: int) -> np.ndarray:
  """`(b, n, n, n)` cells -> the same with `rings` rings of neighbours
  (26-connected) added, each shape on its own: `scipy.ndimage.
  binary_dilation` by a 3^3 cube, as three one-axis passes of shifted ORs
  (several times faster)."""
  for _ in range(rings):
    for axis in (1, 2, 3):
      def part(start, stop, axis=axis):
        return (slice(None),) * axis + (slice(start, stop),)

      grown = mask.copy()
      grown[part(1, None)] |= mask[part(None, -1)]
      grown[part(None, -1)] |= mask[part(1, None)]
      mask = grown
  return mask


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


def _runs(*indices) -> list[tuple[int, int, tuple[slice, ...]]]:
  """Equal-length increasing index arrays cut into runs in which every
  array steps by one constant: `(k0, k1, slices)`, positions `k0:k1` of
  the arrays as one basic slice each (strided copies instead of gathers)."""
  n, runs, k0 = len(indices[0]), [], 0
  while k0 < n:
    k1 = k0 + 1
    if k1 < n:
      steps = [int(ix[k1] - ix[k0]) for ix in indices]
      if min(steps) > 0:
        while k1 + 1 < n and all(int(ix[k1 + 1] - ix[k1]) == step
                                 for ix, step in zip(indices, steps,
                                                     strict=True)):
          k1 += 1
        k1 += 1
    runs.append((k0, k1, tuple(
      slice(int(ix[k0]), int(ix[k1 - 1]) + 1,
            max(1, int(ix[k1 - 1] - ix[k0]) // max(1, k1 - k0 - 1)))
      for ix in indices)))
    k0 = k1
  return runs


def _interpolate_axis(values, coarse, fine, axis: int) -> np.ndarray:
  """Linear interpolation of a lattice axis at finer lattice positions.

  Positions on a coarse one (weight 0) are copied, the others computed as
  `a + w (b - a)`: the same values bit for bit as that formula everywhere
  (`multires_device` uses it). Both are done run by run of evenly spaced
  positions with basic slices, several times faster than gathering them.
  """
  left, weight = axis_weights(coarse, fine)
  shape = list(values.shape)
  shape[axis] = len(fine)
  out = np.empty(shape, values.dtype)

  def along(index):
    return (slice(None),) * axis + (index,)

  exact = np.flatnonzero(weight == 0)
  for _, _, (to, source) in _runs(exact, left[exact]):
    out[along(to)] = values[along(source)]
  between = np.flatnonzero(weight != 0)
  w = weight[between].astype(values.dtype)
  shape = [1] * values.ndim
  for k0, k1, (to, a, b) in _runs(between, left[between],
                                  left[between] + 1):
    shape[axis] = k1 - k0
    d = values[along(b)] - values[along(a)]
    d *= w[k0:k1].reshape(shape)
    d += values[along(a)]
    out[along(to)] = d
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


def _leaves(out, count: int) -> list[np.ndarray]:
  """A field function's output, one array or a tuple of one per field, as
  float32 arrays of `count` values each."""
  leaves = list(out) if isinstance(out, tuple | list) else [out]
  if not all(isinstance(leaf, np.ndarray) and leaf.size == count
             for leaf in leaves):
    raise ValueError("fn must return one scalar per point, (c,) or (b, c), "
                     "or a tuple of those, one per field")
  return [leaf.astype(np.float32) for leaf in leaves]


def _evaluate_points(fn, grid, todo, lattice, chunk_size,
                     batched) -> list[np.ndarray]:
  """`fn` where `todo`: one float32 array per field, in the order in which
  boolean indexing walks `todo` (C order: shape by shape, each in the
  order of its flatnonzero, as the rows are built)."""
  flat = todo.reshape(todo.shape[0], -1)
  counts = flat.sum(axis=1)
  width = int(counts.max())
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
  return [np.concatenate([leaf.reshape(todo.shape[0], width)[row, :count]
                          for row, count in enumerate(counts)])
          for leaf in _leaves(out, todo.shape[0] * width)]


def _evaluate_packed(row_fn, grid, todo, lattice,
                     chunk_size) -> list[np.ndarray]:
  """`_evaluate_points` for a batch through `row_fn`: each shape's points
  in rows of `chunk_size` (its last row padded by repeating its last
  point), `b` rows per call whatever shape each row belongs to, instead of
  every shape padded to the one with the most points."""
  b = todo.shape[0]
  flat = todo.reshape(b, -1)
  counts = flat.sum(axis=1)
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
  fields = zip(*(_leaves(jax.device_get(r), b * chunk_size)
                 for r in pending), strict=True)
  out = [np.concatenate([leaf.reshape(b, chunk_size) for leaf in field]
                        )[:total] for field in fields]
  # Rows are shape by shape, each in its flatnonzero order, as `todo`'s
  # boolean index walks them.
  return [np.concatenate([leaf[start:stop].reshape(-1)[:count]
                          for start, stop, count in spans]) for leaf in out]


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
  return evaluate_multires_fields(
    fn, (level,), resolution=resolution, base_resolution=base_resolution,
    padding=padding, chunk_size=chunk_size, batch_size=batch_size,
    dilation=dilation, margins=(margin,),
    base_values=None if base_values is None else (base_values,),
    row_fn=row_fn)[0]


def evaluate_multires_fields(
    fn: Callable, levels, *, resolution: int = 128,
    base_resolution: int = 32, padding: float = 1.5,
    chunk_size: int = 16384, batch_size: int | None = None,
    dilation: int = 1, margins=None, base_values=None,
    row_fn: Callable | None = None) -> list[MultiresGrid]:
  """`evaluate_multires` of several fields that one call of `fn` gives
  together (a trinary head's occupied and uncertain field).

  Each field refines the cells near its own level, exactly as
  `evaluate_multires` of it alone would, and each level calls `fn` once,
  on the union of the fields' points: a point two fields want costs one
  evaluation, and a batch waits on the device once per level, not once per
  level and field.

  Args:
    fn: as `evaluate_multires`' but returning a tuple of `k` fields.
    levels: the `k` fields' iso-levels.
    resolution, base_resolution, padding, chunk_size, batch_size, dilation:
      as `evaluate_multires`'.
    margins: `k` margins (`evaluate_multires`' `margin`); None: all 0.
    base_values: `k` arrays, `evaluate_multires`' `base_values`, or None.
    row_fn: as `evaluate_multires`' but returning the `k` fields.

  Returns:
    The `k` fields' `MultiresGrid`s, each with its own `evaluated`.
  """
  stride = check_levels(resolution, base_resolution)
  chunks.check_chunk_size(chunk_size)
  k = len(levels)
  margins = (0.0,) * k if margins is None else tuple(margins)
  if not isinstance(dilation, int | np.integer) or dilation < 0:
    raise ValueError(f"dilation must be a non-negative integer, got "
                     f"{dilation!r}")
  if len(margins) != k or not all(m >= 0 for m in margins):
    raise ValueError(f"margin(s) must be {k} values >= 0, got {margins!r}")
  if batch_size is not None and (
      not isinstance(batch_size, int | np.integer) or batch_size < 1):
    raise ValueError(f"batch_size must be None or a positive integer, got "
                     f"{batch_size!r}")
  grid = VoxelGrid(resolution, padding)
  b = 1 if batch_size is None else batch_size
  lattice = lattice_indices(resolution, stride)
  shape = (b,) + (len(lattice),) * 3
  batched = batch_size is not None
  packed = row_fn is not None and b > 1

  def evaluate(todo, fine):
    if packed:
      return _evaluate_packed(row_fn, grid, todo, fine, chunk_size)
    return _evaluate_points(fn, grid, todo, fine, chunk_size, batched)

  if base_values is None:
    everywhere = np.ones(shape, bool)
    values = [np.zeros(shape, np.float32) for _ in range(k)]
    for value, out in zip(values, _evaluate_points(
        fn, grid, everywhere, lattice, chunk_size, batched), strict=True):
      value[everywhere] = out
  else:
    if len(base_values) != k:
      raise ValueError(f"base_values must hold {k} arrays, got "
                       f"{len(base_values)}")
    values = []
    for value in base_values:
      value = np.asarray(value, np.float32)
      if value.shape != shape[not batched:]:
        raise ValueError(f"base_values must have shape "
                         f"{shape[not batched:]}, got {value.shape}")
      values.append(value.reshape(shape).copy())
  evaluated = [np.ones(shape, bool) for _ in range(k)]
  while stride > 1:
    opened = [_near_level(v, level, margin)
              for v, level, margin in zip(values, levels, margins,
                                          strict=True)]
    opened = [dilate_cells(o, dilation) for o in opened]
    stride //= 2
    fine = lattice_indices(resolution, stride)
    values = [_upsample(v, lattice, fine) for v in values]
    evaluated = [_embed(e, lattice, fine) for e in evaluated]
    todo = [_covered(o, lattice, fine) & ~e
            for o, e in zip(opened, evaluated, strict=True)]
    union = np.logical_or.reduce(todo) if k > 1 else todo[0]
    if union.any():
      out = evaluate(union, fine)
      for field in range(k):
        # The union's values in its boolean-index order; this field's
        # points among them.
        mine = out[field] if k == 1 else out[field][todo[field][union]]
        values[field][todo[field]] = mine
        evaluated[field] |= todo[field]
    lattice = fine
  if not batched:
    return [MultiresGrid(v[0], e[0]) for v, e in zip(values, evaluated,
                                                      strict=True)]
  return [MultiresGrid(v, e) for v, e in zip(values, evaluated, strict=True)]
