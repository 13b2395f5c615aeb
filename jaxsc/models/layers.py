"""Layers of ConvONet: dense, conv, GroupNorm, ResNet blocks, resampling.

All arrays are channels-last: points `(..., n, c)`, volumes
`(b, r, r, r, c)`, planes `(b, r, r, c)`. Initialisation follows PyTorch
(method brief §1.6): weights and biases ~ U(±1/sqrt(fan_in)), GroupNorm
scale 1 and bias 0, and the kernel (not the bias) of the second layer of
every `ResnetBlockFC` zero; the original ConvONet 2-D U-Net uses
Xavier-normal conv weights and zero biases.

Convolutions with a 3-wide kernel use Winograd F(4, 3) or F(2, 3)
(`conv_same`): on XLA CPU (2-core Zen, jaxlib 0.10.2) they run 3-7x faster
than `lax.conv_general_dilated`, forward and backward.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx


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

  def __call__(self, x: jax.Array) -> jax.Array:
    """`(..., in)` -> `(..., out)`."""
    y = x @ self.kernel[...]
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


@dataclasses.dataclass(frozen=True)
class _Winograd:
  """Transforms of Winograd F(m, 3) (Lavin & Gray, arXiv:1509.09308).

  m outputs of a 3-tap correlation from a = m + 2 inputs with a products:
  `y = AT @ ((G @ g) * (BT @ d))` per axis.
  """

  m: int
  bt: np.ndarray  # (a, a) input transform
  g: np.ndarray  # (a, 3) kernel transform
  at: np.ndarray  # (m, a) output transform


_F2 = _Winograd(
  m=2,
  bt=np.array([[1, 0, -1, 0], [0, 1, 1, 0], [0, -1, 1, 0], [0, 1, 0, -1]],
              np.float64),
  g=np.array([[1, 0, 0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0, 0, 1]],
             np.float64),
  at=np.array([[1, 1, 1, 0], [0, 1, -1, -1]], np.float64))
_F4 = _Winograd(
  m=4,
  bt=np.array([[4, 0, -5, 0, 1, 0], [0, -4, -4, 1, 1, 0],
               [0, 4, -4, -1, 1, 0], [0, -2, -1, 2, 1, 0],
               [0, 2, -1, -2, 1, 0], [0, 4, 0, -5, 0, 1]], np.float64),
  g=np.array([[1 / 4, 0, 0], [-1 / 6, -1 / 6, -1 / 6],
              [-1 / 6, 1 / 6, -1 / 6], [1 / 24, 1 / 12, 1 / 6],
              [1 / 24, -1 / 12, 1 / 6], [0, 0, 1]], np.float64),
  at=np.array([[1, 1, 1, 1, 1, 0], [0, 1, -1, 2, -2, 0],
               [0, 1, 1, 4, 4, 0], [0, 1, -1, 8, -8, 1]], np.float64))


def _combine(rows: list[jax.Array], coefficients: np.ndarray) -> jax.Array:
  """`sum_j coefficients[j] * rows[j]`, skipping zeros (XLA fuses it)."""
  out = None
  for c, row in zip(coefficients, rows, strict=True):
    if c == 0:
      continue
    term = row if c == 1 else -row if c == -1 else float(c) * row
    out = term if out is None else out + term
  return out


def _winograd_input(xp: jax.Array, tiles: tuple[int, ...],
                    w: _Winograd) -> jax.Array:
  """`BT d B` of every a-wide tile (stride m) of a padded input.

  Returns `(a,) * d + (b, *tiles, c)`, frequency axes last-spatial first.
  """
  a = w.bt.shape[0]
  v = xp
  for k, count in enumerate(tiles):
    axis = 2 * k + 1  # k frequency axes and the batch axis come first
    rows = [jax.lax.slice_in_dim(v, i, i + w.m * (count - 1) + 1,
                                 stride=w.m, axis=axis) for i in range(a)]
    v = jnp.stack([_combine(rows, w.bt[f]) for f in range(a)], axis=0)
  return v


def _winograd_output(y: jax.Array, d: int, w: _Winograd) -> jax.Array:
  """`AT y A` of every tile, interleaved back to `(b, *m tiles, o)`."""
  tiles = y.shape[d + 1:-1]
  a = w.bt.shape[0]
  for _ in range(d):
    rows = [y[j] for j in range(a)]
    y = jnp.stack([_combine(rows, w.at[i]) for i in range(w.m)], axis=-2)
  # Now (b, *tiles, m_{d-1}, ..., m_0, o): put each m after its tile axis.
  order = [0]
  for k in range(d):
    order += [1 + k, 2 * d - k]
  y = y.transpose(order + [2 * d + 1])
  return y.reshape((y.shape[0],) + tuple(w.m * t for t in tiles)
                   + (y.shape[-1],))


def _winograd_kernel(kernel: jax.Array, w: _Winograd) -> jax.Array:
  """`G g G^T` of a `(3,) * d + (c, o)` kernel: `(a^d, c, o)`, frequency
  axes in the order of `_winograd_input`'s (last spatial first)."""
  d = kernel.ndim - 2
  a = w.bt.shape[0]
  c, o = kernel.shape[-2:]
  u = kernel
  g = jnp.asarray(w.g, kernel.dtype)
  for _ in range(d):
    u = jnp.tensordot(g, u, axes=([1], [d - 1]))
  # u is (f_0, ..., f_{d-1}, c, o); v's frequency axes run the other way.
  u = u.transpose(tuple(range(d - 1, -1, -1)) + (d, d + 1))
  return u.reshape(a**d, c, o)


def _winograd_tiles(x: jax.Array, w: _Winograd):
  """`(a^d, b * tiles, c)` input transforms of x zero-padded by 1, and the
  tile counts per spatial axis."""
  d = x.ndim - 2
  tiles = tuple(n // w.m for n in x.shape[1:-1])
  xp = jnp.pad(x, [(0, 0)] + [(1, 1)] * d + [(0, 0)])
  v = _winograd_input(xp, tiles, w)
  return v.reshape(w.bt.shape[0]**d, -1, x.shape[-1]), tiles


def _winograd_forward(x: jax.Array, kernel: jax.Array,
                      w: _Winograd) -> jax.Array:
  """Winograd F(m^d, 3^d) convolution of inputs with sizes divisible by m."""
  d = x.ndim - 2
  a = w.bt.shape[0]
  o = kernel.shape[-1]
  v, tiles = _winograd_tiles(x, w)
  y = jnp.einsum("fnc,fco->fno", v, _winograd_kernel(kernel, w))
  return _winograd_output(y.reshape((a,) * d + (x.shape[0],) + tiles + (o,)),
                          d, w)


def _winograd_kernel_grad(x: jax.Array, dy: jax.Array, kernel_shape,
                          w: _Winograd) -> jax.Array:
  """d(loss)/d(kernel) from `dy = d(loss)/d(output)`, in the Winograd
  domain: the output and kernel transforms transposed, the input transform
  recomputed, one batched matmul per frequency."""
  d = x.ndim - 2
  a = w.bt.shape[0]
  o = kernel_shape[-1]
  v, tiles = _winograd_tiles(x, w)
  y_shape = jax.ShapeDtypeStruct((a,) * d + (x.shape[0],) + tiles + (o,),
                                 dy.dtype)
  (dy_hat,) = jax.linear_transpose(
    lambda y: _winograd_output(y, d, w), y_shape)(dy)
  du = jnp.einsum("fnc,fno->fco", v, dy_hat.reshape(a**d, -1, o))
  (dk,) = jax.linear_transpose(
    lambda k: _winograd_kernel(k, w),
    jax.ShapeDtypeStruct(kernel_shape, dy.dtype))(du)
  return dk


def _winograd_conv(w: _Winograd):
  """The F(m, 3) convolution with its own backward pass.

  Autodiff of the forward would transpose the strided tile gathers of the
  input transform into scatters; instead the input gradient is the same
  Winograd convolution of `dy` with the flipped, transposed kernel, and
  the kernel gradient one matmul per frequency (benchmarks/bm_conv.py).
  """

  @jax.custom_vjp
  def conv(x, kernel):
    return _winograd_forward(x, kernel, w)

  def forward(x, kernel):
    return _winograd_forward(x, kernel, w), (x, kernel)

  def backward(residuals, dy):
    x, kernel = residuals
    d = x.ndim - 2
    flipped = jnp.flip(kernel, axis=tuple(range(d))).swapaxes(-1, -2)
    return (conv(dy, flipped),
            _winograd_kernel_grad(x, dy, kernel.shape, w).astype(
              kernel.dtype))

  conv.defvjp(forward, backward)
  return conv


_CONV_F2 = _winograd_conv(_F2)
_CONV_F4 = _winograd_conv(_F4)


def _conv_taps(x: jax.Array, kernel: jax.Array) -> jax.Array:
  """Convolution as one matmul over the last axis' taps plus shifted sums."""
  d = x.ndim - 2
  c, o = kernel.shape[-2:]
  spatial = x.shape[1:-1]
  xp = jnp.pad(x, [(0, 0)] + [(1, 1)] * d + [(0, 0)])
  last = spatial[-1]
  taps = jnp.concatenate([xp[..., k:k + last, :] for k in range(3)], axis=-1)
  # (k_last, c) against (k_0, ..., k_{d-2}, o): one matmul for all taps.
  order = (d - 1, d) + tuple(range(d - 1)) + (d + 1,)
  w = jnp.transpose(kernel, order).reshape(3 * c, 3 ** (d - 1) * o)
  partial = (taps @ w).reshape(taps.shape[:-1] + (3,) * (d - 1) + (o,))
  out = 0.0
  for shift in itertools.product(range(3), repeat=d - 1):
    window = tuple(slice(s, s + n) for s, n in zip(shift, spatial[:-1],
                                                   strict=True))
    out = out + partial[(slice(None),) + window + (slice(None),) + shift]
  return out


def conv_same(x: jax.Array, kernel: jax.Array) -> jax.Array:
  """Stride-1 convolution with a 3-wide kernel and zero padding 1.

  Inputs whose sizes are multiples of 4 and at least 16 use Winograd
  F(4, 3) per axis (8x fewer products in 3-D than direct convolution,
  float32 errors ~3e-5 of the output's scale); other even sizes F(2, 3)
  (3.4x fewer, ~5e-7); odd sizes one matmul over taps (`_conv_taps`). On
  XLA CPU (2-core Zen) a 32-channel 32^3 conv takes 16 ms with F(4, 3), 40
  with F(2, 3) and 89 with `lax.conv_general_dilated`; F(4, 3) loses only
  at 8^3, where a tile covers half the volume. The Winograd paths carry
  their own backward pass (`_winograd_conv`): 5x faster than lax's
  gradient (benchmarks/bm_conv.py); as fast as autodiff of the forward for
  one conv, but the grid32 training step runs 1.33x faster with it
  (bm_train_step.py --conv_ab), since it keeps only x for the backward
  pass instead of the 3.4x larger transformed tiles.

  Args:
    x: `(b, *spatial, c)` with d = 2 or 3 spatial axes.
    kernel: `(3,) * d + (c, o)`, spatial axes in the order of x's.

  Returns:
    `(b, *spatial, o)`, equal to `lax.conv_general_dilated(x, kernel, 1,
    "SAME")` (cross-correlation, as PyTorch).
  """
  d = x.ndim - 2
  c, o = kernel.shape[-2:]
  if kernel.shape != (3,) * d + (c, o) or x.shape[-1] != c:
    raise ValueError(f"kernel {kernel.shape} does not fit x {x.shape}")
  spatial = x.shape[1:-1]
  if all(n % 4 == 0 and n >= 16 for n in spatial):
    return _CONV_F4(x, kernel)
  if all(n % 2 == 0 for n in spatial):
    return _CONV_F2(x, kernel)
  return _conv_taps(x, kernel)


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

  def __call__(self, x: jax.Array) -> jax.Array:
    """`(b, *spatial, in)` -> `(b, *spatial, out)`."""
    kernel = self.kernel[...]
    if kernel.shape[0] == 1:
      y = x @ kernel.reshape(kernel.shape[-2:])
    else:
      y = conv_same(x, kernel)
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
