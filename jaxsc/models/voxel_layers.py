"""Layers of the voxel baselines, in PyTorch's semantics and initialisation.

Volumes are channels-last, `(b, x, y, z, c)`; kernels `(k, k, k, in, out)`
(PyTorch's `weight.permute(2, 3, 4, 1, 0)` for `Conv3d`,
`weight.permute(2, 3, 4, 0, 1)` for `ConvTranspose3d`). The official
models use PyTorch's defaults: weights and biases of `Linear`, `Conv3d` and
`ConvTranspose3d` are `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`. PyTorch reads
fan_in from its weight layout, `(out, in, k...)` for a convolution but
`(in, out, k...)` for a transposed one, so a transposed convolution's
"fan_in" is `out * k^3`; kept here for fidelity.

Convolutions are sums over kernel taps of a slice times a matrix
(`correlate`; strides by space-to-depth), and a transposed convolution is
one stride-1 convolution with `s^3 * out` channels followed by a
depth-to-space reshape ("sub-pixel convolution"). On XLA CPU, measured on
the baselines' layers, this runs 1-4x faster than `lax` convolutions
forward, 10-140x for the gradients of strided ones, and 3000x for the
MC-dropout net's last transposed layer (7 ms against 21 s with
`lax.conv_transpose`, whose input dilation is XLA CPU's slow path).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
from flax import nnx

from jaxsc.models import layers


def uniform(fan_in: int):
  """Initialiser `U(-1/sqrt(fan_in), 1/sqrt(fan_in))` of any shape."""
  if fan_in < 1:
    raise ValueError(f"fan_in must be >= 1, got {fan_in}")

  def init(key: jax.Array, shape: Sequence[int], dtype=jnp.float32):
    return layers.torch_uniform(key, tuple(shape), fan_in).astype(dtype)

  return init


def linear(in_features: int, out_features: int, *,
           rngs: nnx.Rngs) -> nnx.Linear:
  """`nnx.Linear` with PyTorch's default initialisation."""
  init = uniform(in_features)
  return nnx.Linear(in_features, out_features, kernel_init=init,
                    bias_init=init, rngs=rngs)


def _space_to_depth(x: jax.Array, s: int) -> jax.Array:
  """`(b, n, n, n, c)` to `(b, n/s, n/s, n/s, s^3 c)`, zero-padding n up."""
  extra = [-x.shape[i] % s for i in (1, 2, 3)]
  x = jnp.pad(x, ((0, 0),) + tuple((0, e) for e in extra) + ((0, 0),))
  b, nx, ny, nz, c = x.shape
  x = x.reshape(b, nx // s, s, ny // s, s, nz // s, s, c)
  return x.transpose(0, 1, 3, 5, 2, 4, 6, 7).reshape(
    b, nx // s, ny // s, nz // s, s ** 3 * c)


def _taps(x: jax.Array, kernel: jax.Array, sides: Sequence[int]) -> jax.Array:
  """Stride-1 correlation: one matrix product per tap, summed.

  With fewer outputs over all taps than input channels (a layer to a few
  channels, e.g. the logits), one product maps the input to every tap's
  outputs and shifted slices of those are summed, so the input is read
  once instead of once per tap.
  """
  k, cin, cout = kernel.shape[0], kernel.shape[3], kernel.shape[4]
  offsets = list(itertools.product(range(k), repeat=3))

  def window(v, a, b, c):
    return v[:, a:a + sides[0], b:b + sides[1], c:c + sides[2]]

  if len(offsets) * cout <= cin:
    per_tap = kernel.transpose(3, 0, 1, 2, 4).reshape(cin, -1)
    y = jnp.einsum("bxyzi,io->bxyzo", x, per_tap)
    y = y.reshape(*y.shape[:4], len(offsets), cout)
    terms = (window(y, a, b, c)[..., t, :]
             for t, (a, b, c) in enumerate(offsets))
  else:
    terms = (jnp.einsum("bxyzi,io->bxyzo", window(x, a, b, c),
                        kernel[a, b, c]) for a, b, c in offsets)
  out = None
  for term in terms:
    out = term if out is None else out + term
  return out


def _kernel_to_depth(kernel: jax.Array, s: int) -> jax.Array:
  """`(k, k, k, in, out)` to `(k/s, k/s, k/s, s^3 in, out)`, matching
  `_space_to_depth`: tap `s * j + a` of an axis is tap j, phase a."""
  k, cin, cout = kernel.shape[0], kernel.shape[3], kernel.shape[4]
  m = k // s
  w = kernel.reshape(m, s, m, s, m, s, cin, cout)
  return w.transpose(0, 2, 4, 1, 3, 5, 6, 7).reshape(m, m, m, s ** 3 * cin,
                                                    cout)


def correlate(x: jax.Array, kernel: jax.Array, stride: int) -> jax.Array:
  """Unpadded 3-D cross-correlation, as PyTorch's `conv3d` without bias.

  A stride s > 1 runs as a stride-1 correlation with a `(k/s)^3` kernel on
  the space-to-depth input, so no case has more than `(k/s)^3` taps (8 in
  the baselines) to compile.

  Args:
    x: `(b, n, n, n, in)` volume, already padded.
    kernel: `(k, k, k, in, out)`, k a multiple of the stride.
    stride: `s >= 1`.

  Returns:
    `(b, n', n', n', out)`, `n' = (n - k) // s + 1`.
  """
  k = kernel.shape[0]
  if stride < 1 or k % stride:
    raise ValueError(f"kernel size {k} must be a multiple of stride "
                     f"{stride} >= 1")
  sides = [(x.shape[i] - k) // stride + 1 for i in (1, 2, 3)]
  if min(sides) < 1:
    raise ValueError(f"x {x.shape} is smaller than the kernel {k}")
  if stride > 1:
    x = _space_to_depth(x, stride)
    kernel = _kernel_to_depth(kernel, stride)
  return _taps(x, kernel, sides)


def _pairs(padding) -> tuple[tuple[int, int], ...]:
  """`((lo, hi),) * 3` from an int or one `(lo, hi)` pair."""
  if isinstance(padding, int):
    return ((padding, padding),) * 3
  lo, hi = padding
  return ((int(lo), int(hi)),) * 3


class Conv3d(nnx.Module):
  """PyTorch's `Conv3d` (no groups or dilation), channels last.

  Attributes:
    kernel: `(k, k, k, in, out)`.
    bias: `(out,)`.
  """

  def __init__(self, in_features: int, out_features: int, kernel_size: int,
               *, stride: int = 1, padding: int | tuple[int, int] = 0,
               rngs: nnx.Rngs):
    """Builds the layer.

    Args:
      in_features, out_features: channels.
      kernel_size: `k`, a multiple of `stride`.
      stride: `s >= 1`.
      padding: zeros before and after every axis, an int or a `(lo, hi)`
        pair (TensorFlow's "SAME" for k = 2 is `(0, 1)`).
      rngs: initialisation keys; not stored.
    """
    if stride < 1 or kernel_size % stride:
      raise ValueError(f"kernel_size must be a multiple of stride >= 1, got "
                       f"kernel_size={kernel_size}, stride={stride}")
    init = uniform(in_features * kernel_size ** 3)
    shape = (kernel_size,) * 3 + (in_features, out_features)
    self.kernel = nnx.Param(init(rngs.params(), shape))
    self.bias = nnx.Param(init(rngs.params(), (out_features,)))
    self.stride, self.padding = stride, _pairs(padding)

  def __call__(self, x: jax.Array) -> jax.Array:
    """`(b, n, n, n, in)` to `(b, n', n', n', out)`."""
    cin, cout = self.kernel.shape[-2:]
    if x.ndim != 5 or x.shape[-1] != cin:
      raise ValueError(f"x must be (b, x, y, z, {cin}), got {x.shape}")
    x = jnp.pad(x, ((0, 0),) + self.padding + ((0, 0),))
    y = correlate(x, self.kernel[...], self.stride)
    return y + self.bias[...].reshape(1, 1, 1, 1, cout)


class ConvTranspose3d(nnx.Module):
  """PyTorch's `ConvTranspose3d` (no groups or dilation), channels last.

  Output side `(n - 1) * stride - 2 * padding + kernel + output_padding`.

  Attributes:
    kernel: `(k, k, k, in, out)` weights; `kernel[t]` feeds output
      `stride * i + t - padding` from input `i` (PyTorch's
      `weight.permute(2, 3, 4, 0, 1)`).
    bias: `(out,)`.
  """

  def __init__(self, in_features: int, out_features: int, kernel_size: int,
               *, stride: int, padding: int = 0, output_padding: int = 0,
               rngs: nnx.Rngs):
    """Builds the layer.

    Args:
      in_features, out_features: channels.
      kernel_size: `k`, a multiple of `stride`.
      stride: `s >= 1`.
      padding: voxels cropped from both ends of every axis, `< k`.
      output_padding: voxels added at the end of every axis, `< s`.
      rngs: initialisation keys; not stored.
    """
    if stride < 1 or kernel_size % stride:
      raise ValueError(f"kernel_size must be a multiple of stride >= 1, got "
                       f"kernel_size={kernel_size}, stride={stride}")
    if not 0 <= output_padding < stride or not 0 <= padding < kernel_size:
      raise ValueError(f"need 0 <= output_padding < stride and 0 <= padding "
                       f"< kernel_size, got {output_padding}, {padding}")
    init = uniform(out_features * kernel_size ** 3)
    shape = (kernel_size,) * 3 + (in_features, out_features)
    self.kernel = nnx.Param(init(rngs.params(), shape))
    self.bias = nnx.Param(init(rngs.params(), (out_features,)))
    self.stride, self.padding = stride, padding
    self.output_padding = output_padding

  def _phase_kernel(self) -> jax.Array:
    """`(m, m, m, in, s^3 * out)` kernel of the stride-1 convolution.

    Output `s * q + a` of an axis sums `x[q - j] * w[a + s * j]` over
    `j < m = k / s`; as a correlation over the input padded by `m - 1`, tap
    `u` carries `w[a + s * (m - 1 - u)]`.
    """
    s = self.stride
    k, _, _, cin, cout = self.kernel.shape
    m = k // s
    w = self.kernel[...].reshape(m, s, m, s, m, s, cin, cout)
    w = w[::-1, :, ::-1, :, ::-1]
    w = w.transpose(0, 2, 4, 6, 1, 3, 5, 7)
    return w.reshape(m, m, m, cin, s ** 3 * cout)

  def __call__(self, x: jax.Array) -> jax.Array:
    """`(b, n, n, n, in)` to `(b, n', n', n', out)` (class docstring)."""
    k, _, _, cin, cout = self.kernel.shape
    if x.ndim != 5 or x.shape[-1] != cin:
      raise ValueError(f"x must be (b, x, y, z, {cin}), got {x.shape}")
    s = self.stride
    m = k // s
    x = jnp.pad(x, ((0, 0),) + ((m - 1, m - 1),) * 3 + ((0, 0),))
    y = correlate(x, self._phase_kernel(), 1)
    b, lx, ly, lz, _ = y.shape
    # Depth to space: phase (a, b, c) of voxel q lands at s * q + phase.
    y = y.reshape(b, lx, ly, lz, s, s, s, cout)
    y = y.transpose(0, 1, 4, 2, 5, 3, 6, 7)
    y = y.reshape(b, s * lx, s * ly, s * lz, cout)
    p, extra = self.padding, self.output_padding
    side = s * lx - 2 * p + extra
    if extra:
      # Voxels no input reaches: only the bias, as in PyTorch.
      y = jnp.pad(y, ((0, 0),) + ((0, extra),) * 3 + ((0, 0),))
    y = y[:, p:p + side, p:p + side, p:p + side]
    return y + self.bias[...].reshape(1, 1, 1, 1, cout)
