"""Gradient norms, sample moments and class logits against closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import absltest

from jaxsc.types import Lattice
from jaxsc.uncertainty import measures, transforms


def _sphere_logits(params, field, points):
  """Logits `k (r - |p|)` with `k = params`, `r = field` per shape."""
  return params * (field[:, None] - jnp.linalg.norm(points, axis=-1))


class ValueAndGradNormTest(absltest.TestCase):

  def setUp(self):
    super().setUp()
    self.points = np.random.default_rng(0).uniform(-1, 1, (2, 50, 3)
                                                   ).astype(np.float32)
    self.field = jnp.array([0.3, 0.6])

  def test_logit_gradient_norm_is_the_slope(self):
    fn = jax.jit(transforms.value_and_grad_norm(_sphere_logits))
    logits, norm = fn(7.0, self.field, self.points)
    np.testing.assert_allclose(logits, _sphere_logits(7.0, self.field,
                                                      self.points))
    np.testing.assert_allclose(norm, 7.0, rtol=1e-5)

  def test_prob_gradient_norm_has_the_sigmoid_factor(self):
    fn = jax.jit(transforms.value_and_grad_norm(_sphere_logits, of="prob"))
    logits, norm = fn(7.0, self.field, self.points)
    p = 1 / (1 + np.exp(-np.asarray(logits, np.float64)))
    np.testing.assert_allclose(norm, 7.0 * p * (1 - p), rtol=1e-4,
                               atol=1e-7)

  def test_lattice_gradient_equals_the_points_gradient(self):
    def logits_fn(params, field, query):
      # A field that is not separable: x y z couples the three axes.
      points = (jnp.broadcast_to(query.points(xnp=jnp),
                                 (2, query.num_points, 3))
                if isinstance(query, Lattice) else query)
      return (_sphere_logits(params, field, points)
              + jnp.prod(points, axis=-1) ** 2)

    lattice = Lattice(*(jnp.linspace(-1.0, 0.9, n) for n in (4, 3, 5)))
    points = jnp.broadcast_to(lattice.points(), (2, 60, 3))
    for of in ("logit", "prob"):
      fn = jax.jit(transforms.value_and_grad_norm(logits_fn, of=of))
      for got, want in zip(fn(7.0, self.field, lattice),
                           fn(7.0, self.field, points), strict=True):
        self.assertEqual(got.shape, (2, 60))
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)

  def test_rejects_unknown_quantity(self):
    with pytest.raises(ValueError, match="of must be"):
      transforms.value_and_grad_norm(_sphere_logits, of="entropy")


class MeanAndVarianceTest(absltest.TestCase):

  def test_moments_of_the_split_keys(self):
    def sample_fn(params, cloud, points, key):
      noise = jax.random.normal(key, (points.shape[0], 1))
      return params * points[..., 0] + cloud + noise

    points = np.random.default_rng(1).uniform(-1, 1, (3, 8, 3)
                                              ).astype(np.float32)
    key = jax.random.key(4)
    fn = jax.jit(transforms.mean_and_variance(sample_fn, num_samples=6))
    mean, var = fn(2.0, 0.5, points, key)
    logits = np.stack([np.asarray(sample_fn(2.0, 0.5, points, k))
                       for k in jax.random.split(key, 6)]).astype(np.float64)
    probs = 1 / (1 + np.exp(-logits))
    np.testing.assert_allclose(mean, probs.mean(0), rtol=1e-5)
    np.testing.assert_allclose(var, probs.var(0, ddof=1), rtol=1e-4,
                               atol=1e-8)
    # The same key draws the same passes for any subset of points.
    part_mean, _ = jax.jit(transforms.mean_and_variance(sample_fn, 6))(
      2.0, 0.5, points[:, :4], key)
    np.testing.assert_allclose(part_mean, mean[:, :4], rtol=1e-6)

  def test_needs_two_samples(self):
    with pytest.raises(ValueError, match="num_samples"):
      transforms.mean_and_variance(lambda *a: a[2][..., 0], num_samples=1)


class ClassVsRestTest(absltest.TestCase):

  def test_sigmoid_of_class_logit_is_the_softmax_probability(self):
    logits = np.random.default_rng(2).normal(0, 3, (4, 5, 3))
    softmax = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    for cls in range(3):
      binary = measures.class_vs_rest_logit(logits, cls)
      np.testing.assert_allclose(1 / (1 + np.exp(-binary)),
                                 softmax[..., cls], rtol=1e-10)

  def test_transform_of_a_query_function(self):
    def logits_fn(params, field, points):
      return jnp.stack([points[..., 0], params * points[..., 1], field
                        * points[..., 2]], -1)

    points = np.random.default_rng(3).normal(size=(2, 6, 3)).astype(
      np.float32)
    got = jax.jit(transforms.class_vs_rest(logits_fn, 2))(2.0, 3.0, points)
    want = measures.class_vs_rest_logit(
      np.asarray(logits_fn(2.0, 3.0, points)), 2)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="cls"):
      measures.class_vs_rest_logit(np.zeros((2, 3)), 3)


if __name__ == "__main__":
  absltest.main()
