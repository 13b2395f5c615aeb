"""Data parallelism on 4 forced CPU devices matches one device."""

import os

import jax
import numpy as np
from absl.testing import absltest
from flax import nnx

from jaxsc.models import factory
from jaxsc.train import config as config_lib
from jaxsc.train import inputs, parallel, state, step

_TINY = os.path.join(config_lib.CONFIG_DIR, "tiny.py")


class MeshTest(absltest.TestCase):

  def test_batch_is_split_over_the_devices(self):
    self.assertGreaterEqual(jax.device_count(), 4)
    mesh = parallel.make_mesh(4)
    batch = parallel.shard_batch(np.arange(8 * 3).reshape(8, 3), mesh)
    self.assertEqual(batch.shape, (8, 3))
    shards = sorted(batch.addressable_shards, key=lambda s: s.index[0].start)
    self.assertLen(shards, 4)
    np.testing.assert_array_equal(shards[1].data, [[6, 7, 8], [9, 10, 11]])

  def test_indivisible_batch_is_refused(self):
    with self.assertRaisesRegex(ValueError, "divisible by the 4 devices"):
      parallel.local_batch_size(6, parallel.make_mesh(4))

  def test_bad_device_count_is_refused(self):
    with self.assertRaisesRegex(ValueError, "num_devices"):
      parallel.make_mesh(jax.device_count() + 1)

  def test_single_process_needs_no_coordinator(self):
    parallel.initialize_distributed(None, 1, 0)
    with self.assertRaisesRegex(ValueError, "process_id"):
      parallel.initialize_distributed("localhost:1234", 2, 2)


class DataParallelStepTest(absltest.TestCase):

  def setUp(self):
    super().setUp()
    # Two steps each: compiling fast beats running fast.
    jax.config.update("jax_disable_most_optimizations", True)
    self.addCleanup(jax.config.update, "jax_disable_most_optimizations",
                    False)

  def _step(self, config, num_devices, tx):
    """Two training steps from the same init on `num_devices` devices:
    the final parameters and each step's metrics."""
    mesh = parallel.make_mesh(num_devices)
    model = factory.make_model(config.model, rngs=nnx.Rngs(0))
    graphdef, params, model_state = state.split_model(model)
    train_state = parallel.replicate(
      state.create_train_state(params, model_state, tx), mesh)
    train_step = step.make_train_step(graphdef, step.make_loss_fn(config),
                                      tx, mesh)
    iterator = inputs.train_iterator(config)
    key = parallel.replicate(jax.random.key(0), mesh)
    metrics = []
    for _ in range(2):
      batch = parallel.shard_batch(next(iterator), mesh)
      train_state, step_metrics = train_step(train_state, batch, key)
      metrics.append(step_metrics)
    return jax.device_get((train_state.params, metrics))

  def _config(self):
    return config_lib.load_config(_TINY, {
      "train.batch_size": 4, "data.num_points": 256,
      "data.num_queries": 256})

  def test_four_devices_give_the_single_device_adamw_steps(self):
    # One test, two compiles: a second optimizer would compile both
    # programs again (27 s of the suite's time) for the same check.
    config = self._config()
    tx = state.make_optimizer(config.train)
    (params_1, metrics_1), (params_4, metrics_4) = (
      self._step(config, n, tx) for n in (1, 4))
    # The first step starts from the same weights: its loss and the norm of
    # its all-reduced gradient agree to float tolerance; the second sees
    # the update the first made.
    for name in ("loss", "grad_norm"):
      for k, rtol in enumerate((1e-5, 1e-3)):
        np.testing.assert_allclose(metrics_4[k][name], metrics_1[k][name],
                                   rtol=rtol, err_msg=f"{name}, step {k}")
    # Adam divides by the gradient's magnitude, so float noise of gradients
    # near zero moves a weight by a fraction of the rate: compare to it.
    rate = state.learning_rate(config.train)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(
      a, b, rtol=0, atol=0.05 * rate), params_4, params_1)

if __name__ == "__main__":
  absltest.main()
