"""Net-frame points to unit-cube coordinates, plane projections and cells.

Every array of points is `[..., 3]` (x, y, z) in the net frame. The model's
cube `[-(1+padding)/2, (1+padding)/2]^3` maps to the unit cube `[0, 1]^3` of
*coordinates* `c`, as in the official implementation (method brief §1.2).
Grids are stored with axis order (z, y, x), so the flat cell index is
`ix + r * (iy + r * iz)`; a plane named "ab" is stored with its first axis
along b and its second along a, so its flat index is `ia + r * ib`.

Functions take `xnp=np` so data workers (numpy) and jit (jax.numpy) share
them.
"""

from __future__ import annotations

import numpy as np

PLANES = ("xy", "xz", "yz")
_PLANE_AXES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def normalize_coordinates(points, padding: float, xnp=np):
  """Maps net-frame points to unit-cube coordinates, `c = p/(1+pad) + 0.5`.

  No clamping: a point outside the cube keeps a coordinate outside [0, 1],
  so the decoder's zero padding fades its features out (as the official
  mugs code does; the original ConvONet clamped to [0, 1 - 1e-3]). The
  encoder clamps cell indices instead (`cell_index`).

  Args:
    points: `(..., 3)` float net-frame points (any last size works).
    padding: the cube's padding, > -1.
    xnp: numpy or jax.numpy.

  Returns:
    `(..., 3)` coordinates, the cube mapped to [0, 1].
  """
  if padding <= -1:
    raise ValueError(f"padding must be > -1, got {padding}")
  return points / (1.0 + padding) + 0.5


def plane_coordinates(coords, plane: str):
  """The two coordinates of a plane, in the order of its name.

  Args:
    coords: `(..., 3)` unit-cube coordinates.
    plane: "xy", "xz" or "yz".

  Returns:
    `(..., 2)` coordinates (a, b) of the plane "ab".
  """
  if plane not in _PLANE_AXES:
    raise ValueError(f"plane must be one of {PLANES}, got {plane!r}")
  a, b = _PLANE_AXES[plane]
  return coords[..., [a, b]]


def cell_index(coords, resolution: int, xnp=np):
  """Integer cell of each coordinate, `clip(floor(c * r), 0, r - 1)`.

  Points outside the cube land in the border cells, as in the official
  encoder.

  Args:
    coords: `(..., d)` unit-cube coordinates.
    resolution: r, cells per axis.
    xnp: numpy or jax.numpy.

  Returns:
    `(..., d)` int32 cell indices in [0, r - 1].
  """
  if resolution < 1:
    raise ValueError(f"resolution must be >= 1, got {resolution}")
  cells = xnp.floor(coords * resolution).astype(xnp.int32)
  return xnp.clip(cells, 0, resolution - 1)


def flat_cell_index(coords, resolution: int, xnp=np):
  """Row-major flat cell index of unit-cube coordinates.

  Args:
    coords: `(..., d)` unit-cube coordinates, d = 3 (x, y, z) for a grid
      stored as (z, y, x), d = 2 (a, b) for a plane stored as (b, a).
    resolution: r, cells per axis.
    xnp: numpy or jax.numpy.

  Returns:
    `(...)` int32 indices into the flattened `r^d` cells:
    `i_0 + r * (i_1 + r * i_2)`.
  """
  cells = cell_index(coords, resolution, xnp=xnp)
  flat = cells[..., -1]
  for axis in range(cells.shape[-1] - 2, -1, -1):
    flat = flat * resolution + cells[..., axis]
  return flat
