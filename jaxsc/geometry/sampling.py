"""Bilinear and trilinear sampling of channels-last feature arrays.

The equivalent of PyTorch `grid_sample(..., padding_mode="zeros",
align_corners=True)` as the official ConvONet decoder uses it, for points
given as unit-cube coordinates `c` (`jaxsc.geometry.coords`): the continuous
cell index along an axis is `c * (r - 1)`, so c = 0 and c = 1 hit the centres
of the first and last cells, and a corner outside `[0, r - 1]` contributes
zero. Grids are `(..., r, r, r, c)` in axis order (z, y, x) sampled at
coordinates (x, y, z); planes "ab" are `(..., r, r, c)` in order (b, a)
sampled at (a, b). Leading batch axes of features and points must match.

Corners are gathered as rows of the features flattened to `(cells, c)`, so
each corner is one contiguous load of c channels.

At the points of a lattice (the product of three coordinate axes) the
multilinear weights separate per axis, so `sample_grid_lattice` and
`sample_plane_lattice` interpolate one axis at a time: two slices per
output coordinate instead of 2^d corner rows per point, and a plane is
sampled once per (a, b) pair, not once per point.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np


def _corner_offsets(d: int) -> np.ndarray:
  """`(2^d, d)` int32 offsets of the corners of a unit d-cube."""
  return np.array(list(itertools.product((0, 1), repeat=d)), np.int32)


def _axis_taps(coords: jax.Array, r: int):
  """Per-axis linear interpolation taps at unit coordinates of any shape.

  Returns:
    `(lower, upper, w_lower, w_upper)`, each shaped like `coords`: clipped
    cell indices and their weights, zero for a cell outside `[0, r - 1]`
    (zero padding).
  """
  u = coords * (r - 1)
  lower = jnp.floor(u)
  frac = u - lower
  lower = lower.astype(jnp.int32)
  upper = lower + 1
  w_lower = jnp.where((lower >= 0) & (lower <= r - 1), 1.0 - frac, 0.0)
  w_upper = jnp.where((upper >= 0) & (upper <= r - 1), frac, 0.0)
  return (jnp.clip(lower, 0, r - 1), jnp.clip(upper, 0, r - 1), w_lower,
          w_upper)


def _interpolate(features: jax.Array, coords: jax.Array) -> jax.Array:
  """Multilinear interpolation with zero padding, d = coords.shape[-1]."""
  d = coords.shape[-1]
  batch = features.shape[:-d - 1]
  r, channels = features.shape[-2], features.shape[-1]
  if coords.shape[:-2] != batch:
    raise ValueError(f"points have batch shape {coords.shape[:-2]}, features "
                     f"{batch}")
  count = int(np.prod(batch, dtype=np.int64))
  m = coords.shape[-2]
  flat = features.reshape(count * r**d, channels)
  coords = coords.reshape(count, m, d)

  # Corner k takes, per axis, the lower or the upper tap of that axis; its
  # weight is the product of the axes' tap weights (zero outside).
  lower, upper, w_lower, w_upper = (t[:, :, None, :]
                                    for t in _axis_taps(coords, r))
  is_upper = jnp.asarray(_corner_offsets(d), bool)[None, None]  # (k, d)
  corner = jnp.where(is_upper, upper, lower)
  weight = jnp.prod(jnp.where(is_upper, w_upper, w_lower), axis=-1)

  index = corner[..., d - 1]
  for axis in range(d - 2, -1, -1):
    index = index * r + corner[..., axis]
  index = index + (jnp.arange(count, dtype=jnp.int32) * r**d)[:, None, None]
  rows = flat.at[index].get(mode="promise_in_bounds")
  out = jnp.einsum("bmk,bmkc->bmc", weight.astype(features.dtype), rows)
  return out.reshape(*batch, m, channels)


def sample_grid(grid: jax.Array, coords: jax.Array) -> jax.Array:
  """Trilinear samples of a feature volume, zero outside.

  Args:
    grid: `(..., r, r, r, c)` features, axis order (z, y, x).
    coords: `(..., m, 3)` unit-cube coordinates (x, y, z).

  Returns:
    `(..., m, c)` features at the points.
  """
  if grid.ndim < 4 or len(set(grid.shape[-4:-1])) != 1:
    raise ValueError(f"grid must be (..., r, r, r, c), got {grid.shape}")
  if coords.shape[-1] != 3:
    raise ValueError(f"coords must be (..., m, 3), got {coords.shape}")
  return _interpolate(grid, coords)


def sample_plane(plane: jax.Array, coords: jax.Array) -> jax.Array:
  """Bilinear samples of a feature plane, zero outside.

  Args:
    plane: `(..., r, r, c)` features of plane "ab", axis order (b, a).
    coords: `(..., m, 2)` unit-square coordinates (a, b).

  Returns:
    `(..., m, c)` features at the points.
  """
  if plane.ndim < 3 or plane.shape[-3] != plane.shape[-2]:
    raise ValueError(f"plane must be (..., r, r, c), got {plane.shape}")
  if coords.shape[-1] != 2:
    raise ValueError(f"coords must be (..., m, 2), got {coords.shape}")
  return _interpolate(plane, coords)


def _interpolate_axis(features: jax.Array, axis: int,
                      coords: jax.Array) -> jax.Array:
  """Linear interpolation of one axis of `features` at `(n,)` coordinates.

  `axis` is negative, counted from the end of `(..., r, ..., c)`; the
  result has `n` entries along it.
  """
  lower, upper, w_lower, w_upper = _axis_taps(coords,
                                               features.shape[axis])
  shape = [1] * features.ndim
  shape[axis] = coords.shape[0]
  w_lower = w_lower.reshape(shape).astype(features.dtype)
  w_upper = w_upper.reshape(shape).astype(features.dtype)
  return (jnp.take(features, lower, axis=axis) * w_lower
          + jnp.take(features, upper, axis=axis) * w_upper)


def sample_grid_lattice(grid: jax.Array, cx: jax.Array, cy: jax.Array,
                        cz: jax.Array) -> jax.Array:
  """Trilinear samples of a feature volume at every lattice point.

  Equal (to rounding) to `sample_grid` at the points `(cx[i], cy[j],
  cz[k])`, zero outside.

  Args:
    grid: `(..., r, r, r, c)` features, axis order (z, y, x).
    cx, cy, cz: `(mx,)`, `(my,)`, `(mz,)` unit-cube coordinates per axis.

  Returns:
    `(..., mx, my, mz, c)` features, axis order (x, y, z).
  """
  if grid.ndim < 4 or len(set(grid.shape[-4:-1])) != 1:
    raise ValueError(f"grid must be (..., r, r, r, c), got {grid.shape}")
  # x first: lattice chunks are thin along x, so the volume shrinks most.
  out = _interpolate_axis(grid, -2, cx)
  out = _interpolate_axis(out, -3, cy)
  out = _interpolate_axis(out, -4, cz)
  return jnp.swapaxes(out, -4, -2)


def sample_plane_lattice(plane: jax.Array, ca: jax.Array,
                         cb: jax.Array) -> jax.Array:
  """Bilinear samples of a feature plane at every pair of coordinates.

  Args:
    plane: `(..., r, r, c)` features of plane "ab", axis order (b, a).
    ca, cb: `(ma,)`, `(mb,)` unit coordinates along a and b.

  Returns:
    `(..., ma, mb, c)` features, axis order (a, b).
  """
  if plane.ndim < 3 or plane.shape[-3] != plane.shape[-2]:
    raise ValueError(f"plane must be (..., r, r, c), got {plane.shape}")
  out = _interpolate_axis(plane, -2, ca)
  out = _interpolate_axis(out, -3, cb)
  return jnp.swapaxes(out, -3, -2)
