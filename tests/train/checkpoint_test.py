"""Checkpoints round-trip; corrupt or foreign ones are refused."""

import dataclasses
import glob
import os
import shutil
import signal
import subprocess
import sys
import tempfile

import jax
import numpy as np
import optax
from absl.testing import absltest
from flax import nnx, struct

from jaxsc.models import factory
from jaxsc.train import checkpoint, parallel, state
from jaxsc.train import config as config_lib

_TINY = os.path.join(config_lib.CONFIG_DIR, "tiny.py")


def _setup(config):
  """A TrainState of the config's shapes filled with random numbers.

  Real initialisation would compile an op per parameter shape; a checkpoint
  only needs arrays of the right structure.
  """
  abstract = factory.abstract_model(config.model)
  _, params, model_state = state.split_model(abstract)
  rng = np.random.default_rng(0)
  params = jax.tree.map(
    lambda x: rng.normal(size=x.shape).astype(x.dtype), params)
  tx = state.make_optimizer(config.train)
  mesh = parallel.make_mesh(1)
  return parallel.replicate(
    state.create_train_state(params, model_state, tx), mesh), mesh


def _abstract(tree, mesh):
  sharding = parallel.replicated(mesh)
  return jax.tree.map(
    lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), tree)


def _assert_trees_equal(a, b):
  jax.tree.map(lambda x, y: np.testing.assert_array_equal(
    np.asarray(x), np.asarray(y)), a, b)


# Saves step 5 (what CheckpointTest.setUp builds), then starts step 10 and
# SIGKILLs itself at the first rename under step 10's temporary directory:
# some of its items are written, none committed.
_KILLED_SAVE = """
import os, signal, sys
sys.path.insert(0, sys.argv[1])
import checkpoint_test as t
from orbax.checkpoint._src.path import async_path
from jaxsc.train import checkpoint, config as config_lib
config = config_lib.load_config(t._TINY)
state, _ = t._setup(config)
state = state.replace(step=state.step + 5)
ckpts = checkpoint.Checkpoints(sys.argv[2], keep=1)
ckpts.save(5, state, {"data": {"next_index": 5}}, config)
ckpts.wait()
rename = async_path.rename
async def dying(src, dst):
  if "10.orbax-checkpoint-tmp" in str(src):
    os.kill(os.getpid(), signal.SIGKILL)
  return await rename(src, dst)
async_path.rename = dying
ckpts.save(10, state.replace(step=state.step + 5),
           {"data": {"next_index": 10}}, config)
ckpts.wait()
"""


class CheckpointTest(absltest.TestCase):

  def setUp(self):
    super().setUp()
    self.workdir = tempfile.mkdtemp()
    self.addCleanup(shutil.rmtree, self.workdir)
    self.config = config_lib.load_config(_TINY)
    self.state, self.mesh = _setup(self.config)
    self.state = self.state.replace(step=self.state.step + 5)

  def _save(self, step=5):
    ckpts = checkpoint.Checkpoints(self.workdir, keep=2)
    ckpts.save(step, self.state, {"data": {"next_index": step}},
               self.config)
    ckpts.close()

  def _restore(self, config=None):
    """Restores into the shapes of a run of `config` (an average of the
    weights where its ema_decay asks for one)."""
    config = config or self.config
    like = self.state.replace(ema_params=self.state.params
                              if config.train.ema_decay > 0 else None)
    ckpts = checkpoint.Checkpoints(self.workdir, keep=2)
    try:
      return ckpts.restore(_abstract(like, self.mesh), config)
    finally:
      ckpts.close()

  def test_round_trip(self):
    self._save()
    restored, progress = self._restore()
    _assert_trees_equal(restored, self.state)
    self.assertEqual(progress, {"data": {"next_index": 5}})

  def test_latest_step_ignores_unfinished_saves(self):
    self._save(5)
    # What an interrupted save leaves: orbax's temporary directory.
    os.makedirs(os.path.join(self.workdir, checkpoint.CHECKPOINT_DIR,
                             "10.orbax-checkpoint-tmp-1"))
    ckpts = checkpoint.Checkpoints(self.workdir, keep=2)
    self.addCleanup(ckpts.close)
    self.assertEqual(ckpts.latest_step(), 5)

  def test_incompatible_config_is_refused(self):
    self._save()
    other = config_lib.load_config(_TINY, {"model.num_classes": 3})
    with self.assertRaisesRegex(checkpoint.CheckpointError,
                                "incompatible.*num_classes"):
      self._restore(other)

  def test_steps_may_change_on_resume(self):
    self._save()
    longer = config_lib.load_config(_TINY, {"train.num_steps": 10_000})
    restored, _ = self._restore(longer)
    _assert_trees_equal(restored, self.state)

  def test_the_weights_average_round_trips(self):
    config = config_lib.load_config(_TINY, {"train.ema_decay": 0.99})
    average = jax.tree.map(lambda x: x + 1, self.state.params)
    self.state = self.state.replace(ema_params=average)
    ckpts = checkpoint.Checkpoints(self.workdir, keep=2)
    ckpts.save(5, self.state, {"data": {}}, config)
    ckpts.close()
    restored, _ = self._restore(config)
    _assert_trees_equal(restored, self.state)
    # A run that keeps no average resumes the weights and drops it.
    restored, _ = self._restore(self.config)
    self.assertIsNone(restored.ema_params)
    _assert_trees_equal(restored, self.state.replace(ema_params=None))

  def test_a_resumed_run_starts_its_average_at_the_restored_weights(self):
    self._save()
    config = config_lib.load_config(_TINY, {"train.ema_decay": 0.999})
    restored, progress = self._restore(config)
    _assert_trees_equal(restored,
                        self.state.replace(ema_params=self.state.params))
    self.assertEqual(progress, {"data": {"next_index": 5}})
    # A copy, not the same buffers: a step that donates its input state
    # could not hand over one buffer twice.
    for a, b in zip(jax.tree.leaves(restored.ema_params),
                    jax.tree.leaves(restored.params), strict=True):
      self.assertIsNot(a, b)

  def test_configs_from_before_the_average_mean_none(self):
    stored = checkpoint.config_dict(self.config)
    del stored["train"]["ema_decay"]
    self.assertEqual(checkpoint.compatibility_keys(stored),
                     checkpoint.compatibility_keys(
                       checkpoint.config_dict(self.config)))

  def test_checkpoints_from_before_the_average_resume(self):
    # The layout of TrainState before it had `ema_params`, fields in the
    # same order, so the stored digest is the one the old code wrote.
    @struct.dataclass
    class OldTrainState:
      step: jax.Array
      params: nnx.State
      model_state: nnx.State
      opt_state: optax.OptState
      nonfinite_step: jax.Array

    old = OldTrainState(**{f.name: getattr(self.state, f.name)
                           for f in dataclasses.fields(OldTrainState)})
    stored = checkpoint.config_dict(self.config)
    del stored["train"]["ema_decay"]
    ckpts = checkpoint.Checkpoints(self.workdir, keep=2)
    ckpts.save(5, old, {"data": {"next_index": 5}}, stored)
    ckpts.close()
    restored, progress = self._restore()
    self.assertIsInstance(restored, state.TrainState)
    self.assertIsNone(restored.ema_params)
    _assert_trees_equal(restored, self.state)
    self.assertEqual(progress, {"data": {"next_index": 5}})
    # A run that keeps an average starts it from such a checkpoint too.
    restored, _ = self._restore(
      config_lib.load_config(_TINY, {"train.ema_decay": 0.9}))
    _assert_trees_equal(restored,
                        self.state.replace(ema_params=self.state.params))

  def _data_files(self, count):
    """The `count` largest array files of the saved state."""
    root = os.path.join(self.workdir, checkpoint.CHECKPOINT_DIR, "5",
                        "state")
    files = [f for f in glob.glob(os.path.join(root, "**", "d", "*"),
                                  recursive=True) if os.path.isfile(f)]
    return sorted(files, key=os.path.getsize)[-count:]

  def test_corrupted_data_is_refused_never_restored(self):
    self._save()
    backup = tempfile.mkdtemp()
    self.addCleanup(shutil.rmtree, backup)
    shutil.copytree(self.workdir, backup, dirs_exist_ok=True)
    refused = 0
    for path in self._data_files(3):
      with open(path, "r+b") as f:
        data = bytearray(f.read())
        middle = len(data) // 2
        data[middle:middle + 16] = bytes(255 - x for x in
                                         data[middle:middle + 16])
        f.seek(0)
        f.write(data)
      # OCDBT files may hold superseded copies that restore never reads:
      # then the restored state must be exactly the saved one.
      try:
        restored, _ = self._restore()
        _assert_trees_equal(restored, self.state)
      except checkpoint.CheckpointError as e:
        self.assertIn("corrupt", str(e))
        refused += 1
      shutil.rmtree(self.workdir)
      shutil.copytree(backup, self.workdir)
    self.assertGreater(refused, 0)

  def test_truncated_metadata_is_refused(self):
    self._save()
    path = os.path.join(self.workdir, checkpoint.CHECKPOINT_DIR, "5",
                        "state", "_METADATA")
    with open(path, "r+b") as f:
      f.truncate(10)
    with self.assertRaisesRegex(checkpoint.CheckpointError, "corrupt"):
      self._restore()

  def test_save_killed_midway_keeps_the_previous_checkpoint(self):
    # keep=1: the step-5 checkpoint must outlive every moment of the
    # step-10 save, since the kill may come before step 10 is committed.
    process = subprocess.run(
      [sys.executable, "-c", _KILLED_SAVE, os.path.dirname(__file__),
       self.workdir], stderr=subprocess.PIPE)
    self.assertEqual(process.returncode, -signal.SIGKILL,
                     process.stderr.decode()[-2000:])
    root = os.path.join(self.workdir, checkpoint.CHECKPOINT_DIR)
    self.assertTrue([n for n in os.listdir(root) if n.startswith("10.")],
                    "the kill should leave step 10's temporary directory")
    ckpts = checkpoint.Checkpoints(self.workdir, keep=1)
    self.addCleanup(ckpts.close)
    self.assertEqual(ckpts.latest_step(), 5)
    restored, progress = ckpts.restore(_abstract(self.state, self.mesh),
                                       self.config)
    _assert_trees_equal(restored, self.state)
    self.assertEqual(progress, {"data": {"next_index": 5}})
    # The resumed run saves step 10 again over what the kill left.
    later = self.state.replace(step=self.state.step + 5)
    ckpts.save(10, later, {"data": {"next_index": 10}}, self.config)
    ckpts.wait()
    self.assertEqual(sorted(os.listdir(root)), ["10"])
    restored, _ = ckpts.restore(_abstract(self.state, self.mesh),
                                self.config)
    _assert_trees_equal(restored, later)

  def test_fingerprint_sees_one_changed_value(self):
    params = jax.tree.map(np.array, jax.device_get(self.state.params))
    before = checkpoint.fingerprint(params)
    leaf = jax.tree.leaves(params)[0]
    leaf.flat[0] += 1.0
    self.assertNotEqual(before, checkpoint.fingerprint(params))


if __name__ == "__main__":
  absltest.main()
