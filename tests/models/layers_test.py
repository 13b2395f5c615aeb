"""Tests of ConvONet's layers against plain numpy."""

import itertools

import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxsc.models import layers, unet


def numpy_upsample(x):
  """PyTorch linear interpolation x2, align_corners=False, axis by axis."""
  for axis in range(1, x.ndim - 1):
    n = x.shape[axis]
    src = np.maximum((np.arange(2 * n) + 0.5) / 2 - 0.5, 0.0)
    low = np.floor(src).astype(int)
    high = np.minimum(low + 1, n - 1)
    w = (src - low).reshape([-1 if a == axis else 1 for a in range(x.ndim)])
    x = (np.take(x, low, axis=axis) * (1 - w)
         + np.take(x, high, axis=axis) * w)
  return x


def test_upsample_matches_torch_formula():
  x = np.random.default_rng(0).standard_normal((2, 3, 4, 5, 2))
  got = layers.upsample2_linear(jnp.asarray(x, jnp.float32))
  np.testing.assert_allclose(got, numpy_upsample(x), rtol=1e-5, atol=1e-5)


def test_max_pool_matches_numpy():
  x = np.random.default_rng(1).standard_normal((2, 4, 6, 3))
  expected = x.reshape(2, 2, 2, 3, 2, 3).max(axis=(2, 4))
  np.testing.assert_allclose(layers.max_pool2(jnp.asarray(x)), expected)
  with pytest.raises(ValueError, match="even"):
    layers.max_pool2(jnp.zeros((1, 3, 4, 2)))


# A mean 1e5 times the spread must not cancel in the one-pass variance.
@pytest.mark.parametrize("spread,mean", [(3.0, 1.0), (0.01, 1000.0)])
def test_group_norm_matches_numpy(spread, mean):
  rng = np.random.default_rng(2)
  x = (rng.standard_normal((2, 3, 3, 3, 6)) * spread + mean).astype(
    np.float32)
  norm = layers.GroupNorm(6, 3)
  norm.scale[...] = rng.standard_normal(6)
  norm.bias[...] = rng.standard_normal(6)
  g = x.astype(np.float64).reshape(2, -1, 3, 2)
  mean = g.mean(axis=(1, 3), keepdims=True)
  var = g.var(axis=(1, 3), keepdims=True)
  expected = ((g - mean) / np.sqrt(var + 1e-5)).reshape(x.shape)
  expected = expected * np.asarray(norm.scale[...]) + np.asarray(
    norm.bias[...])
  np.testing.assert_allclose(norm(jnp.asarray(x)), expected, rtol=1e-3,
                             atol=1e-3)


def test_transposed_conv_matches_numpy():
  rng = np.random.default_rng(3)
  layer = unet.ConvTranspose2x2(3, 2, rngs=nnx.Rngs(0))
  x = rng.standard_normal((1, 2, 3, 3)).astype(np.float32)
  kernel, bias = np.asarray(layer.kernel[...]), np.asarray(layer.bias[...])
  expected = np.zeros((1, 4, 6, 2))
  for i, j, a, b in itertools.product(range(2), range(3), range(2),
                                      range(2)):
    expected[0, 2 * i + a, 2 * j + b] = x[0, i, j] @ kernel[a, b] + bias
  np.testing.assert_allclose(layer(jnp.asarray(x)), expected, rtol=1e-5,
                             atol=1e-5)


def test_resnet_block_starts_as_its_shortcut_plus_bias():
  # As in the official code only fc_1's weight is zero, not its bias.
  block = layers.ResnetBlockFC(5, 3, rngs=nnx.Rngs(0))
  x = np.random.default_rng(4).standard_normal((7, 5)).astype(np.float32)
  expected = (x @ np.asarray(block.shortcut.kernel[...])
              + np.asarray(block.fc_1.bias[...]))
  np.testing.assert_allclose(block(jnp.asarray(x)), expected, rtol=1e-5,
                             atol=1e-6)


def test_torch_init_bounds():
  w = layers.Dense(100, 50, rngs=nnx.Rngs(0)).kernel[...]
  assert float(jnp.max(jnp.abs(w))) <= 0.1
  assert float(jnp.std(w)) == pytest.approx(0.1 / np.sqrt(3), rel=0.05)
