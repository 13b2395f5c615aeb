"""ConvONet: an encoder to a feature field and a local decoder.

Peng et al., "Convolutional Occupancy Networks", ECCV 2020, arXiv:2003.04618,
in the variant of Humt et al., IROS 2023 (method brief §1). It implements
the occupancy model protocol of `jaxsc.models.occupancy`.
"""

from __future__ import annotations

import jax
from flax import nnx

from jaxsc.models import decoder as decoder_lib
from jaxsc.models import encoder as encoder_lib
from jaxsc.types import FeatureField, Lattice, PointCloud


class ConvONet(nnx.Module):
  """Occupancy network with a grid or tri-plane feature field."""

  def __init__(self, encoder: encoder_lib.GridEncoder |
               encoder_lib.PlaneEncoder,
               decoder: decoder_lib.LocalDecoder):
    """Joins an encoder and a decoder of the same net frame.

    Args:
      encoder: a `GridEncoder` or `PlaneEncoder`.
      decoder: a `LocalDecoder` whose padding equals the encoder's.
    """
    if encoder.padding != decoder.padding:
      raise ValueError(f"encoder padding {encoder.padding} differs from "
                       f"decoder padding {decoder.padding}")
    self.encoder = encoder
    self.decoder = decoder
    self.num_classes = decoder.num_classes
    self.padding = decoder.padding

  def encode(self, cloud: PointCloud, *,
             key: jax.Array | None = None) -> FeatureField:
    """Feature field of `(b, n, 3)` clouds.

    Args:
      cloud: padded clouds in the net frame.
      key: accepted for the model protocol and unused: ConvONet has no
        dropout (rate 0 in the paper), so every pass is deterministic.

    Returns:
      `grid (b, r, r, r, c)` or planes `xy, xz, yz (b, r, r, c)`.
    """
    del key
    return self.encoder(cloud)

  def decode(self, field: FeatureField, points: jax.Array) -> jax.Array:
    """Logits `(b, m)` or `(b, m, 3)` at `(b, m, 3)` query points."""
    return self.decoder(field, points)

  def decode_lattice(self, field: FeatureField, lattice: Lattice
                     ) -> jax.Array:
    """Logits `(b, M)` or `(b, M, 3)` at every point of a lattice."""
    return self.decoder.lattice(field, lattice)
