"""ConvONet encoders: a local-pooling PointNet scattered into a feature grid
or three feature planes, refined by a U-Net (method brief §1.3).

Input clouds are `PointCloud`s of `(b, n, 3)` net-frame points and a
`(b, n)` mask. Padded points are zeroed before the PointNet (so no value
they hold can reach a gradient) and masked out of every pooling and of the
scatter mean, so they change no output.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from jaxsc.geometry import coords, scatter
from jaxsc.models import layers, unet
from jaxsc.types import FeatureField, PointCloud


def _checked_cloud(cloud: PointCloud) -> tuple[jax.Array, jax.Array]:
  """The cloud's points (padded rows zeroed) and bool mask."""
  points = jnp.asarray(cloud.points)
  mask = jnp.asarray(cloud.mask)
  if points.ndim != 3 or points.shape[-1] != 3:
    raise ValueError(f"cloud.points must be (b, n, 3), got {points.shape}")
  if mask.shape != points.shape[:2]:
    raise ValueError(f"cloud.mask must be (b, n) = {points.shape[:2]}, got "
                     f"{mask.shape}")
  mask = mask.astype(bool)
  return jnp.where(mask[..., None], points, 0.0), mask


class LocalPoolPointNet(nnx.Module):
  """PointNet with max-pooling of features within cells between blocks."""

  def __init__(self, *, in_dim: int = 3, hidden_dim: int = 32,
               feature_dim: int = 32, num_blocks: int = 5,
               rngs: nnx.Rngs):
    """Builds the network.

    Args:
      in_dim: input channels per point (3: xyz).
      hidden_dim: block width; blocks take 2 * hidden_dim (own + pooled).
      feature_dim: output channels.
      num_blocks: ResNet blocks, >= 1.
      rngs: initialisation keys.
    """
    if num_blocks < 1:
      raise ValueError(f"num_blocks must be >= 1, got {num_blocks}")
    self.fc_pos = layers.Dense(in_dim, 2 * hidden_dim, rngs=rngs)
    self.blocks = nnx.List([
      layers.ResnetBlockFC(2 * hidden_dim, hidden_dim, rngs=rngs)
      for _ in range(num_blocks)])
    self.fc_c = layers.Dense(hidden_dim, feature_dim, rngs=rngs)

  def __call__(self, points: jax.Array, cells: tuple[jax.Array, ...],
               mask: jax.Array, num_cells: int) -> jax.Array:
    """Per-point features.

    Args:
      points: `(b, n, in_dim)` point inputs.
      cells: one `(b, n)` int flat cell index per pooling layout (one grid,
        or three planes whose pooled features are summed).
      mask: `(b, n)` bool, True for real points.
      num_cells: cells per layout.

    Returns:
      `(b, n, feature_dim)` features.
    """
    net = self.blocks[0](self.fc_pos(points))
    for block in self.blocks[1:]:
      pooled = sum(scatter.gather_cells(
        scatter.scatter_max(net, index, mask, num_cells), index)
        for index in cells)
      net = block(jnp.concatenate([net, pooled], axis=-1))
    # The mugs implementation applies a ReLU here; the original does not.
    return self.fc_c(jax.nn.relu(net))


class GridEncoder(nnx.Module):
  """Points -> `FeatureField(grid=(b, r, r, r, c))`, axis order (z, y, x)."""

  def __init__(self, *, resolution: int = 32, padding: float = 1.5,
               hidden_dim: int = 32, feature_dim: int = 32,
               num_blocks: int = 5,
               unet_channels: tuple[int, ...] = (32, 64, 128),
               unet_groups: int = 8, rngs: nnx.Rngs):
    """Builds the encoder.

    Args:
      resolution: r of the `r^3` grid.
      padding: cube padding of the net frame.
      hidden_dim: PointNet width.
      feature_dim: grid channels.
      num_blocks: PointNet blocks.
      unet_channels: UNet3D feature maps per level.
      unet_groups: UNet3D GroupNorm groups.
      rngs: initialisation keys.
    """
    self.resolution = resolution
    self.padding = padding
    self.pointnet = LocalPoolPointNet(
      hidden_dim=hidden_dim, feature_dim=feature_dim, num_blocks=num_blocks,
      rngs=rngs)
    self.unet = unet.UNet3D(feature_dim, feature_dim,
                            channels=unet_channels, groups=unet_groups,
                            rngs=rngs)

  def __call__(self, cloud: PointCloud) -> FeatureField:
    """Encodes `(b, n, 3)` clouds into `(b, r, r, r, c)` grids."""
    points, mask = _checked_cloud(cloud)
    r = self.resolution
    unit = coords.normalize_coordinates(points, self.padding, xnp=jnp)
    index = coords.flat_cell_index(unit, r, xnp=jnp)
    features = self.pointnet(points, (index,), mask, r**3)
    grid = scatter.scatter_mean(features, index, mask, r**3)
    grid = grid.reshape(points.shape[0], r, r, r, -1)
    return FeatureField(grid=self.unet(grid))


class PlaneEncoder(nnx.Module):
  """Points -> `FeatureField(xy, xz, yz)` of `(b, r, r, c)` planes."""

  def __init__(self, *, resolution: int = 64, padding: float = 1.5,
               hidden_dim: int = 32, feature_dim: int = 32,
               num_blocks: int = 5, unet_depth: int = 4,
               unet_start: int = 32, rngs: nnx.Rngs):
    """Builds the encoder; one U-Net is shared by the three planes.

    Args:
      resolution: r of the `r^2` planes.
      padding: cube padding of the net frame.
      hidden_dim: PointNet width.
      feature_dim: plane channels.
      num_blocks: PointNet blocks.
      unet_depth: UNet2D levels.
      unet_start: UNet2D channels of the first level.
      rngs: initialisation keys.
    """
    self.resolution = resolution
    self.padding = padding
    self.pointnet = LocalPoolPointNet(
      hidden_dim=hidden_dim, feature_dim=feature_dim, num_blocks=num_blocks,
      rngs=rngs)
    self.unet = unet.UNet2D(feature_dim, feature_dim, depth=unet_depth,
                            start_channels=unet_start, rngs=rngs)

  def __call__(self, cloud: PointCloud) -> FeatureField:
    """Encodes `(b, n, 3)` clouds into three `(b, r, r, c)` planes."""
    points, mask = _checked_cloud(cloud)
    r, b = self.resolution, points.shape[0]
    unit = coords.normalize_coordinates(points, self.padding, xnp=jnp)
    cells = tuple(
      coords.flat_cell_index(coords.plane_coordinates(unit, plane), r,
                             xnp=jnp)
      for plane in coords.PLANES)
    features = self.pointnet(points, cells, mask, r * r)
    planes = [scatter.scatter_mean(features, index, mask, r * r)
              for index in cells]
    # The planes share the U-Net, so they run as one batch of 3b.
    stacked = jnp.concatenate(planes, axis=0).reshape(3 * b, r, r, -1)
    xy, xz, yz = jnp.split(self.unet(stacked), 3, axis=0)
    return FeatureField(xy=xy, xz=xz, yz=yz)
