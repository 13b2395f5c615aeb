"""The per-backend kernels (`jaxsc.models.kernels`), checked on CPU: XLA's
convolution against the Winograd path, bf16 decoder products against
float32, and the switch reaching jitted functions built afterwards."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxsc.models import factory, kernels, layers, occupancy
from jaxsc.types import PointCloud

SIZES = {"hidden_dim": 8, "feature_dim": 8, "num_blocks": 2,
         "unet_channels": (8, 16), "unet_groups": 2, "unet_depth": 2,
         "unet_start": 8}


def _model(arch):
  """A small ConvONet with random parameters, filled from numpy (no
  initialiser to compile)."""
  # 16 cells per axis: the Winograd F(4, 3) path, the one used in practice.
  config = {"arch": arch, "grid_resolution": 16, "plane_resolution": 16,
            "sizes": SIZES}
  abstract = factory.abstract_model(config)
  graphdef, state = nnx.split(abstract)
  rng = np.random.default_rng(1)
  state = jax.tree.map(
    lambda x: jnp.asarray(0.3 * rng.standard_normal(x.shape), x.dtype), state)
  return nnx.merge(graphdef, state)


def _logits(model, cloud, queries):
  fns, params = occupancy.occupancy_functions(model)
  return np.asarray(fns.logits(params, fns.encode(params, cloud), queries))


@pytest.fixture(scope="module")
def inputs():
  rng = np.random.default_rng(0)
  cloud = PointCloud.from_points(jnp.asarray(
    rng.uniform(-0.5, 0.5, (1, 300, 3)), jnp.float32))
  queries = jnp.asarray(rng.uniform(-1.2, 1.2, (1, 1000, 3)), jnp.float32)
  return cloud, queries


@pytest.mark.parametrize("arch", ["conv_onet_grid", "conv_onet_3plane"])
def test_xla_convolutions_give_the_winograd_logits(arch, inputs):
  model = _model(arch)
  want = _logits(model, *inputs)
  kernels.apply(model, kernels.Kernels(conv="lax"))
  convs = [n for _, n in nnx.iter_graph(model) if isinstance(n, layers.Conv)]
  assert convs and all(conv.impl == "lax" for conv in convs)
  got = _logits(model, *inputs)
  np.testing.assert_allclose(got, want, rtol=1e-3,
                             atol=1e-3 * np.abs(want).max())


def test_bf16_decoder_stays_close_to_float32(inputs):
  model = _model("conv_onet_grid")
  want = _logits(model, *inputs)
  kernels.apply(model, kernels.for_backend("gpu"))
  got = _logits(model, *inputs)
  assert not np.array_equal(got, want)  # the bf16 path really ran
  scale = np.abs(want).max()
  assert np.abs(got - want).max() < 0.03 * scale
  # The occupancy decision (the sign) almost never flips.
  assert np.mean(np.sign(got) == np.sign(want)) > 0.98
  # The coordinates' embedding and the encoder keep float32.
  assert model.decoder.fc_p.compute_dtype is None
  assert all(n.compute_dtype is None for _, n in nnx.iter_graph(
    model.encoder) if isinstance(n, layers.Dense))


def test_a_conv_layers_gradients_agree_across_kernels(ndim=3):
  conv = layers.Conv(4, 6, ndim=ndim, rngs=nnx.Rngs(0))
  x = jnp.asarray(np.random.default_rng(2).standard_normal(
    (1,) + (16,) * ndim + (4,)), jnp.float32)

  def grads(impl):
    conv.impl = impl
    graphdef, params = nnx.split(conv)
    loss = lambda p, x: jnp.sum(jnp.sin(nnx.merge(graphdef, p)(x)))
    return jax.jit(jax.grad(loss, argnums=(0, 1)))(params, x)

  want, got = grads("winograd"), grads("lax")
  for w, g in zip(jax.tree.leaves(want), jax.tree.leaves(got), strict=True):
    np.testing.assert_allclose(g, w, rtol=1e-3,
                               atol=1e-3 * float(np.abs(w).max()))


def test_backends_choose_their_kernels():
  assert kernels.for_backend("cpu") == kernels.Kernels()
  assert kernels.for_backend("gpu") == kernels.Kernels("lax", "bfloat16")
  assert kernels.for_backend() == kernels.Kernels()  # this machine: CPU
  with pytest.raises(ValueError, match="conv"):
    kernels.Kernels(conv="cudnn")
