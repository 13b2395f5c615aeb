"""ConvONet's local decoder: sampled features -> ResNet MLP -> logits.

Query points are `(b, m, 3)` in the net frame. Features are sampled at
`c = p / (1 + padding) + 0.5` with zero padding and align_corners=True
(`jaxsc.geometry.sampling`), without clamping, so features fade to zero
within one cell outside the cube (method brief §1.4).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from jaxsc.geometry import coords, sampling
from jaxsc.models import layers
from jaxsc.types import FeatureField, Lattice


def sample_field(field: FeatureField, unit: jax.Array) -> jax.Array:
  """Features of a field at unit-cube coordinates; planes are summed.

  Args:
    field: a grid `(b, r, r, r, c)` and/or planes `(b, r, r, c)`.
    unit: `(b, m, 3)` unit-cube coordinates.

  Returns:
    `(b, m, c)` features.
  """
  parts = []
  if field.grid is not None:
    parts.append(sampling.sample_grid(field.grid, unit))
  for plane in coords.PLANES:
    values = getattr(field, plane)
    if values is not None:
      parts.append(sampling.sample_plane(
        values, coords.plane_coordinates(unit, plane)))
  if not parts:
    raise ValueError("field holds no grid and no plane to sample")
  return sum(parts[1:], parts[0])


# The lattice axis a plane lacks, inserted into its `(b, ma, mb, c)`
# samples so they broadcast against `(b, mx, my, mz, c)`.
_PLANE_EXPAND = {"xy": -2, "xz": -3, "yz": -4}


def sample_field_lattice(field: FeatureField, cx: jax.Array, cy: jax.Array,
                         cz: jax.Array) -> jax.Array:
  """Features of a field at every lattice point; planes are summed.

  Equal (to rounding) to `sample_field` at the lattice's points: each
  plane is sampled on its own axes and broadcast along the third.

  Args:
    field: a grid `(b, r, r, r, c)` and/or planes `(b, r, r, c)`.
    cx, cy, cz: `(mx,)`, `(my,)`, `(mz,)` unit-cube coordinates.

  Returns:
    `(b, mx, my, mz, c)` features.
  """
  axes = {"x": cx, "y": cy, "z": cz}
  total = None
  if field.grid is not None:
    total = sampling.sample_grid_lattice(field.grid, cx, cy, cz)
  for plane in coords.PLANES:
    values = getattr(field, plane)
    if values is not None:
      part = jnp.expand_dims(sampling.sample_plane_lattice(
        values, axes[plane[0]], axes[plane[1]]), _PLANE_EXPAND[plane])
      total = part if total is None else total + part
  if total is None:
    raise ValueError("field holds no grid and no plane to sample")
  shape = (total.shape[0], cx.shape[0], cy.shape[0], cz.shape[0],
           total.shape[-1])
  return jnp.broadcast_to(total, shape)  # full even with a single plane


class LocalDecoder(nnx.Module):
  """Occupancy logits at query points from a feature field."""

  def __init__(self, *, feature_dim: int = 32, hidden_dim: int = 32,
               num_blocks: int = 5, num_classes: int = 1,
               padding: float = 1.5, project_features: bool = False,
               rngs: nnx.Rngs):
    """Builds the decoder.

    Args:
      feature_dim: channels of the field.
      hidden_dim: MLP width.
      num_blocks: ResNet blocks; the feature is added before each.
      num_classes: 1 (binary logit) or 3 (free, occupied, uncertain).
      padding: cube padding of the net frame.
      project_features: add `Dense(feature_dim, hidden_dim)(feature)` per
        block (the original ConvONet LocalDecoder) instead of the feature
        itself (the mugs model; needs feature_dim == hidden_dim).
      rngs: initialisation keys.
    """
    if num_classes not in (1, 3):
      raise ValueError(f"num_classes must be 1 or 3, got {num_classes}")
    if not project_features and feature_dim != hidden_dim:
      raise ValueError(f"without project_features feature_dim "
                       f"({feature_dim}) must equal hidden_dim "
                       f"({hidden_dim})")
    self.num_classes = num_classes
    self.padding = padding
    self.fc_p = layers.Dense(3, hidden_dim, rngs=rngs)
    self.fc_c = (nnx.List([layers.Dense(feature_dim, hidden_dim, rngs=rngs)
                           for _ in range(num_blocks)])
                 if project_features else None)
    self.blocks = nnx.List([
      layers.ResnetBlockFC(hidden_dim, hidden_dim, rngs=rngs)
      for _ in range(num_blocks)])
    self.fc_out = layers.Dense(hidden_dim, num_classes, rngs=rngs)

  def __call__(self, field: FeatureField, points: jax.Array) -> jax.Array:
    """Logits at query points.

    Args:
      field: the encoder's features, batch b.
      points: `(b, m, 3)` net-frame query points.

    Returns:
      `(b, m)` logits (binary) or `(b, m, 3)` (trinary).
    """
    if points.ndim != 3 or points.shape[-1] != 3:
      raise ValueError(f"points must be (b, m, 3), got {points.shape}")
    unit = coords.normalize_coordinates(points, self.padding, xnp=jnp)
    return self._mlp(sample_field(field, unit), points)

  def lattice(self, field: FeatureField, lattice: Lattice) -> jax.Array:
    """Logits at every point of a lattice, as `__call__` at its points.

    Args:
      field: the encoder's features, batch b.
      lattice: the query axes.

    Returns:
      `(b, M)` or `(b, M, 3)` logits, `M = lattice.num_points`, x slowest.
    """
    unit = [coords.normalize_coordinates(v, self.padding, xnp=jnp)
            for v in (lattice.x, lattice.y, lattice.z)]
    feature = sample_field_lattice(field, *unit)
    b, c = feature.shape[0], feature.shape[-1]
    points = lattice.points(xnp=jnp, batch=b).astype(feature.dtype)
    return self._mlp(feature.reshape(b, -1, c), points)

  def _mlp(self, feature: jax.Array, points: jax.Array) -> jax.Array:
    """`(b, m, c)` features and `(b, m, 3)` points -> logits."""
    net = self.fc_p(points)
    for i, block in enumerate(self.blocks):
      add = feature if self.fc_c is None else self.fc_c[i](feature)
      net = block(net + add)
    out = self.fc_out(jax.nn.relu(net))
    return out[..., 0] if self.num_classes == 1 else out
