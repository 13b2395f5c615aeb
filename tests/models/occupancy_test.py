"""Tests of the jitted pure query functions: gradients, sampling, caching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxsc.models import factory, occupancy
from jaxsc.types import FeatureField, Lattice, PointCloud
from jaxsc.uncertainty import measures, transforms

TINY = {"hidden_dim": 4, "feature_dim": 4, "num_blocks": 2,
        "unet_channels": (4, 8), "unet_groups": 2}


def tiny_grid_model(num_classes=1, dtype=jnp.float32, seed=0, **config):
  """A tiny ConvONet (grid unless `config` says otherwise) with random
  parameters of the given dtype."""
  config = {"arch": "conv_onet_grid", "num_classes": num_classes,
            "grid_resolution": 4, "plane_resolution": 8, "sizes": TINY,
            **config}
  abstract = factory.abstract_model(config)
  graphdef, state = nnx.split(abstract)
  rng = np.random.default_rng(seed)
  state = jax.tree.map(
    lambda x: jnp.asarray(0.5 * rng.standard_normal(x.shape), dtype), state)
  return nnx.merge(graphdef, state)


def inputs(b=2, n=16, m=7, seed=0, dtype=np.float32):
  rng = np.random.default_rng(seed)
  cloud = PointCloud.from_points(
    jnp.asarray(rng.uniform(-1, 1, (b, n, 3)).astype(dtype)))
  return cloud, jnp.asarray(rng.uniform(-1.2, 1.2, (b, m, 3)).astype(dtype))


def finite_difference(fn, points, h=1e-6):
  """Central differences of a per-point scalar fn, axis by axis."""
  grad = np.zeros(points.shape)
  for axis in range(3):
    step = np.zeros(points.shape)
    step[..., axis] = h
    grad[..., axis] = (np.asarray(fn(points + step))
                       - np.asarray(fn(points - step))) / (2 * h)
  return grad


@pytest.mark.parametrize("num_classes,of,class_index", [
  (1, "logit", 1), (1, "prob", 1), (3, "prob", 2)])
def test_gradient_equals_finite_differences_in_float64(num_classes, of,
                                                       class_index):
  with jax.enable_x64(True):
    model = tiny_grid_model(num_classes, dtype=jnp.float64)
    fns, params = occupancy.occupancy_functions(model)
    cloud, points = inputs(dtype=np.float64)
    field = fns.encode(params, cloud)

    def scalar(p):
      logits = fns.logits(params, field, jnp.asarray(p))
      if num_classes == 3:
        logits = measures.class_vs_rest_logit(logits, class_index, xnp=jnp)
      return logits if of == "logit" else jax.nn.sigmoid(logits)

    _, grad = fns.logits_and_grad(params, field, points, of=of,
                                  class_index=class_index)
    expected = finite_difference(scalar, np.asarray(points))
    np.testing.assert_allclose(grad, expected, rtol=1e-5,
                               atol=1e-6 * np.max(np.abs(expected)))


def test_batched_gradient_equals_per_point_gradient():
  fns, params = occupancy.occupancy_functions(tiny_grid_model())
  cloud, points = inputs(b=2, m=6)
  field = fns.encode(params, cloud)
  logits, grad = fns.logits_and_grad(params, field, points)
  np.testing.assert_allclose(logits, fns.logits(params, field, points),
                             rtol=1e-6)
  for b in range(2):
    one_field = jax.tree.map(lambda x, b=b: x[b:b + 1], field)
    for i in range(6):
      _, g = fns.logits_and_grad(params, one_field,
                                 points[b:b + 1, i:i + 1])
      np.testing.assert_allclose(g[0, 0], grad[b, i], rtol=1e-5, atol=1e-6)


def test_prob_gradient_is_sigmoid_slope_times_logit_gradient():
  fns, params = occupancy.occupancy_functions(tiny_grid_model())
  cloud, points = inputs()
  field = fns.encode(params, cloud)
  logits, g_logit = fns.logits_and_grad(params, field, points)
  _, g_prob = fns.logits_and_grad(params, field, points, of="prob")
  p = np.asarray(jax.nn.sigmoid(logits))
  np.testing.assert_allclose(g_prob, (p * (1 - p))[..., None] * g_logit,
                             rtol=1e-4, atol=1e-7)


def test_each_query_compiles_once_per_shape():
  fns, params = occupancy.occupancy_functions(tiny_grid_model())
  cloud, points = inputs()
  for _ in range(3):
    field = fns.encode(params, cloud)
    fns.logits(params, field, points)
    fns.logits_and_grad(params, field, points)
  assert fns.encode._cache_size() == 1
  assert fns.logits._cache_size() == 1
  assert fns.logits_and_grad._cache_size() == 1
  fns.logits(params, field, points[:, :3])
  assert fns.logits._cache_size() == 2


def test_chunked_queries_equal_one_pass():
  model = tiny_grid_model(num_classes=3)
  whole, params = occupancy.occupancy_functions(model, chunk_size=None)
  chunked, _ = occupancy.occupancy_functions(model, chunk_size=3)
  cloud, points = inputs(b=2, m=8)  # 3 chunks, the last one padded
  field = whole.encode(params, cloud)
  np.testing.assert_allclose(chunked.logits(params, field, points),
                             whole.logits(params, field, points), rtol=1e-5,
                             atol=1e-5)
  for got, want in zip(chunked.logits_and_grad(params, field, points),
                       whole.logits_and_grad(params, field, points),
                       strict=True):
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
  with pytest.raises(ValueError, match="chunk_size"):
    occupancy.occupancy_functions(model, chunk_size=0)


def tiny_lattice(seed=0):
  """A lattice of 5 x 4 x 3 points, some outside the cube."""
  rng = np.random.default_rng(seed)
  return Lattice(*(jnp.asarray(rng.uniform(-1.4, 1.4, n).astype(np.float32))
                   for n in (5, 4, 3)))


@pytest.mark.parametrize("arch,decoder,num_classes,chunk_size", [
  ("conv_onet_grid", "mugs", 1, 13), ("conv_onet_3plane", "mugs", 3, 13),
  ("conv_onet_3plane", "original", 1, 13),
  ("conv_onet_grid", "original", 3, 13), ("conv_onet_grid", "mugs", 1, 7),
  ("conv_onet_3plane", "mugs", 3, None)])
def test_lattice_logits_equal_logits_at_its_points(arch, decoder,
                                                   num_classes, chunk_size):
  # 13 cuts the 4 x 3 slices into slabs of one slice, 7 into rows of one
  # slice, both with padded blocks; None decodes the lattice at once.
  model = tiny_grid_model(num_classes, arch=arch, decoder=decoder)
  fns, params = occupancy.occupancy_functions(model, chunk_size=chunk_size)
  cloud, _ = inputs(b=2)
  field = fns.encode(params, cloud)
  lattice = tiny_lattice()
  points = jnp.broadcast_to(lattice.points(), (2, 60, 3))
  got = fns.logits(params, field, lattice)
  assert got.shape == (2, 60) + ((3,) if num_classes == 3 else ())
  # The random weights make logits of up to ~1e13: compare relatively.
  np.testing.assert_allclose(got, fns.logits(params, field, points),
                             rtol=1e-4, atol=1e-5)


def test_lattice_logits_of_a_model_without_decode_lattice_use_points():
  model = NoisyModel()
  fns, params = occupancy.occupancy_functions(model, chunk_size=8)
  cloud, _ = inputs(b=2)
  field = fns.encode(params, cloud)
  lattice = tiny_lattice(1)
  points = jnp.broadcast_to(lattice.points(), (2, 60, 3))
  np.testing.assert_allclose(fns.logits(params, field, lattice),
                             model.decode(field, points), rtol=1e-6)


def test_lattice_gradient_norm_equals_the_points_one():
  fns, params = occupancy.occupancy_functions(tiny_grid_model(),
                                              chunk_size=7)
  cloud, _ = inputs(b=2)
  field = fns.encode(params, cloud)
  lattice = tiny_lattice(2)
  points = jnp.broadcast_to(lattice.points(), (2, 60, 3))
  fn = jax.jit(transforms.value_and_grad_norm(fns.logits))
  for got, want in zip(fn(params, field, lattice), fn(params, field, points),
                       strict=True):
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_unknown_gradient_target_raises():
  fns, params = occupancy.occupancy_functions(tiny_grid_model())
  cloud, points = inputs()
  field = fns.encode(params, cloud)
  with pytest.raises(ValueError, match="of must be"):
    fns.logits_and_grad(params, field, points, of="entropy")
  with pytest.raises(ValueError, match="cls must be"):
    measures.class_vs_rest_logit(jnp.zeros((2, 3)), 3, xnp=jnp)


class NoisyModel(nnx.Module):
  """A protocol model with dropout on its feature, for `sample`."""

  def __init__(self):
    self.num_classes = 1
    self.padding = 1.5
    self.w = nnx.Param(jnp.array([[1.0], [-2.0], [0.5]]))

  def encode(self, cloud, *, key=None):
    feature = jnp.mean(cloud.points, axis=1)  # (b, 3)
    if key is not None:
      keep = jax.random.bernoulli(key, 0.5, feature.shape)
      feature = jnp.where(keep, 2.0 * feature, 0.0)
    return FeatureField(voxels=feature)

  def decode(self, field, points):
    return (points @ self.w[...])[..., 0] + jnp.sum(field.voxels, -1)[
      :, None]


def test_sample_is_mean_and_unbiased_variance_over_keys():
  model = NoisyModel()
  fns, params = occupancy.occupancy_functions(model)
  cloud, points = inputs(b=2, m=5)
  keys = jax.random.split(jax.random.key(0), 6)
  mean, var = fns.sample(params, cloud, points, keys)
  passes = np.stack([
    np.asarray(jax.nn.sigmoid(model.decode(model.encode(cloud, key=k),
                                           points)))
    for k in keys])
  np.testing.assert_allclose(mean, passes.mean(axis=0), rtol=1e-5)
  np.testing.assert_allclose(var, passes.var(axis=0, ddof=1), rtol=1e-4,
                             atol=1e-7)
  assert float(jnp.max(var)) > 0


def test_conv_onet_samples_are_deterministic():
  fns, params = occupancy.occupancy_functions(tiny_grid_model(3))
  cloud, points = inputs(b=2, m=5)
  mean, var = fns.sample(params, cloud, points,
                         jax.random.split(jax.random.key(1), 2))
  probs = jax.nn.softmax(fns.logits(params, fns.encode(params, cloud),
                                    points), axis=-1)
  assert mean.shape == (2, 5, 3)
  np.testing.assert_allclose(mean, probs, rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(var, 0.0, atol=1e-10)


def test_model_without_protocol_is_refused():
  with pytest.raises(TypeError, match="encode"):
    occupancy.occupancy_functions(nnx.Linear(2, 2, rngs=nnx.Rngs(0)))
