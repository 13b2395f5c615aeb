"""Dense evaluation of a query function on the voxel centres of the cube.

A `VoxelGrid` of resolution `r` covers the model's cube `[-h, h]^3`,
`h = (1 + padding) / 2` (padding 1.5: `[-1.25, 1.25]^3`), with `r` voxels of
side `2h / r` per axis; values live at the voxel centres
`-h + (i + 0.5) * 2h / r`, as in the official mesh generation and in
`geometry/voxels.py`. Grid arrays are `(r, r, r)` (or `(b, r, r, r)`)
indexed `[x, y, z]`, x slowest; flat index `(i * r + j) * r + k`.

Points are generated chunk by chunk, so a 256^3 evaluation holds one chunk
of points and the float32 result, never the 16.7 M x 3 point array.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable

import jax
import numpy as np

from jaxsc.meshing import chunks
from jaxsc.types import Lattice


@dataclasses.dataclass(frozen=True)
class VoxelGrid:
  """Voxel centres of the padded cube, centred on the origin.

  Attributes:
    resolution: voxels per axis, `r >= 2`.
    padding: the cube's side is `1 + padding`.
  """

  resolution: int = 128
  padding: float = 1.5

  def __post_init__(self):
    if not isinstance(self.resolution, int | np.integer) or (
        self.resolution < 2):
      raise ValueError(f"resolution must be an integer >= 2, got "
                       f"{self.resolution!r}")
    if not self.padding > -1.0:
      raise ValueError(f"padding must exceed -1 (cube side 1 + padding), "
                       f"got {self.padding}")

  @property
  def num_points(self) -> int:
    """`r^3`."""
    return int(self.resolution) ** 3

  @property
  def voxel_size(self) -> float:
    """Side of one voxel, `(1 + padding) / r`."""
    return (1.0 + self.padding) / self.resolution

  @property
  def origin(self) -> float:
    """Coordinate of the first voxel centre on every axis."""
    return -(1.0 + self.padding) / 2.0 + self.voxel_size / 2.0

  def axis(self) -> np.ndarray:
    """`(r,)` float32 voxel-centre coordinates along one axis."""
    return self.index_to_points(np.arange(self.resolution)).astype(
      np.float32)

  def index_to_points(self, index) -> np.ndarray:
    """Maps grid index coordinates (integer or fractional) to the frame.

    Args:
      index: `(...)` index coordinates, e.g. `(k, 3)` marching-cubes
        vertices in voxel units.

    Returns:
      `(...)` float64 coordinates `origin + index * voxel_size`.
    """
    return self.origin + np.asarray(index, np.float64) * self.voxel_size

  def points(self, flat_index) -> np.ndarray:
    """Voxel centres of flat indices.

    Args:
      flat_index: `(k,)` integers in `[0, r^3)`.

    Returns:
      `(k, 3)` float32 centres, columns (x, y, z).
    """
    r = self.resolution
    ijk = np.stack(np.unravel_index(flat_index, (r, r, r)), axis=-1)
    return self.index_to_points(ijk).astype(np.float32)


def interpolate(values, index, outside: float) -> np.ndarray:
  """Trilinear interpolation of a voxel-centre grid at fractional indices.

  The grid is taken as padded by one layer of voxels holding `outside` on
  every side, as marching cubes pads it (`marching.PAD_VALUE`), so the
  interpolated field crosses a level where the grid's mesh does: on the
  mesh's vertices that lie on grid edges (all but the points marching
  cubes adds inside ambiguous cells) it equals the level. Points more than
  one voxel beyond the grid get `outside`.

  Args:
    values: `(r, r, r)` field indexed `[x, y, z]`.
    index: `(n, 3)` finite index coordinates (`VoxelGrid.index_to_points`
      maps them to the grid's frame).
    outside: the value of the padding voxels.

  Returns:
    `(n,)` float64 interpolated values.
  """
  values = np.asarray(values)
  index = np.asarray(index, np.float64)
  if values.ndim != 3 or len(set(values.shape)) != 1:
    raise ValueError(f"values: expected a cubic (r, r, r) grid, got shape "
                     f"{values.shape}")
  if index.ndim != 2 or index.shape[1] != 3:
    raise ValueError(f"index: expected (n, 3), got shape {index.shape}")
  if not np.isfinite(index).all():
    raise ValueError("index: contains NaN or infinite entries")
  r = values.shape[0]
  # Far outside: every corner is padding (and int64 cannot overflow).
  index = np.clip(index, -2.0, r + 1.0)
  base = np.floor(index).astype(np.int64)
  frac = index - base
  out = np.zeros(len(index))
  for corner in itertools.product((0, 1), repeat=3):
    at = base + np.asarray(corner)
    weight = np.prod(np.where(np.asarray(corner, bool), frac, 1.0 - frac),
                     axis=1)
    valid = ((at >= 0) & (at < r)).all(axis=1)
    inside = np.clip(at, 0, r - 1)
    value = values[inside[:, 0], inside[:, 1], inside[:, 2]]
    out += weight * np.where(valid, value, outside)
  return out


def evaluate_grid(fn: Callable, *, resolution: int = 128,
                  padding: float = 1.5,
                  chunk_size: int = chunks.DEFAULT_CHUNK_SIZE,
                  batch_size: int | None = None, lattice: bool = False):
  """Evaluates a query function at every voxel centre of the cube.

  Args:
    fn: `(c, 3) -> pytree of (c, ...)`, or with `batch_size`
      `(b, c, 3) -> pytree of (b, c, ...)` (the same points for every
      shape), `c = chunk_size`; usually jitted. With `lattice`, `fn` takes
      a `Lattice` of whole x-slices of the grid instead of points and
      returns the same per-point outputs.
    resolution: voxels per axis, `r`.
    padding: cube side `1 + padding`.
    chunk_size: points per call of `fn`; with `lattice`, rounded down to
      whole slices of `r^2` points (at least one).
    batch_size: number of shapes `b` the query function evaluates at once,
      or None for an unbatched function.
    lattice: call `fn` on `Lattice` slabs (see `fn`).

  Returns:
    `fn`'s pytree with leaves `(r, r, r, ...)` or `(b, r, r, r, ...)`, as
    numpy arrays indexed `[x, y, z]`.
  """
  grid = VoxelGrid(resolution, padding)
  chunks.check_chunk_size(chunk_size)
  if batch_size is not None and (
      not isinstance(batch_size, int | np.integer) or batch_size < 1):
    raise ValueError(f"batch_size must be None or a positive integer, got "
                     f"{batch_size!r}")
  total = grid.num_points
  point_axis = 0 if batch_size is None else 1
  if lattice:
    flat = _evaluate_slabs(fn, grid, chunk_size, point_axis)
    return _unflatten(flat, point_axis, resolution)

  def make_chunk(start: int) -> np.ndarray:
    # Clamping the indices pads the last chunk with its final point.
    index = np.minimum(np.arange(start, start + chunk_size), total - 1)
    points = grid.points(index)
    if batch_size is None:
      return points
    return np.broadcast_to(points, (batch_size, *points.shape))

  flat = chunks.map_chunks(fn, make_chunk, total, chunk_size, point_axis)
  return _unflatten(flat, point_axis, resolution)


def _evaluate_slabs(fn: Callable, grid: VoxelGrid, chunk_size: int,
                    point_axis: int):
  """`fn` on `Lattice` slabs of whole x-slices; flat per-point outputs."""
  r = grid.resolution
  slices = max(1, min(r, chunk_size // (r * r)))
  axis = grid.axis()

  def make_chunk(start: int) -> Lattice:
    # Clamping repeats the last slice in the final slab.
    first = start // (r * r)
    x = axis[np.minimum(np.arange(first, first + slices), r - 1)]
    return Lattice(x=x, y=axis, z=axis)

  return chunks.map_chunks(fn, make_chunk, grid.num_points,
                           slices * r * r, point_axis)


def _unflatten(tree, point_axis: int, resolution: int):
  """Reshapes the flat point axis of every leaf into `(r, r, r)`."""
  def one(leaf):
    shape = (*leaf.shape[:point_axis], resolution, resolution, resolution,
             *leaf.shape[point_axis + 1:])
    return leaf.reshape(shape)

  return jax.tree.map(one, tree)
