"""Bad configs and flags fail at start, with the key in the message."""

import os
import shutil
import subprocess
import sys
import tempfile

from absl.testing import absltest, parameterized

from jaxsc.train import config as config_lib

_CONFIGS = config_lib.CONFIG_DIR
_TINY = os.path.join(_CONFIGS, "tiny.py")
_ALL = ("binary_grid32", "trinary_grid32", "cpu_binary", "cpu_trinary",
        "cpu_fast", "cpu_vessels",
        "dropout", "vae", "realnvp", "tiny")


class LoadConfigTest(parameterized.TestCase):

  @parameterized.parameters(*_ALL)
  def test_every_config_passes_the_schema(self, name):
    path = os.path.join(_CONFIGS, f"{name}.py")
    if not os.path.exists(path):
      self.skipTest(f"{name}.py not written yet")
    config = config_lib._load_module(path).get_config()
    config_lib.check_keys(config, config_lib.default_config())

  def test_override_is_applied_and_locked(self):
    config = config_lib.load_config(_TINY, {"train.num_steps": 7})
    self.assertEqual(config.train.num_steps, 7)
    with self.assertRaises(AttributeError):
      config.train.new_key = 1

  def test_variant_argument(self):
    config = config_lib.load_config(_TINY + ":trinary=true")
    self.assertEqual(config.model.num_classes, 3)
    with self.assertRaisesRegex(ValueError, "unknown config argument"):
      config_lib.load_config(_TINY + ":trinery=true")

  @parameterized.named_parameters(
    ("unknown_key", {"train.batchsize": 8}, "batchsize"),
    ("wrong_type", {"train.batch_size": "eight"}, "batch_size"),
  )
  def test_bad_override(self, overrides, name):
    with self.assertRaisesRegex(config_lib.ConfigError, name):
      config_lib.load_config(_TINY, overrides)

  @parameterized.named_parameters(
    ("batch", "train.batch_size", 0, "batch_size"),
    ("threshold", "eval.threshold", 1.5, "threshold"),
    ("classes", "model.num_classes", 2, "num_classes"),
    ("source", "data.source", "shapenet", "source"),
    ("devices", "num_devices", 0, "num_devices"),
    ("microbatches", "train.microbatches", 3, "microbatches"),
    ("query_kinds", "data.query_kinds", "uniform,shell", "query_kinds"),
    ("protocol", "data.protocol", "novel_shape", "protocol"),
  )
  def test_bad_value(self, key, value, name):
    with self.assertRaisesRegex(config_lib.ConfigError, name):
      config_lib.load_config(_TINY, {key: value})

  def test_missing_dataset_directory(self):
    with self.assertRaisesRegex(config_lib.ConfigError, "does not exist"):
      config_lib.load_config(_TINY, {"data.source": "views",
                                     "data.directory": "/no/such/dataset"})
    with self.assertRaisesRegex(config_lib.ConfigError, "directory is empty"):
      config_lib.load_config(_TINY, {"data.source": "views"})

  def test_unknown_key_in_a_config_file(self):
    config = config_lib.load_config(_TINY)
    config.unlock()
    config.train.lr = 0.1
    with self.assertRaisesRegex(config_lib.ConfigError, "train.lr"):
      config_lib.validate(config)

  def test_wrong_type_in_a_config_file(self):
    config = config_lib.load_config(_TINY)
    config.unlock()
    del config.train["log_every"]
    config.train.log_every = "often"
    with self.assertRaisesRegex(config_lib.ConfigError, "log_every"):
      config_lib.validate(config)

  def test_missing_config_file(self):
    with self.assertRaisesRegex(config_lib.ConfigError, "does not exist"):
      config_lib.load_config("/no/such/config.py")


class CommandLineTest(parameterized.TestCase):
  """The absl launcher rejects bad flags before any training starts."""

  def _train(self, *flags):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run(
      [sys.executable, "-m", "jaxsc.cli.train", *flags],
      capture_output=True, text=True, env=env, timeout=120)

  @parameterized.named_parameters(
    ("unknown_key", "--config.train.batchsize=8", "batchsize"),
    ("wrong_type", "--config.train.batch_size=eight", "batch_size"),
    ("missing_dataset", "--config.data.source=views", "directory"),
  )
  def test_bad_flag(self, flag, name):
    workdir = tempfile.mkdtemp()
    self.addCleanup(shutil.rmtree, workdir)
    result = self._train(f"--config={_TINY}", f"--workdir={workdir}", flag)
    self.assertNotEqual(result.returncode, 0)
    self.assertIn(name, result.stderr)
    self.assertFalse(os.path.exists(os.path.join(workdir, "checkpoints")))

  def test_missing_workdir_flag(self):
    result = self._train(f"--config={_TINY}")
    self.assertNotEqual(result.returncode, 0)
    self.assertIn("workdir", result.stderr)


if __name__ == "__main__":
  absltest.main()
