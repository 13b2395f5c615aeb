"""Layers of ConvONet: dense, conv, GroupNorm, ResNet blocks, resampling.

All arrays are channels-last: points `(..., n, c)`, volumes
`(b, r, r, r, c)`, planes `(b, r, r, c)`. Initialisation follows PyTorch
(method brief §1.6): weights and biases ~ U(±1/sqrt(fan_in)), GroupNorm
scale 1 and bias 0, and the kernel (not the bias) of the second layer of
every `ResnetBlockFC` zero; the original ConvONet 2-D U-Net uses
Xavier-normal conv weights and zero biases.

Convolutions with a 3-wide kernel go through `winograd.conv_same`
(Winograd F(4, 3) or F(2, 3)): on XLA CPU (2-core Zen, jaxlib 0.10.2) they
run 3-7x faster than `lax.conv_general_dilated`, forward and backward. On
a GPU, cuDNN's convolutions are the better choice, and bfloat16 products
suit the decoder: `jaxsc.models.kernels` switches a built model's layers
(`Conv.impl`, `Dense.compute_dtype`) per backend.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from jaxsc.models import winograd


def torch_uniform(key: jax.Array, shape: tuple[int, ...],
                  fan_in: int) -> jax.Array:
  """PyTorch's default Linear/Conv init, U(-1/sqrt(fan_in), 1/sqrt(fan_in)).

  Args:
    key: PRNG key.
    shape: shape of the array.
    fan_in: inputs feeding one output.

  Returns:
    `shape` float32 array.
  """
  bound = 1.0 / math.sqrt(fan_in)
  return jax.random.uniform(key, shape, jnp.float32, -bound, bound)


def xavier_normal(key: jax.Array, shape: tuple[int, ...], fan_in: int,
                  fan_out: int) -> jax.Array:
  """Glorot normal, std = sqrt(2 / (fan_in + fan_out)), as torch's.

  Args:
    key: PRNG key.
    shape: shape of the array.
    fan_in: inputs feeding one output.
    fan_out: outputs fed by one input.

  Returns:
    `shape` float32 array.
  """
  std = math.sqrt(2.0 / (fan_in + fan_out))
  return std * jax.random.normal(key, shape, jnp.float32)


def channelwise(vector: jax.Array, ndim: int) -> jax.Array:
  """A `(c,)` vector shaped to broadcast over the last axis of rank `ndim`.

  Explicit because jaxsc runs with `jax_numpy_rank_promotion="raise"`.
  """
  return vector.reshape((1,) * (ndim - 1) + (-1,))


class Dense(nnx.Module):
  """Affine map of the last axis, `x @ kernel + bias`."""

  def __init__(self, in_features: int, out_features: int, *,
               use_bias: bool = True, zero_init: bool = False,
               rngs: nnx.Rngs):
    """Builds the layer.

    Args:
      in_features: input channels.
      out_features: output channels.
      use_bias: whether to add a bias.
      zero_init: start with a zero kernel (ResnetBlockFC's second layer).
      rngs: initialisation keys.
    """
    shape = (in_features, out_features)
    kernel = (jnp.zeros(shape, jnp.float32) if zero_init else
              torch_uniform(rngs.params(), shape, in_features))
    self.kernel = nnx.Param(kernel)
    self.bias = (nnx.Param(torch_uniform(rngs.params(), (out_features,),
                                         in_features))
                 if use_bias else None)
    # None: float32 products; "bfloat16": bf16 operands, f32 accumulation.
    self.compute_dtype: str | None = None

  def __call__(self, x: jax.Array) -> jax.Array:
    """`(..., in)` -> `(..., out)`, float32."""
    kernel = self.kernel[...]
    if self.compute_dtype is None:
      y = x @ kernel
    else:
      y = jnp.matmul(x.astype(self.compute_dtype),
                     kernel.astype(self.compute_dtype),
                     preferred_element_type=jnp.float32)
    return y if self.bias is None else y + channelwise(self.bias[...], y.ndim)


class ResnetBlockFC(nnx.Module):
  """Pointwise ResNet block: `fc_1(relu(fc_0(relu(x)))) + shortcut(x)`."""

  def __init__(self, size_in: int, size_out: int, *, rngs: nnx.Rngs):
    """Builds the block; the hidden width is min(size_in, size_out).

    Args:
      size_in: input channels.
      size_out: output channels; a bias-free linear shortcut if they differ.
      rngs: initialisation keys.
    """
    hidden = min(size_in, size_out)
    self.fc_0 = Dense(size_in, hidden, rngs=rngs)
    self.fc_1 = Dense(hidden, size_out, zero_init=True, rngs=rngs)
    self.shortcut = (Dense(size_in, size_out, use_bias=False, rngs=rngs)
                     if size_in != size_out else None)

  def __call__(self, x: jax.Array) -> jax.Array:
    """`(..., size_in)` -> `(..., size_out)`."""
    h = self.fc_1(jax.nn.relu(self.fc_0(jax.nn.relu(x))))
    return h + (x if self.shortcut is None else self.shortcut(x))


class Conv(nnx.Module):
  """Channels-last convolution, kernel 3 (padding 1) or 1, stride 1."""

  def __init__(self, in_channels: int, out_channels: int, *, ndim: int,
               kernel_size: int = 3, use_bias: bool = True,
               init: str = "torch", rngs: nnx.Rngs):
    """Builds the layer.

    Args:
      in_channels: input channels.
      out_channels: output channels.
      ndim: spatial dimensions, 2 or 3.
      kernel_size: 3 or 1.
      use_bias: whether to add a bias.
      init: "torch" (U(±1/sqrt(fan_in)) weights and bias) or "xavier"
        (Xavier-normal weights, zero bias, the original ConvONet U-Net).
      rngs: initialisation keys.
    """
    if ndim not in (2, 3) or kernel_size not in (1, 3):
      raise ValueError(f"ndim must be 2 or 3 and kernel_size 1 or 3, got "
                       f"{ndim} and {kernel_size}")
    shape = (kernel_size,) * ndim + (in_channels, out_channels)
    taps = kernel_size ** ndim
    fan_in, fan_out = in_channels * taps, out_channels * taps
    key = rngs.params()
    if init == "torch":
      kernel = torch_uniform(key, shape, fan_in)
      bias = torch_uniform(rngs.params(), (out_channels,), fan_in)
    elif init == "xavier":
      kernel = xavier_normal(key, shape, fan_in, fan_out)
      bias = jnp.zeros((out_channels,), jnp.float32)
    else:
      raise ValueError(f"init must be 'torch' or 'xavier', got {init!r}")
    self.kernel = nnx.Param(kernel)
    self.bias = nnx.Param(bias) if use_bias else None
    # "winograd" (`winograd.conv_same`) or "lax" (XLA's convolution).
    self.impl = "winograd"

  def __call__(self, x: jax.Array) -> jax.Array:
    """`(b, *spatial, in)` -> `(b, *spatial, out)`."""
    kernel = self.kernel[...]
    if kernel.shape[0] == 1:
      y = x @ kernel.reshape(kernel.shape[-2:])
    elif self.impl == "lax":
      spec = "NDHWC" if x.ndim == 5 else "NHWC"
      y = jax.lax.conv_general_dilated(
        x, kernel, (1,) * (x.ndim - 2), "SAME",
        dimension_numbers=(spec, spec[1:-1] + "IO", spec))
    else:
      y = winograd.conv_same(x, kernel)
    return y if self.bias is None else y + channelwise(self.bias[...], y.ndim)


class GroupNorm(nnx.Module):
  """GroupNorm over spatial axes and channel groups (PyTorch semantics)."""

  def __init__(self, channels: int, groups: int, *, eps: float = 1e-5):
    """Builds the layer.

    Args:
      channels: channels of the input; divisible by groups.
      groups: channel groups.
      eps: added to the (biased) variance.
    """
    if channels % groups:
      raise ValueError(f"channels {channels} not divisible by groups "
                       f"{groups}")
    self.groups = groups
    self.eps = eps
    self.scale = nnx.Param(jnp.ones((channels,), jnp.float32))
    self.bias = nnx.Param(jnp.zeros((channels,), jnp.float32))

  def __call__(self, x: jax.Array) -> jax.Array:
    """`(b, *spatial, c)` -> same shape."""
    b, c = x.shape[0], x.shape[-1]
    per_group = c // self.groups
    space = tuple(range(1, x.ndim - 1))
    shape = (b,) + (1,) * len(space) + (c,)
    # Per-channel sums over space are one streaming pass that XLA CPU runs
    # several times faster, forward and backward, than reducing a
    # (b, n, groups, c/groups) view. Shifting by one value of each group
    # keeps E[d^2] - E[d]^2 free of cancellation when the mean is large
    # against the spread; the output does not depend on the shift, so no
    # gradient flows to it.
    first = x[(slice(None),) + (0,) * len(space) + (slice(None),)]
    shift = jax.lax.stop_gradient(
      jnp.repeat(first[:, ::per_group], per_group, axis=1))
    d = x - shift.reshape(shape)
    count = math.prod(x.shape[1:-1]) * per_group

    def group_mean(v):
      return jnp.sum(v, axis=space).reshape(b, self.groups, -1).sum(-1) / count

    mean = group_mean(d)
    inv = jax.lax.rsqrt(jnp.maximum(group_mean(jnp.square(d))
                                    - jnp.square(mean), 0.0) + self.eps)
    a = jnp.repeat(inv, per_group, axis=1) * self.scale[...][None]
    mean = jnp.repeat(mean, per_group, axis=1)
    return ((d - mean.reshape(shape)) * a.reshape(shape)
            + self.bias[...].reshape(shape[1:])[None])


def max_pool2(x: jax.Array) -> jax.Array:
  """Max over 2-wide cells of every spatial axis, `(b, *2s, c)` -> `(b, *s, c)`.

  Args:
    x: `(b, *spatial, c)`, every spatial size even.

  Returns:
    `(b, *spatial // 2, c)`.
  """
  spatial = x.shape[1:-1]
  if any(n % 2 for n in spatial):
    raise ValueError(f"spatial sizes must be even, got {spatial}")
  split = sum(((n // 2, 2) for n in spatial), ())
  y = x.reshape((x.shape[0],) + split + (x.shape[-1],))
  return jnp.max(y, axis=tuple(range(2, 2 * len(spatial) + 1, 2)))


def upsample2_linear(x: jax.Array) -> jax.Array:
  """Doubles every spatial axis by linear interpolation, align_corners=False.

  PyTorch `F.interpolate(mode="trilinear"/"bilinear")` with scale 2: output
  i samples input (i + 0.5) / 2 - 0.5, clamped at the borders, so even
  outputs are 3/4 of their cell and 1/4 of the previous one, odd outputs
  3/4 of theirs and 1/4 of the next.

  Args:
    x: `(b, *spatial, c)`.

  Returns:
    `(b, *2 spatial, c)`.
  """
  for axis in range(1, x.ndim - 1):
    n = x.shape[axis]
    prev = jnp.concatenate([jax.lax.slice_in_dim(x, 0, 1, axis=axis),
                            jax.lax.slice_in_dim(x, 0, n - 1, axis=axis)],
                           axis=axis)
    nxt = jnp.concatenate([jax.lax.slice_in_dim(x, 1, n, axis=axis),
                           jax.lax.slice_in_dim(x, n - 1, n, axis=axis)],
                          axis=axis)
    even = 0.75 * x + 0.25 * prev
    odd = 0.75 * x + 0.25 * nxt
    y = jnp.stack([even, odd], axis=axis + 1)
    x = y.reshape(x.shape[:axis] + (2 * n,) + x.shape[axis + 1:])
  return x
