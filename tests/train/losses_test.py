"""Tests of jaxsc.train.losses against numpy and closed-form references."""

import jax
import jax.numpy as jnp
import numpy as np
from absl.testing import absltest
from scipy import special, stats

from jaxsc.train import losses


def _np_bce(logits, targets):
  """`-t log sigmoid(l) - (1 - t) log(1 - sigmoid(l))`, in float64."""
  logits = logits.astype(np.float64)
  return -(targets * np.log(special.expit(logits))
           + (1 - targets) * np.log(special.expit(-logits)))


class BinaryLossTest(absltest.TestCase):

  def test_mean_matches_numpy(self):
    rng = np.random.default_rng(0)
    logits = rng.normal(0, 4, (3, 50)).astype(np.float32)
    targets = (rng.random((3, 50)) < 0.4).astype(np.float32)
    got = jax.jit(losses.binary_loss)(logits, targets)
    np.testing.assert_allclose(got, _np_bce(logits, targets).mean(),
                               rtol=1e-5)

  def test_hand_value_and_large_logits_are_finite(self):
    got = losses.binary_loss(jnp.array([0.0, 200.0, -200.0]),
                             jnp.array([1.0, 1.0, 1.0]))
    # log 2 for logit 0; ~0 for a confident hit; 200 for a confident miss.
    np.testing.assert_allclose(got, (np.log(2) + 0 + 200) / 3, rtol=1e-5)

  def test_mask_averages_real_entries_only(self):
    logits = jnp.array([[1.0, -2.0, jnp.nan]])
    targets = jnp.array([[1.0, 0.0, 1.0]])
    got = losses.binary_loss(logits, targets,
                             mask=jnp.array([[True, True, False]]))
    np.testing.assert_allclose(
      got, _np_bce(np.array([1.0, -2.0]), np.array([1.0, 0.0])).mean(),
      rtol=1e-5)

  def test_rejects_mismatched_shapes(self):
    with self.assertRaisesRegex(ValueError, "targets must have the shape"):
      losses.binary_loss(jnp.zeros((2, 3)), jnp.zeros((2, 4)))
    with self.assertRaisesRegex(ValueError, "mask must have shape"):
      losses.binary_loss(jnp.zeros((2, 3)), jnp.zeros((2, 3)),
                         mask=jnp.ones((3,), bool))


class TrinaryLossTest(absltest.TestCase):

  def test_matches_numpy_log_softmax(self):
    rng = np.random.default_rng(1)
    logits = rng.normal(0, 3, (2, 40, 3)).astype(np.float32)
    labels = rng.integers(0, 3, (2, 40))
    log_probs = special.log_softmax(logits.astype(np.float64), axis=-1)
    want = -np.take_along_axis(log_probs, labels[..., None], -1).mean()
    got = jax.jit(losses.trinary_loss)(logits, labels)
    np.testing.assert_allclose(got, want, rtol=1e-5)

  def test_uniform_logits_give_log_three(self):
    got = losses.trinary_loss(jnp.zeros((4, 3)), jnp.array([0, 1, 2, 1]))
    np.testing.assert_allclose(got, np.log(3), rtol=1e-6)

  def test_mask_ignores_padding_labels(self):
    logits = jnp.array([[2.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    got = losses.trinary_loss(logits, jnp.array([0, -1]),
                              mask=jnp.array([True, False]))
    want = -special.log_softmax([2.0, 0.0, -1.0])[0]
    np.testing.assert_allclose(got, want, rtol=1e-5)

  def test_rejects_bad_input(self):
    with self.assertRaisesRegex(ValueError, r"logits must be \(\.\.\., 3\)"):
      losses.trinary_loss(jnp.zeros((4, 2)), jnp.zeros((4,), jnp.int32))
    with self.assertRaisesRegex(ValueError, "labels must have shape"):
      losses.trinary_loss(jnp.zeros((4, 3)), jnp.zeros((5,), jnp.int32))
    with self.assertRaisesRegex(ValueError, "labels must be integers"):
      losses.trinary_loss(jnp.zeros((4, 3)), jnp.zeros((4,)))


class DropoutNetLossTest(absltest.TestCase):

  def test_mean_over_voxels(self):
    rng = np.random.default_rng(2)
    logits = rng.normal(size=(2, 4, 4, 4)).astype(np.float32)
    targets = (rng.random((2, 4, 4, 4)) < 0.5).astype(np.float32)
    np.testing.assert_allclose(losses.dropout_net_loss(logits, targets),
                               _np_bce(logits, targets).mean(), rtol=1e-5)
    with self.assertRaisesRegex(ValueError, r"\(b, r, r, r\) or \(b, m\)"):
      losses.dropout_net_loss(jnp.zeros((2, 4, 4)), jnp.zeros((2, 4, 4)))


class GaussianTest(absltest.TestCase):

  def test_kl_closed_form_and_monte_carlo(self):
    mean = np.array([[0.5, -1.0, 0.0]], np.float32)
    logvar = np.array([[0.2, -0.5, 1.0]], np.float32)
    var = np.exp(logvar.astype(np.float64))
    want = 0.5 * np.sum(mean ** 2 + var - 1 - np.log(var))
    np.testing.assert_allclose(losses.gaussian_kl(mean, logvar), [want],
                               rtol=1e-5)
    # The official code's one-sample estimate log q(z) - log p(z), averaged.
    z = mean + np.sqrt(var) * np.random.default_rng(3).normal(
      size=(200_000, 3))
    log_q = stats.norm.logpdf(z, mean, np.sqrt(var)).sum(-1)
    log_p = stats.norm.logpdf(z).sum(-1)
    np.testing.assert_allclose(want, np.mean(log_q - log_p), rtol=2e-2)
    np.testing.assert_allclose(
      losses.gaussian_kl(jnp.zeros((2, 5)), jnp.zeros((2, 5))), [0.0, 0.0])

  def test_nll_matches_scipy(self):
    rng = np.random.default_rng(4)
    x, mean = rng.normal(size=(2, 3, 6)).astype(np.float32)
    logvar = rng.normal(0, 0.5, (3, 6)).astype(np.float32)
    want = -stats.norm.logpdf(x, mean, np.exp(0.5 * logvar)).sum(-1)
    np.testing.assert_allclose(losses.gaussian_nll(x, mean, logvar), want,
                               rtol=1e-5)
    with self.assertRaisesRegex(ValueError, "one shape"):
      losses.gaussian_nll(x, mean, logvar[:, :5])


class VaeLossTest(absltest.TestCase):

  def setUp(self):
    super().setUp()
    rng = np.random.default_rng(5)
    self.logits = rng.normal(size=(2, 3, 3, 3)).astype(np.float32)
    self.targets = (rng.random((2, 3, 3, 3)) < 0.5).astype(np.float32)
    self.mean = rng.normal(size=(2, 7)).astype(np.float32)
    self.logvar = rng.normal(0, 0.3, (2, 7)).astype(np.float32)
    self.box = rng.normal(size=(2, 3)).astype(np.float32)

  def _reconstruction(self):
    return _np_bce(self.logits, self.targets).sum((1, 2, 3)).mean()

  def _kl(self, mean, logvar):
    var = np.exp(logvar.astype(np.float64))
    return (0.5 * np.sum(mean ** 2 + var - 1 - np.log(var), -1)).mean()

  def test_plain_vae(self):
    loss, terms = losses.vae_loss(self.logits, self.targets, self.mean,
                                  self.logvar)
    want_kl = self._kl(self.mean, self.logvar)
    np.testing.assert_allclose(terms["reconstruction"],
                               self._reconstruction(), rtol=1e-5)
    np.testing.assert_allclose(terms["kl"], want_kl, rtol=1e-5)
    self.assertEqual(float(terms["box_nll"]), 0.0)
    np.testing.assert_allclose(loss, self._reconstruction() + want_kl,
                               rtol=1e-5)

  def test_with_box_latent(self):
    loss, terms = jax.jit(losses.vae_loss)(self.logits, self.targets,
                                           self.mean, self.logvar, self.box)
    want_kl = self._kl(self.mean[:, :4], self.logvar[:, :4])
    std = np.exp(0.5 * self.logvar[:, 4:].astype(np.float64))
    want_box = -stats.norm.logpdf(self.box, self.mean[:, 4:], std).sum(
      -1).mean()
    np.testing.assert_allclose(terms["kl"], want_kl, rtol=1e-5)
    np.testing.assert_allclose(terms["box_nll"], want_box, rtol=1e-5)
    np.testing.assert_allclose(
      loss, self._reconstruction() + want_kl + want_box, rtol=1e-5)

  def test_query_targets_estimate_the_voxel_sum(self):
    # 5 queries stand for the 27 voxels: their BCE sum is scaled by 27 / 5.
    logits = self.logits.reshape(2, -1)[:, :5]
    targets = self.targets.reshape(2, -1)[:, :5]
    _, terms = losses.vae_loss(logits, targets, self.mean, self.logvar,
                               voxels_per_target=27 / 5)
    np.testing.assert_allclose(
      terms["reconstruction"],
      27 / 5 * _np_bce(logits, targets).sum(1).mean(), rtol=1e-5)

  def test_box_latent_gets_no_gradient(self):
    grad = jax.grad(lambda box: losses.vae_loss(
      self.logits, self.targets, self.mean, self.logvar, box)[0])(self.box)
    np.testing.assert_array_equal(grad, 0.0)

  def test_rejects_bad_shapes(self):
    with self.assertRaisesRegex(ValueError, "box_latent must be"):
      losses.vae_loss(self.logits, self.targets, self.mean, self.logvar,
                      np.zeros((2, 7), np.float32))
    with self.assertRaisesRegex(ValueError, "logits and targets"):
      losses.vae_loss(self.logits, self.targets[:1], self.mean, self.logvar)


class FlowNllTest(absltest.TestCase):

  def test_matches_scipy_change_of_variables(self):
    rng = np.random.default_rng(6)
    z = rng.normal(size=(5, 4)).astype(np.float32)
    log_det = rng.normal(size=(5,)).astype(np.float32)
    log_prior = stats.multivariate_normal(np.zeros(4)).logpdf(z)
    np.testing.assert_allclose(losses.flow_nll(z, log_det),
                               -np.mean(log_prior + log_det), rtol=1e-5)
    with self.assertRaisesRegex(ValueError, "log_det"):
      losses.flow_nll(z, log_det[:4])


if __name__ == "__main__":
  absltest.main()
