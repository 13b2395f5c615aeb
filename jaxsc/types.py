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

import jax
import numpy as np
from flax import struct

Array = jax.Array | np.ndarray


@struct.dataclass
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


@struct.dataclass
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


@struct.dataclass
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
