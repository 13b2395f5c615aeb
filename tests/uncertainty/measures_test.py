"""Reductions against closed forms and numpy, in numpy and under jit."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import absltest

from jaxsc.uncertainty import measures


class MeasuresTest(absltest.TestCase):

  def test_logit_inverts_sigmoid_and_stays_finite(self):
    x = np.linspace(-8, 8, 17)
    np.testing.assert_allclose(measures.logit(1 / (1 + np.exp(-x))), x,
                               atol=1e-6)
    ends = measures.logit(np.array([0.0, 1.0]))
    self.assertTrue(np.isfinite(ends).all())
    self.assertLess(ends[0], -13)
    # 0 and 1 clip to the default margin 1e-6: logit(1e-6) and its negative.
    end = math.log(1e-6 / (1 - 1e-6))
    np.testing.assert_allclose(ends, [end, -end], rtol=1e-9)

  def test_sample_moments_match_numpy(self):
    samples = np.random.default_rng(0).random((20, 4, 7))
    np.testing.assert_allclose(measures.sample_mean(samples),
                               samples.sum(0) / 20)
    centred = samples - samples.mean(0)
    np.testing.assert_allclose(measures.sample_variance(samples),
                               (centred**2).sum(0) / 19)
    with pytest.raises(ValueError, match="samples"):
      measures.sample_variance(samples[:1])

  def test_entropies_closed_forms(self):
    self.assertAlmostEqual(float(measures.binary_entropy(0.5)), math.log(2))
    self.assertAlmostEqual(float(measures.binary_entropy(1.0)), 0.0,
                           places=4)
    np.testing.assert_allclose(
      measures.categorical_entropy(np.full((2, 3), 7.0)), math.log(3))
    one_hot = np.array([[50.0, 0.0, 0.0]])
    np.testing.assert_allclose(measures.categorical_entropy(one_hot), 0.0,
                               atol=1e-12)

  def test_mutual_information(self):
    agree = np.full((10, 3), 0.3)
    np.testing.assert_allclose(measures.mutual_information(agree), 0.0,
                               atol=1e-12)
    disagree = np.array([[0.0], [1.0]] * 5)
    np.testing.assert_allclose(measures.mutual_information(disagree),
                               math.log(2), atol=1e-4)

  def test_jax_matches_numpy(self):
    samples = np.random.default_rng(1).random((5, 6)).astype(np.float32)

    @jax.jit
    def reduce(s):
      return (measures.sample_variance(s, xnp=jnp),
              measures.mutual_information(s, xnp=jnp),
              measures.logit(s, xnp=jnp))

    for got, want in zip(reduce(samples),
                         (measures.sample_variance(samples),
                          measures.mutual_information(samples),
                          measures.logit(samples)), strict=True):
      np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)


if __name__ == "__main__":
  absltest.main()
