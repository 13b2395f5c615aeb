"""The two U-Nets of ConvONet, channels-last.

`UNet3D` is pytorch-3dunet's (the hummat fork the paper pins, method brief
§1.3): GroupNorm -> conv (no bias) -> ReLU units, max-pool down, trilinear
up, skip concatenated before the upsampled map. `UNet2D` is the original
ConvONet plane U-Net: conv (bias) -> ReLU, max-pool down, 2x2 transposed
conv up, upsampled map concatenated before the skip.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from jaxsc.models import layers


def _groups(channels: int, groups: int) -> int:
  """pytorch-3dunet's rule: one group when there are fewer channels."""
  return 1 if channels < groups else groups


def _u_pass(x: jax.Array, downs, ups, merge) -> jax.Array:
  """The U: `downs[i]` after a 2x max-pool (not the first), then
  `merge(ups[j], skip, x)` from the deepest skip up; spatial sizes must
  halve evenly `len(downs) - 1` times."""
  if x.shape[1] % 2 ** (len(downs) - 1):
    raise ValueError(f"resolution {x.shape[1]} is not divisible by "
                     f"{2 ** (len(downs) - 1)}")
  skips = []
  for level, down in enumerate(downs):
    if level:
      x = layers.max_pool2(x)
    x = down(x)
    skips.append(x)
  for up, skip in zip(ups, skips[-2::-1], strict=True):
    x = merge(up, skip, x)
  return x


class _NormConv(nnx.Module):
  """GroupNorm -> 3x3x3 conv without bias -> ReLU ("gcr")."""

  def __init__(self, in_channels: int, out_channels: int, groups: int, *,
               rngs: nnx.Rngs):
    self.norm = layers.GroupNorm(in_channels, _groups(in_channels, groups))
    self.conv = layers.Conv(in_channels, out_channels, ndim=3,
                            use_bias=False, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return jax.nn.relu(self.conv(self.norm(x)))


class _DoubleConv(nnx.Module):
  """Two `_NormConv`s, in -> mid -> out."""

  def __init__(self, in_channels: int, mid_channels: int, out_channels: int,
               groups: int, *, rngs: nnx.Rngs):
    self.first = _NormConv(in_channels, mid_channels, groups, rngs=rngs)
    self.second = _NormConv(mid_channels, out_channels, groups, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.second(self.first(x))


class UNet3D(nnx.Module):
  """3-D U-Net, `(b, r, r, r, in)` -> `(b, r, r, r, out)`."""

  def __init__(self, in_channels: int, out_channels: int, *,
               channels: tuple[int, ...] = (32, 64, 128), groups: int = 8,
               rngs: nnx.Rngs):
    """Builds the network.

    Args:
      in_channels: input channels.
      out_channels: output channels (a final 1x1x1 conv with bias).
      channels: feature maps per level; r must be divisible by
        2^(len(channels) - 1).
      groups: GroupNorm groups (one group for maps with fewer channels).
      rngs: initialisation keys.
    """
    if len(channels) < 2:
      raise ValueError(f"channels needs >= 2 levels, got {channels}")
    encoders = []
    previous = in_channels
    for f in channels:
      # pytorch-3dunet's encoder widens in the second conv only.
      mid = max(f // 2, previous)
      encoders.append(_DoubleConv(previous, mid, f, groups, rngs=rngs))
      previous = f
    decoders = []
    for deep, skip in zip(channels[:0:-1], channels[-2::-1], strict=True):
      decoders.append(_DoubleConv(skip + deep, skip, skip, groups,
                                  rngs=rngs))
    self.encoders = nnx.List(encoders)
    self.decoders = nnx.List(decoders)
    self.final = layers.Conv(channels[0], out_channels, ndim=3,
                             kernel_size=1, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    """`(b, r, r, r, in)` -> `(b, r, r, r, out)`."""
    def merge(decoder, skip, x):
      return decoder(jnp.concatenate([skip, layers.upsample2_linear(x)], -1))
    return self.final(_u_pass(x, self.encoders, self.decoders, merge))


class ConvTranspose2x2(nnx.Module):
  """2-D transposed conv, kernel 2, stride 2: each pixel becomes 2x2."""

  def __init__(self, in_channels: int, out_channels: int, *,
               rngs: nnx.Rngs):
    """Builds the layer with PyTorch's ConvTranspose2d init.

    Args:
      in_channels: input channels.
      out_channels: output channels.
      rngs: initialisation keys.
    """
    # torch computes a transposed conv's fan_in from weight dim 1 (out).
    fan_in = out_channels * 4
    self.kernel = nnx.Param(layers.torch_uniform(
      rngs.params(), (2, 2, in_channels, out_channels), fan_in))
    self.bias = nnx.Param(layers.torch_uniform(rngs.params(),
                                               (out_channels,), fan_in))

  def __call__(self, x: jax.Array) -> jax.Array:
    """`(b, h, w, in)` -> `(b, 2h, 2w, out)`."""
    b, h, w, _ = x.shape
    y = jnp.einsum("bhwc,ijco->bhiwjo", x, self.kernel[...])
    return (y.reshape(b, 2 * h, 2 * w, -1)
            + layers.channelwise(self.bias[...], 4))


class _PlaneDown(nnx.Module):
  """conv -> ReLU -> conv -> ReLU at one level of `UNet2D`."""

  def __init__(self, in_channels: int, out_channels: int, *,
               rngs: nnx.Rngs):
    self.conv_1 = layers.Conv(in_channels, out_channels, ndim=2,
                              init="xavier", rngs=rngs)
    self.conv_2 = layers.Conv(out_channels, out_channels, ndim=2,
                              init="xavier", rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return jax.nn.relu(self.conv_2(jax.nn.relu(self.conv_1(x))))


class _PlaneUp(nnx.Module):
  """Transposed conv up, concat [up, skip], then two conv -> ReLU."""

  def __init__(self, in_channels: int, out_channels: int, *,
               rngs: nnx.Rngs):
    self.up = ConvTranspose2x2(in_channels, out_channels, rngs=rngs)
    self.convs = _PlaneDown(2 * out_channels, out_channels, rngs=rngs)

  def __call__(self, skip: jax.Array, x: jax.Array) -> jax.Array:
    return self.convs(jnp.concatenate([self.up(x), skip], axis=-1))


class UNet2D(nnx.Module):
  """The original ConvONet plane U-Net, `(b, r, r, in)` -> `(b, r, r, out)`."""

  def __init__(self, in_channels: int, out_channels: int, *, depth: int = 4,
               start_channels: int = 32, rngs: nnx.Rngs):
    """Builds the network.

    Args:
      in_channels: input channels.
      out_channels: output channels (a final 1x1 conv with bias).
      depth: levels; r must be divisible by 2^(depth - 1).
      start_channels: channels of the first level, doubled per level.
      rngs: initialisation keys.
    """
    if depth < 2:
      raise ValueError(f"depth must be >= 2, got {depth}")
    widths = [start_channels * 2**i for i in range(depth)]
    self.downs = nnx.List([
      _PlaneDown(w_in, w_out, rngs=rngs)
      for w_in, w_out in zip([in_channels] + widths[:-1], widths,
                             strict=True)])
    self.ups = nnx.List([
      _PlaneUp(w_in, w_out, rngs=rngs)
      for w_in, w_out in zip(widths[:0:-1], widths[-2::-1], strict=True)])
    self.final = layers.Conv(widths[0], out_channels, ndim=2, kernel_size=1,
                             init="xavier", rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    """`(b, r, r, in)` -> `(b, r, r, out)`."""
    return self.final(_u_pass(x, self.downs, self.ups,
                              lambda up, skip, x: up(skip, x)))
