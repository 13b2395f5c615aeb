"""The four uncertain-region rules on hand-made fields with known answers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import absltest, parameterized

from jaxsc.uncertainty import measures, rules, transforms

TAU, TAU_U = 0.5, 0.02


def _plateau_logits(params, field, points):
  """A sharp surface at x = 0 (occupied for x <= 0), a flat low plateau of
  probability 0.05 on 0.5 <= x <= 1, confident free space elsewhere."""
  x = points[..., 0]
  plateau = (x >= 0.5) & (x <= 1.0)
  return jnp.where(x < 0.3, -params * x,
                   jnp.where(plateau, field, -8.0))


class GradientRuleTest(parameterized.TestCase):

  @parameterized.parameters("logit", "prob")
  def test_plateau_is_uncertain_and_the_surface_shell_is_not(self, of):
    x = np.linspace(-1.0, 1.2, 2201, dtype=np.float32)
    points = np.stack([x, 0 * x, 0 * x], -1)[None]
    fn = jax.jit(transforms.value_and_grad_norm(_plateau_logits, of=of))
    logits, norm = fn(50.0, float(measures.logit(0.05)), points)
    regions = rules.gradient_rule(np.asarray(logits), np.asarray(norm),
                                  tau=TAU, tau_u=TAU_U, axis=-1)
    plateau = (x >= 0.5) & (x <= 1.0)
    np.testing.assert_array_equal(regions.uncertain[0], plateau)
    np.testing.assert_array_equal(regions.occupied[0], x <= 0)
    # The shell passes the occupancy band: only the gradient removes it.
    shell = (x > 0) & (-50 * x >= measures.logit(TAU_U))
    self.assertGreater(shell.sum(), 50)
    self.assertFalse(regions.uncertain[0][shell].any())

  def test_reference_overrides_the_mean(self):
    logits = np.full(4, -1.0)
    norm = np.array([0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(
      rules.gradient_rule(logits, norm, tau=TAU, tau_u=TAU_U).uncertain,
      [True, True, False, False])
    np.testing.assert_array_equal(
      rules.gradient_rule(logits, norm, tau=TAU, tau_u=TAU_U,
                          reference=2.0).uncertain,
      [True, True, True, False])

  def test_grid_batch_uses_each_shapes_own_mean(self):
    rng = np.random.default_rng(0)
    logits = rng.normal(-2, 2, (2, 4, 4, 4))
    norm = rng.random((2, 4, 4, 4)) * np.array([1.0, 10.0])[:, None, None,
                                                            None]
    batched = rules.gradient_rule(logits, norm, tau=TAU, tau_u=0.05,
                                  axis=(1, 2, 3))
    for b in range(2):
      single = rules.gradient_rule(logits[b], norm[b], tau=TAU, tau_u=0.05)
      np.testing.assert_array_equal(batched.uncertain[b], single.uncertain)

  def test_runs_under_jit(self):
    logits = np.random.default_rng(1).normal(-2, 2, (3, 40))
    norm = np.random.default_rng(2).random((3, 40))
    fn = jax.jit(lambda x, g: rules.gradient_rule(x, g, tau=TAU, tau_u=0.05,
                                                  axis=-1, xnp=jnp))
    got = fn(logits, norm)
    want = rules.gradient_rule(logits, norm, tau=TAU, tau_u=0.05, axis=-1)
    np.testing.assert_array_equal(got.uncertain, want.uncertain)
    np.testing.assert_array_equal(got.occupied, want.occupied)

  def test_rejects_bad_thresholds(self):
    with pytest.raises(ValueError,
                       match=r"tau_u \(0.4\) must be below tau \(0.3\)"):
      rules.gradient_rule(np.zeros(2), np.zeros(2), tau=0.3, tau_u=0.4)
    with pytest.raises(ValueError, match="tau must be"):
      rules.gradient_rule(np.zeros(2), np.zeros(2), tau=1.0, tau_u=0.4)


class TrinaryRuleTest(absltest.TestCase):

  def test_thresholds_not_argmax_and_occupied_wins(self):
    probs = np.array([[0.1, 0.8, 0.1],    # occupied
                      [0.3, 0.3, 0.4],    # uncertain
                      [0.7, 0.2, 0.1],    # free
                      [1e-9, 0.6, 0.4],   # passes both: occupied
                      [0.5, 0.1, 0.4]])   # argmax free, uncertain here
    regions = rules.trinary_rule(np.log(probs), tau=TAU, tau_u=0.2)
    np.testing.assert_array_equal(regions.occupied, [1, 0, 0, 1, 0])
    np.testing.assert_array_equal(regions.uncertain, [0, 1, 0, 0, 1])
    np.testing.assert_array_equal(rules.labels(regions), [1, 2, 0, 1, 2])

  def test_rejects_non_trinary_logits(self):
    with pytest.raises(ValueError, match="logits"):
      rules.trinary_rule(np.zeros((4, 2)), tau=TAU, tau_u=0.2)


class VarianceRuleTest(absltest.TestCase):

  def test_band_and_variance_criterion(self):
    # tau_u = 0.1: band p in [0.1, sigmoid(0.5 logit 0.1)] = [0.1, 0.25].
    mean = np.array([0.05, 0.1, 0.2, 0.24, 0.26, 0.2, 0.6])
    variance = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0])
    regions = rules.variance_rule(mean, variance, tau=TAU, tau_u=0.1)
    np.testing.assert_array_equal(regions.uncertain, [0, 1, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(regions.occupied, [0, 0, 0, 0, 0, 0, 1])

  def test_rejects_tau_u_without_a_band(self):
    with pytest.raises(ValueError, match="0.5"):
      rules.variance_rule(np.zeros(2), np.zeros(2), tau=0.7, tau_u=0.6)


class MaskedFieldTest(absltest.TestCase):

  def test_superlevel_set_is_the_mask(self):
    rng = np.random.default_rng(3)
    logits = rng.normal(-2, 2, 100)
    regions = rules.gradient_rule(logits, rng.random(100), tau=TAU,
                                  tau_u=0.05)
    level = float(measures.logit(0.05))
    field = rules.masked_field(logits, regions.uncertain, level)
    np.testing.assert_array_equal(field >= level, regions.uncertain)


if __name__ == "__main__":
  absltest.main()
