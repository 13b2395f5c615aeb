"""Tests of jaxsc.models.winograd: conv_same and its VJP against numpy/lax."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsc.models import winograd


def numpy_conv(x, kernel):
  """Cross-correlation, stride 1, zero padding 1, by summing the taps."""
  d = x.ndim - 2
  spatial = x.shape[1:-1]
  xp = np.pad(x, [(0, 0)] + [(1, 1)] * d + [(0, 0)])
  out = np.zeros(x.shape[:-1] + (kernel.shape[-1],))
  for tap in itertools.product(range(3), repeat=d):
    window = tuple(slice(t, t + n) for t, n in zip(tap, spatial, strict=True))
    out += xp[(slice(None),) + window] @ kernel[tap]
  return out


# Sizes 16 and 32 run Winograd F(4, 3), other even sizes F(2, 3), odd
# ones the tap matmul.
@pytest.mark.parametrize("d,c,o,size", [(2, 3, 5, 5), (3, 4, 2, 5),
                                        (2, 3, 5, 6), (3, 4, 2, 4),
                                        (2, 3, 5, 32), (3, 4, 2, 16)])
def test_conv_same_matches_numpy(d, c, o, size):
  rng = np.random.default_rng(d)
  x = rng.standard_normal((2,) + (size,) * d + (c,)).astype(np.float32)
  kernel = rng.standard_normal((3,) * d + (c, o)).astype(np.float32)
  got = np.asarray(winograd.conv_same(jnp.asarray(x), jnp.asarray(kernel)))
  expected = numpy_conv(x, kernel)
  # F(4, 3)'s transforms hold entries up to 8 and 1/24: float32 errors
  # are ~3e-5 of the output's scale, not of each value.
  error = np.max(np.abs(got - expected)) / np.max(np.abs(expected))
  assert error < 1e-4


@pytest.mark.parametrize("d,size", [(3, 16), (3, 8), (2, 32), (2, 12)])
def test_conv_same_gradient_matches_lax(d, size):
  # The U-Nets train through the Winograd convolutions' own backward pass
  # (flipped-kernel convolution, transposed transforms): it must be the
  # convolution's gradient, for F(4, 3) (16, 32) and F(2, 3) (8, 12).
  rng = np.random.default_rng(3)
  x = jnp.asarray(rng.standard_normal((2,) + (size,) * d + (3,)),
                  jnp.float32)
  kernel = jnp.asarray(rng.standard_normal((3,) * d + (3, 4)), jnp.float32)
  target = jnp.asarray(rng.standard_normal((2,) + (size,) * d + (4,)),
                       jnp.float32)

  def loss(conv, x, kernel):
    return jnp.sum((conv(x, kernel) - target) ** 2)

  def lax_conv(x, kernel):
    spec = "NDHWC"[:1] + "DHW"[3 - d:] + "C"
    return jax.lax.conv_general_dilated(
      x, kernel, (1,) * d, "SAME",
      dimension_numbers=(spec, spec[1:-1] + "IO", spec),
      precision="highest")

  got = jax.jit(jax.grad(lambda *a: loss(winograd.conv_same, *a), (0, 1)))(
    x, kernel)
  want = jax.grad(lambda *a: loss(lax_conv, *a), (0, 1))(x, kernel)
  for g, w in zip(got, want, strict=True):
    assert g.shape == w.shape and g.dtype == w.dtype
    assert np.max(np.abs(g - w)) < 1e-4 * np.max(np.abs(w))
