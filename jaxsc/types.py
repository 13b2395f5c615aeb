"""Typed pytrees that flow through jaxsc.

Dimension names used in every shape annotation of the package:
  b  batch (shapes or views)      n  input points per cloud
  m  query points                 r  grid or plane resolution
  c  feature channels             s  stochastic samples (dropout, VAE)

Every array of points is `[..., 3]` in the *net frame* (see README, "Frames"):
gravity-aligned, z up, x the horizontal direction the camera looks along,
centred on the input cloud and divided by its scale.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

Array = jax.Array | np.ndarray


def _pytree_dataclass(cls):
  """A frozen dataclass whose fields are all pytree children, with
  `replace`: what `flax.struct.dataclass` makes, without importing flax
  (a warm `jaxsc complete` process never needs it, and it costs a third
  of a second to import)."""
  cls = dataclasses.dataclass(frozen=True)(cls)
  cls.replace = lambda self, **changes: dataclasses.replace(self, **changes)
  names = [field.name for field in dataclasses.fields(cls)]
  return jax.tree_util.register_dataclass(cls, data_fields=names,
                                          meta_fields=[])


@_pytree_dataclass
class PointCloud:
  """A padded batch of point clouds.

  Attributes:
    points: `(..., n, 3)` float32 coordinates; padded rows hold any value.
    mask: `(..., n)` bool, True for real points. Padded points never change
      any output of any model.
  """

  points: Array
  mask: Array

  @classmethod
  def from_points(cls, points: Array) -> PointCloud:
    """Wraps an unpadded `(..., n, 3)` array with an all-True mask."""
    return cls(points=points, mask=np.ones(points.shape[:-1], dtype=bool))


@_pytree_dataclass
class FeatureField:
  """What an encoder produces: the features a decoder samples.

  ConvONet fills `grid` (a volume) or the three planes; the voxel baselines
  fill `voxels` with occupancy logits. Absent members are None.

  Attributes:
    grid: `(..., r, r, r, c)` volume, axis order (z, y, x) as in ConvONet.
    xy, xz, yz: `(..., r, r, c)` planes; first axis the second letter.
    voxels: `(..., r, r, r)` logits of a voxel baseline, axis order (x, y, z).
  """

  grid: Array | None = None
  xy: Array | None = None
  xz: Array | None = None
  yz: Array | None = None
  voxels: Array | None = None


@_pytree_dataclass
class Batch:
  """A training batch of fixed shape.

  Attributes:
    cloud: the padded input clouds, `(b, n, 3)` and `(b, n)`.
    queries: `(b, m, 3)` query points in the same frame.
    labels: `(b, m)` int32: 0 free, 1 occupied, 2 uncertain.
  """

  cloud: PointCloud
  queries: Array
  labels: Array


@_pytree_dataclass
class Lattice:
  """The product of three coordinate axes: query points on a regular grid.

  Point `(i, j, k)` is `(x[i], y[j], z[k])`; flattened, `x` varies slowest
  (flat index `(i * my + j) * mz + k`), as the voxel grids of `meshing`.
  A query function that accepts a `Lattice` returns the same per-point
  outputs as for `points()`, `(b, mx * my * mz, ...)`, but may compute
  them faster: features sampled at lattice points separate per axis.

  Attributes:
    x: `(mx,)` float32 net-frame x coordinates.
    y: `(my,)` y coordinates.
    z: `(mz,)` z coordinates.
  """

  x: Array
  y: Array
  z: Array

  @property
  def shape(self) -> tuple[int, int, int]:
    """`(mx, my, mz)`."""
    return (self.x.shape[0], self.y.shape[0], self.z.shape[0])

  @property
  def num_points(self) -> int:
    """`mx * my * mz`."""
    mx, my, mz = self.shape
    return mx * my * mz

  def points(self, xnp=np, batch: int | None = None) -> Array:
    """`(mx * my * mz, 3)` points, x slowest, or with `batch` the same
    points for each of `batch` shapes, `(batch, mx * my * mz, 3)`; `xnp`
    numpy or jax.numpy."""
    grids = xnp.meshgrid(self.x, self.y, self.z, indexing="ij")
    points = xnp.stack(grids, axis=-1).reshape(-1, 3)
    if batch is None:
      return points
    return xnp.broadcast_to(points, (batch, *points.shape))
