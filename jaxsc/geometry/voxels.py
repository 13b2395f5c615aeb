"""Occupancy voxel grids over the padded cube of the net frame.

Points are `[..., 3]` in the net frame (CONVENTIONS.md). A grid of resolution
`r` covers the model's cube `[-h, h]^3`, `h = (1 + padding) / 2`, with `r`
voxels of side `2h / r` per axis. Voxel `(i, j, k)` is indexed in axis order
(x, y, z), x slowest as in the official voxel baselines, and its centre is
`-h + (index + 0.5) * 2h / r`. A point belongs to the voxel whose cell holds
it, which is also the voxel with the nearest centre; points on the cube's
faces belong to the boundary voxels, points outside it to none.

These are the voxel baselines' input (`voxelize`), output lookup (`lookup`)
and training targets (`transfer_nearest` in a jitted step,
`transfer_nearest_kdtree` in numpy data workers, `evaluate_at_centres`
for an occupancy oracle).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

# Logit for query points outside the cube: the grid says nothing there, and
# -1e6 is the value the official mesh extraction pads its grids with, so
# sigmoid gives exactly 0 (free) and the spread over samples is 0.
OUTSIDE_LOGIT = -1e6


def half_extent(padding: float) -> float:
  """Half the side of the model's cube, `(1 + padding) / 2`."""
  if padding < 0:
    raise ValueError(f"padding must be >= 0, got {padding}")
  return (1.0 + padding) / 2.0


def _check_resolution(resolution: int) -> None:
  if int(resolution) != resolution or resolution < 1:
    raise ValueError(f"resolution must be a positive int, got {resolution!r}")


def _check_points(points: jax.Array, name: str = "points") -> None:
  if points.ndim < 2 or points.shape[-1] != 3:
    raise ValueError(f"{name} must be (..., n, 3), got shape {points.shape}")


def voxel_centres(resolution: int, padding: float) -> jax.Array:
  """Centres of every voxel of the grid.

  Args:
    resolution: voxels per axis, `r`.
    padding: the model's padding.

  Returns:
    `(r, r, r, 3)` float32 centres; `[i, j, k]` holds the (x, y, z) centre of
    voxel `(i, j, k)`.
  """
  _check_resolution(resolution)
  h = half_extent(padding)
  axis = -h + (jnp.arange(resolution, dtype=jnp.float32) + 0.5) * (
    2.0 * h / resolution)
  return jnp.stack(jnp.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)


def voxel_indices(points: jax.Array, resolution: int,
                  padding: float) -> tuple[jax.Array, jax.Array]:
  """The voxel holding each point and whether the point is in the cube.

  Args:
    points: `(..., 3)` net-frame points.
    resolution: voxels per axis, `r`.
    padding: the model's padding.

  Returns:
    `(index, inside)`: `(..., 3)` int32 (x, y, z) voxel indices in
    `[0, r)` (clipped, so only meaningful where `inside`), and `(...)` bool,
    True where `|p|_inf <= h`.
  """
  _check_resolution(resolution)
  h = half_extent(padding)
  scaled = (points + h) * (resolution / (2.0 * h))
  index = jnp.clip(jnp.floor(scaled), 0, resolution - 1).astype(jnp.int32)
  inside = jnp.all(jnp.abs(points) <= h, axis=-1)
  return index, inside


def _flat_index(index: jax.Array, resolution: int) -> jax.Array:
  """Row-major (x slowest) flat index of `(..., 3)` voxel indices."""
  return (index[..., 0] * resolution + index[..., 1]) * resolution + (
    index[..., 2])


def voxelize(points: jax.Array, mask: jax.Array, resolution: int,
             padding: float) -> jax.Array:
  """Occupancy grid of padded point clouds: 1 where a real point falls.

  Args:
    points: `(..., n, 3)` net-frame points; padded rows hold any value.
    mask: `(..., n)` bool, True for real points. Padded points and points
      outside the cube are ignored.
    resolution: voxels per axis, `r`.
    padding: the model's padding.

  Returns:
    `(..., r, r, r)` float32 grid of 0 and 1, axis order (x, y, z).
  """
  _check_points(points)
  if mask.shape != points.shape[:-1]:
    raise ValueError(f"mask must have shape {points.shape[:-1]} (points' "
                     f"leading dims), got {mask.shape}")
  batch_shape, n = points.shape[:-2], points.shape[-2]
  flat_points = points.reshape(-1, n, 3)
  index, inside = voxel_indices(flat_points, resolution, padding)
  cells = resolution ** 3
  # Ignored points go to one extra cell, dropped below, so that the scatter
  # keeps a static shape.
  flat = jnp.where(inside & mask.reshape(-1, n), _flat_index(index, resolution),
                   cells)
  rows = jnp.arange(flat.shape[0])[:, None]
  grid = jnp.zeros((flat.shape[0], cells + 1), jnp.float32)
  grid = grid.at[rows, flat].set(1.0)
  return grid[:, :cells].reshape(*batch_shape, resolution, resolution,
                                 resolution)


def lookup(voxels: jax.Array, points: jax.Array, padding: float) -> jax.Array:
  """Value of the nearest voxel centre at each query point.

  Args:
    voxels: `(b, r, r, r)` values (logits) over the cube, axis order
      (x, y, z).
    points: `(b, m, 3)` net-frame query points.
    padding: the padding of the cube the grid covers.

  Returns:
    `(b, m)` the value of the voxel holding each point; `OUTSIDE_LOGIT` for
    points outside the cube, where the grid knows nothing.
  """
  _check_points(points)
  r = voxels.shape[-1]
  if voxels.ndim != 4 or voxels.shape[1:] != (r, r, r):
    raise ValueError(f"voxels must be (b, r, r, r), got {voxels.shape}")
  if points.ndim != 3 or points.shape[0] != voxels.shape[0]:
    raise ValueError(f"points must be (b, m, 3) with b = {voxels.shape[0]}, "
                     f"got {points.shape}")
  index, inside = voxel_indices(points, r, padding)
  values = jnp.take_along_axis(voxels.reshape(voxels.shape[0], -1),
                               _flat_index(index, r), axis=1)
  return jnp.where(inside, values, jnp.asarray(OUTSIDE_LOGIT, values.dtype))


def transfer_nearest(points: jax.Array, values: jax.Array, resolution: int,
                     padding: float, mask: jax.Array | None = None,
                     max_pairs: int = 2 ** 23) -> jax.Array:
  """Gives every voxel centre the value of its nearest (real) point.

  This is how the official baselines build voxel targets from labelled
  query points (a KD-tree query from each centre, over all ~100k loaded
  points of a view). Brute force here, `O(b r^3 m)` (b = 32, r = 40,
  m = 2048: 4e9 distances, seconds on a CPU, milliseconds on a GPU). From a
  few thousand training queries the targets are coarse (64^3 centres share
  2048 points); a data pipeline does better with `transfer_nearest_kdtree`
  over all of a view's query points, or `evaluate_at_centres` and an
  oracle.

  Args:
    points: `(b, m, 3)` net-frame query points.
    values: `(b, m)` their values, e.g. the true occupancy (0 or 1). Trinary
      labels do not give occupancy: label 2 marks free and occupied points.
    resolution: voxels per axis, `r`.
    padding: the model's padding.
    mask: optional `(b, m)` bool, True for real points; each cloud needs at
      least one.
    max_pairs: centre-point distances held at once; bounds the memory.

  Returns:
    `(b, r, r, r)` values, axis order (x, y, z), dtype of `values`.
  """
  points, values = jnp.asarray(points), jnp.asarray(values)
  _check_points(points)
  if points.ndim != 3:
    raise ValueError(f"points must be (b, m, 3), got {points.shape}")
  if values.shape != points.shape[:2]:
    raise ValueError(f"values must have shape {points.shape[:2]}, got "
                     f"{values.shape}")
  if mask is None:
    mask = jnp.ones(points.shape[:2], bool)
  elif mask.shape != points.shape[:2]:
    raise ValueError(f"mask must have shape {points.shape[:2]}, got "
                     f"{mask.shape}")
  (b, m, _), r = points.shape, resolution
  centres = voxel_centres(r, padding).reshape(-1, 3)
  chunk = int(min(centres.shape[0], max(1, max_pairs // (b * m))))
  centres = jnp.pad(centres, ((0, -centres.shape[0] % chunk), (0, 0)))
  # |c - q|^2 = |c|^2 - 2 c.q + |q|^2; |c|^2 is the same for every point of
  # a centre, so the argmin needs only the matrix product and |q|^2.
  norms = jnp.where(jnp.asarray(mask), jnp.sum(points * points, -1), jnp.inf)

  def nearest(block):
    dist = norms[:, None, :] - 2.0 * jnp.einsum("kd,bmd->bkm", block, points)
    return jnp.take_along_axis(values, jnp.argmin(dist, axis=-1), axis=1)

  out = jax.lax.map(nearest, centres.reshape(-1, chunk, 3))
  out = jnp.moveaxis(out, 1, 0).reshape(b, -1)[:, :r ** 3]
  return out.reshape(b, r, r, r)


def transfer_nearest_kdtree(points: np.ndarray, values: np.ndarray,
                            resolution: int, padding: float) -> np.ndarray:
  """`transfer_nearest` for one view on the host, with a KD-tree.

  As the official `VoxelizePoints` transform; fast enough for the ~100k
  query points of a view in numpy data workers.

  Args:
    points: `(m, 3)` net-frame query points, m >= 1.
    values: `(m,)` their values.
    resolution: voxels per axis, `r`.
    padding: the model's padding.

  Returns:
    `(r, r, r)` values, axis order (x, y, z), dtype of `values`.
  """
  points, values = np.asarray(points), np.asarray(values)
  if points.ndim != 2 or points.shape[-1] != 3 or len(points) < 1:
    raise ValueError(f"points must be (m, 3) with m >= 1, got "
                     f"{points.shape}")
  if values.shape != points.shape[:1]:
    raise ValueError(f"values must have shape {points.shape[:1]}, got "
                     f"{values.shape}")
  _check_resolution(resolution)
  h = half_extent(padding)
  axis = -h + (np.arange(resolution) + 0.5) * (2.0 * h / resolution)
  centres = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1)
  # Imported here: the voxel net's module is loaded by every completion,
  # which needs no k-d tree (scipy.spatial is a tenth of a start).
  from scipy import spatial

  _, nearest = spatial.cKDTree(points).query(centres.reshape(-1, 3))
  return values[nearest].reshape(resolution, resolution, resolution)


def evaluate_at_centres(occupancy_fn: Callable[[jax.Array], jax.Array],
                        resolution: int, padding: float) -> jax.Array:
  """Evaluates an occupancy function (an oracle) at every voxel centre.

  Args:
    occupancy_fn: maps `(k, 3)` net-frame points to `(k,)` values; a mesh
      oracle must first take the points to its own frame.
    resolution: voxels per axis, `r`.
    padding: the model's padding.

  Returns:
    `(r, r, r)` values, axis order (x, y, z).
  """
  centres = voxel_centres(resolution, padding).reshape(-1, 3)
  out = jnp.asarray(occupancy_fn(centres))
  if out.shape != (centres.shape[0],):
    raise ValueError(f"occupancy_fn must map (k, 3) points to (k,) values, "
                     f"got {out.shape} for k = {centres.shape[0]}")
  return out.reshape(resolution, resolution, resolution)
