"""End-to-end runs of `train_and_evaluate` on the tiny config."""

import glob
import json
import os
import shutil
import tempfile

import jax
import numpy as np
from absl.testing import absltest
from flax import nnx

from jaxsc.models import factory, occupancy, params_io
from jaxsc.train import checkpoint, inputs, logs, loop, parallel, state
from jaxsc.train import config as config_lib

_TINY = os.path.join(config_lib.CONFIG_DIR, "tiny.py")
# Runs of one config compile the same programs; the persistent cache lets a
# resumed run reuse the first run's compilation, as a restarted job would.
_CACHE = tempfile.TemporaryDirectory()
jax.config.update("jax_compilation_cache_dir", _CACHE.name)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

# Few cheap steps, a checkpoint every 2, no validation: for resume tests.
_SHORT = {"num_devices": 1, "train.num_steps": 6, "train.checkpoint_every": 2,
          "train.log_every": 1, "train.batch_size": 4, "eval.every": 0,
          "data.num_points": 256, "data.num_queries": 256}


class _Interrupt(Exception):
  """Stands in for a kill between two checkpoints."""


def _interrupting(after: int, corrupt_at: int | None = None):
  """Wraps `inputs.train_iterator`: raise after `after` batches, or give
  batch `corrupt_at` (1-based) NaN query points."""
  make = inputs.train_iterator

  def train_iterator(config):
    iterator = make(config)
    taken = 0

    class Wrapped:
      def __iter__(self):
        return self

      def __next__(self):
        nonlocal taken
        if taken == after:
          raise _Interrupt()
        taken += 1
        batch = next(iterator)
        if taken == corrupt_at:
          batch = batch.replace(queries=np.full_like(batch.queries, np.nan))
        return batch

      def get_state(self):
        return iterator.get_state()

      def set_state(self, state):
        iterator.set_state(state)

    return Wrapped()

  return train_iterator


def _params(train_state):
  return jax.tree.map(np.asarray, jax.device_get(train_state.params))


class LoopTest(absltest.TestCase):

  def _fast_compile(self):
    """For runs of a few steps: compiling fast beats running fast."""
    jax.config.update("jax_disable_most_optimizations", True)
    self.addCleanup(jax.config.update, "jax_disable_most_optimizations",
                    False)

  def _workdir(self):
    path = tempfile.mkdtemp()
    self.addCleanup(shutil.rmtree, path)
    return path

  def _patch_iterator(self, replacement):
    self.original_iterator = inputs.train_iterator
    inputs.train_iterator = replacement
    self.addCleanup(setattr, inputs, "train_iterator", self.original_iterator)

  def test_tiny_config_overfits_its_shapes(self):
    # One device: the suite forces 4 CPU devices onto 2 cores, which only
    # slows a run whose data parallelism is tested apart (parallel_test).
    # Half of tiny.py's 300 steps at a higher rate: validation IoU 0.79
    # at step 75 and 0.87 at 150 (0.81 / 0.91 at steps 100 / 300 with
    # the config's own rate), in half the suite time.
    config = config_lib.load_config(_TINY, {
      "num_devices": 1, "train.num_steps": 150, "train.learning_rate": 3e-3,
      "train.checkpoint_every": 75, "eval.every": 75})
    workdir = self._workdir()
    loop.train_and_evaluate(config, workdir)
    val = [r for r in logs.read_metrics(workdir) if r["split"] == "val"]
    self.assertEqual([r["step"] for r in val], [75, 150])
    self.assertGreater(val[-1]["iou_occupied"], 0.85)
    # The exported best model scores the same views on its own.
    model, _ = params_io.load_model(os.path.join(workdir, loop.BEST_EXPORT))
    functions, params = occupancy.occupancy_functions(model)
    ious = []
    for batch in inputs.eval_batches(config):
      logits = functions.logits(params, functions.encode(params,
                                                         batch.cloud),
                                batch.queries)
      pred, truth = np.asarray(logits) > 0, batch.labels == 1
      ious += list((pred & truth).sum(-1) / (pred | truth).sum(-1))
    self.assertGreater(np.mean(ious), 0.85)
    self.assertNotEmpty(glob.glob(os.path.join(workdir, "tensorboard",
                                               "events.out.tfevents.*")))
    with open(os.path.join(workdir, checkpoint.CONFIG_FILE)) as f:
      self.assertEqual(json.load(f)["data"]["source"], "synthetic")

  def test_the_weights_average_is_validated_and_exported(self):
    self._fast_compile()
    config = config_lib.load_config(_TINY, {**_SHORT, "eval.every": 3,
                                            "eval.num_views": 8,
                                            "train.ema_decay": 0.9})
    workdir = self._workdir()
    final = jax.device_get(loop.train_and_evaluate(config, workdir))
    for export in (loop.LAST_EXPORT, loop.BEST_EXPORT):
      model, _ = params_io.load_model(os.path.join(workdir, export))
      exported = jax.tree.leaves(nnx.state(model, nnx.Param))
      if export == loop.LAST_EXPORT:
        for got, want in zip(exported, jax.tree.leaves(final.ema_params),
                             strict=True):
          np.testing.assert_array_equal(got, want)
    # The best is one of the validated averages (steps 3 and 6), never
    # the raw weights of the last step.
    self.assertFalse(all(np.array_equal(a, b) for a, b in zip(
      exported, jax.tree.leaves(final.params), strict=True)))
    val = [r["step"] for r in logs.read_metrics(workdir)
           if r["split"] == "val"]
    self.assertEqual(val, [3, 6])

  def test_a_new_run_starts_from_the_trained_model_it_names(self):
    self._fast_compile()
    trained_path = os.path.join(self._workdir(), "model.npz")
    model_config = config_lib.load_config(_TINY, _SHORT).model
    params_io.save_params(trained_path, model_config, nnx.state(
      factory.make_model(model_config, rngs=nnx.Rngs(1))))
    trained, _ = params_io.load_model(trained_path)
    want = jax.tree.leaves(nnx.state(trained, nnx.Param))
    # Another seed: without init_from the weights would differ.
    config = config_lib.load_config(_TINY, {
      **_SHORT, "seed": 5, "train.ema_decay": 0.9,
      "train.init_from": trained_path})
    fresh = loop._initial_state(config, state.make_optimizer(config.train),
                                parallel.make_mesh(1))
    self.assertEqual(int(fresh.step), 0)
    for tree in (fresh.params, fresh.ema_params):
      for got, expected in zip(jax.tree.leaves(jax.device_get(tree)), want,
                               strict=True):
        np.testing.assert_array_equal(got, expected)
    unseeded = loop._initial_state(
      config_lib.load_config(_TINY, {**_SHORT, "seed": 5}),
      state.make_optimizer(config.train), parallel.make_mesh(1))
    self.assertFalse(np.array_equal(jax.tree.leaves(unseeded.params)[0],
                                    want[0]))

  def test_a_new_head_keeps_every_other_trained_layer(self):
    self._fast_compile()
    path = os.path.join(self._workdir(), "trinary.npz")
    trinary = config_lib.load_config(_TINY + ":trinary=true", _SHORT).model
    params_io.save_params(path, trinary, nnx.state(
      factory.make_model(trinary, rngs=nnx.Rngs(1))))
    trained = nnx.to_flat_state(nnx.state(
      params_io.load_model(path)[0], nnx.Param))
    config = config_lib.load_config(_TINY, {
      **_SHORT, "seed": 5, "train.init_from": path,
      "train.init_new_head": True})
    fresh = loop._initial_state(config, state.make_optimizer(config.train),
                                parallel.make_mesh(1))
    model = factory.make_model(config.model, rngs=nnx.Rngs(5))
    nnx.update(model, jax.device_get(fresh.params))
    got = dict(nnx.to_flat_state(nnx.state(model, nnx.Param)))
    seeded = dict(nnx.to_flat_state(nnx.state(factory.make_model(
      config.model, rngs=nnx.Rngs(5)), nnx.Param)))
    head = [k for k in got if k[:2] == ("decoder", "fc_out")]
    self.assertLen(head, 2)
    self.assertEqual(got[("decoder", "fc_out", "kernel")].value.shape[-1], 1)
    for key in head:  # the binary head: the seed's fresh values
      np.testing.assert_array_equal(got[key].value, seeded[key].value)
    for key, value in trained:
      if key[:2] != ("decoder", "fc_out"):
        np.testing.assert_array_equal(got[key].value, value.value)
    self.assertGreater(len(got), len(head) + 4)
    with self.assertRaisesRegex(config_lib.ConfigError,
                                "init_new_head needs .*init_from"):
      config_lib.load_config(_TINY, {**_SHORT, "train.init_new_head": True})

  def test_init_from_refuses_a_file_of_another_model(self):
    self._fast_compile()
    source = self._workdir()
    path = os.path.join(source, "model.npz")
    config = config_lib.load_config(_TINY, {**_SHORT})
    model = factory.make_model(config.model, rngs=nnx.Rngs(0))
    params_io.save_params(path, config.model, nnx.state(model))
    tx = state.make_optimizer(config.train)
    mesh = parallel.make_mesh(1)
    trinary = config_lib.load_config(_TINY + ":trinary=true", {
      **_SHORT, "train.init_from": path})
    with self.assertRaisesRegex(config_lib.ConfigError,
                                r"model.npz.*--config\.model\.num_classes=1"):
      loop._initial_state(trinary, tx, mesh)
    wider = config_lib.load_config(_TINY, {
      **_SHORT, "model.sizes.num_blocks": 2, "train.init_from": path})
    with self.assertRaisesRegex(
        config_lib.ConfigError,
        r"model.npz: its decoder/blocks/2/\S+ is \(16.*absent"):
      loop._initial_state(wider, tx, mesh)
    with self.assertRaisesRegex(config_lib.ConfigError,
                                r"init_from: .*none\.npz: no such model"):
      config_lib.load_config(_TINY, {
        **_SHORT, "train.init_from": os.path.join(source, "none.npz")})

  def test_resumed_run_ends_like_an_uninterrupted_one(self):
    self._fast_compile()
    config = config_lib.load_config(_TINY, _SHORT)
    straight = loop.train_and_evaluate(config, self._workdir())
    workdir = self._workdir()
    self._patch_iterator(_interrupting(after=5))
    with self.assertRaises(_Interrupt):
      loop.train_and_evaluate(config, workdir)
    inputs.train_iterator = self.original_iterator
    resumed = loop.train_and_evaluate(config, workdir)
    jax.tree.map(np.testing.assert_array_equal, _params(resumed),
                 _params(straight))
    steps = [r["step"] for r in logs.read_metrics(workdir)]
    self.assertEqual(steps, [1, 2, 3, 4, 5, 6])

  def test_nonfinite_loss_stops_and_keeps_the_last_good_checkpoint(self):
    self._fast_compile()
    config = config_lib.load_config(_TINY, _SHORT)
    workdir = self._workdir()
    self._patch_iterator(_interrupting(after=-1, corrupt_at=4))
    with self.assertRaisesRegex(loop.NonFiniteLossError, "at step 4.*step 2"):
      loop.train_and_evaluate(config, workdir)
    self.assertEqual(sorted(os.listdir(os.path.join(
      workdir, checkpoint.CHECKPOINT_DIR))), ["2"])

  def test_corrupt_or_foreign_checkpoint_is_refused_and_kept(self):
    self._fast_compile()
    config = config_lib.load_config(_TINY, {**_SHORT,
                                            "train.num_steps": 2})
    workdir = self._workdir()
    loop.train_and_evaluate(config, workdir)
    trinary = config_lib.load_config(_TINY, {**_SHORT, "train.num_steps": 4,
                                             "model.num_classes": 3})
    with self.assertRaisesRegex(checkpoint.CheckpointError, "incompatible"):
      loop.train_and_evaluate(trinary, workdir)
    root = os.path.join(workdir, checkpoint.CHECKPOINT_DIR, "2")
    manifest = os.path.join(root, "state", "manifest.ocdbt")
    with open(manifest, "wb") as f:
      f.write(b"not a manifest")
    longer = config_lib.load_config(_TINY, {**_SHORT, "train.num_steps": 4})
    with self.assertRaisesRegex(checkpoint.CheckpointError, "corrupt"):
      loop.train_and_evaluate(longer, workdir)
    self.assertEqual(os.listdir(os.path.join(workdir,
                                             checkpoint.CHECKPOINT_DIR)),
                     ["2"])
    with open(manifest, "rb") as f:
      self.assertEqual(f.read(), b"not a manifest")


class LogsTest(absltest.TestCase):

  def test_resumed_logs_drop_what_followed_the_checkpoint(self):
    workdir = tempfile.mkdtemp()
    self.addCleanup(shutil.rmtree, workdir)
    first = logs.MetricLogs(workdir, start_step=0, total_steps=9)
    for step in range(1, 6):
      first.write(step, "train", {"loss": 1.0 / step})
    first.close()
    resumed = logs.MetricLogs(workdir, start_step=3, total_steps=9)
    resumed.write(4, "train", {"loss": 0.2})
    resumed.close()
    records = logs.read_metrics(workdir)
    self.assertEqual([r["step"] for r in records], [1, 2, 3, 4])
    self.assertEqual(records[-1]["loss"], 0.2)

  def test_resume_drops_a_half_written_last_line(self):
    # A run killed inside a write leaves half a record and no newline.
    workdir = tempfile.mkdtemp()
    self.addCleanup(shutil.rmtree, workdir)
    first = logs.MetricLogs(workdir, start_step=0, total_steps=9)
    for step in range(1, 4):
      first.write(step, "train", {"loss": 1.0 / step})
    first.close()
    path = os.path.join(workdir, logs.METRICS_FILE)
    with open(path, "a") as f:
      f.write('{"step": 4, "split": "tr')
    self.assertEqual([r["step"] for r in logs.read_metrics(workdir)],
                     [1, 2, 3])
    resumed = logs.MetricLogs(workdir, start_step=3, total_steps=9)
    resumed.write(4, "train", {"loss": 0.2})
    resumed.close()
    with open(path) as f:
      lines = f.read().splitlines()
    self.assertEqual([json.loads(line)["step"] for line in lines],
                     [1, 2, 3, 4])
    # Even with nothing after the checkpoint to drop, the tail goes.
    with open(path, "ab") as f:
      f.write(b"\0\0\0")
    logs.MetricLogs(workdir, start_step=4, total_steps=9).close()
    with open(path, "rb") as f:
      self.assertTrue(f.read().endswith(b'"loss": 0.2}\n'))

  def test_progress_line_has_rate_and_time_left(self):
    progress = logs.Progress(start_step=0, total_steps=100)
    progress.update(10)
    self.assertIn("? steps/s", progress.line(10, {"loss": 0.5}))
    progress.update(20)
    line = progress.line(20, {"loss": 0.25})
    self.assertRegex(line, r"20/100 .* steps/s \| ETA \d+m\d\ds \| loss 0.25")
    self.assertEqual(logs.format_duration(3725), "1h02m05s")


if __name__ == "__main__":
  absltest.main()
