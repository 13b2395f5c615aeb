"""Checkpoints round-trip; corrupt or foreign ones are refused."""

import glob
import os
import shutil
import tempfile

import jax
import numpy as np
from absl.testing import absltest
from flax import nnx

from jaxsc.models import factory
from jaxsc.train import checkpoint, parallel, state
from jaxsc.train import config as config_lib

_TINY = os.path.join(config_lib.CONFIG_DIR, "tiny.py")


def _setup(config):
  """A TrainState of the config's shapes filled with random numbers.

  Real initialisation would compile an op per parameter shape; a checkpoint
  only needs arrays of the right structure.
  """
  abstract = nnx.eval_shape(
    lambda: factory.make_model(config.model, rngs=nnx.Rngs(0)))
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
    ckpts = checkpoint.Checkpoints(self.workdir, keep=2)
    try:
      return ckpts.restore(_abstract(self.state, self.mesh),
                           config or self.config)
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

  def test_fingerprint_sees_one_changed_value(self):
    params = jax.tree.map(np.array, jax.device_get(self.state.params))
    before = checkpoint.fingerprint(params)
    leaf = jax.tree.leaves(params)[0]
    leaf.flat[0] += 1.0
    self.assertNotEqual(before, checkpoint.fingerprint(params))


if __name__ == "__main__":
  absltest.main()
