"""Winograd convolutions with a 3-wide kernel, in plain JAX, with their VJP.

`conv_same(x, kernel)` is a stride-1, zero-padded 3x3 (2-D) or 3x3x3 (3-D)
cross-correlation, channels-last, equal to
`lax.conv_general_dilated(x, kernel, 1, "SAME")`. XLA's CPU convolution is
slow for these shapes; Winograd F(m, 3) (Lavin & Gray, arXiv:1509.09308)
turns each into per-frequency matrix products:

  * F(4, 3) on sizes that are multiples of 4 and >= 16 (8x fewer products
    than direct convolution in 3-D);
  * F(2, 3) on other even sizes (3.4x fewer);
  * one matmul over the taps of the last axis (`_conv_taps`) on odd sizes.

Both Winograd paths carry their own backward pass (`winograd_conv`): dx is
the same Winograd convolution of dy with the flipped kernel, dk one matmul
per frequency with the transposed transforms. `CONV_F4` / `CONV_F2` are the
module's two convolutions; benchmarks swap them for autodiff of
`winograd_forward` to time the difference.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np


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


F2 = _Winograd(
  m=2,
  bt=np.array([[1, 0, -1, 0], [0, 1, 1, 0], [0, -1, 1, 0], [0, 1, 0, -1]],
              np.float64),
  g=np.array([[1, 0, 0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0, 0, 1]],
             np.float64),
  at=np.array([[1, 1, 1, 0], [0, 1, -1, -1]], np.float64))
F4 = _Winograd(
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


def winograd_forward(x: jax.Array, kernel: jax.Array,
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
    return winograd_forward(x, kernel, w)

  def forward(x, kernel):
    return winograd_forward(x, kernel, w), (x, kernel)

  def backward(residuals, dy):
    x, kernel = residuals
    d = x.ndim - 2
    flipped = jnp.flip(kernel, axis=tuple(range(d))).swapaxes(-1, -2)
    return (conv(dy, flipped),
            _winograd_kernel_grad(x, dy, kernel.shape, w).astype(
              kernel.dtype))

  conv.defvjp(forward, backward)
  return conv


CONV_F2 = _winograd_conv(F2)
CONV_F4 = _winograd_conv(F4)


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
    return CONV_F4(x, kernel)
  if all(n % 2 == 0 for n in spatial):
    return CONV_F2(x, kernel)
  return _conv_taps(x, kernel)
