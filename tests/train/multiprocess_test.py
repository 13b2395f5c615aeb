"""`jaxsc train` over two processes (jax.distributed on localhost, one CPU
device each, each reading only its half of every batch) gives the
parameters of one process with the same global batch."""

import sys

import completion_helpers
import jax
import numpy as np

from jaxsc.train import config as config_lib
from jaxsc.train import loop

_OVERRIDES = {"data.source": "views", "train.num_steps": 3,
              "train.batch_size": 4, "train.checkpoint_every": 3,
              "train.log_every": 1, "eval.every": 0, "data.num_points": 256,
              "data.num_queries": 256}


def _command(workdir, dataset, *extra):
  flags = [f"--config.{key}={value}" for key, value in _OVERRIDES.items()]
  return [sys.executable, "-m", "jaxsc.cli.main", "train", "--config=tiny",
          f"--workdir={workdir}", f"--config.data.directory={dataset}",
          *flags, "--quiet", *extra]


def _train_here(workdir, dataset):
  """The one-process reference, in this process on one device: a third
  process beside the job's two would share the two cores with them."""
  config = config_lib.load_config("tiny", {
    **_OVERRIDES, "data.directory": str(dataset), "num_devices": 1})
  jax.config.update("jax_disable_most_optimizations", True)
  try:
    loop.train_and_evaluate(config, str(workdir))
  finally:
    jax.config.update("jax_disable_most_optimizations", False)


def test_two_processes_train_as_one(tmp_path, small_dataset):
  job = ["--num_processes=2", "--coordinator_address=localhost:{port}"]
  procs = completion_helpers.start_processes(
    [_command(tmp_path / "two", small_dataset, *job, f"--process_id={k}")
     for k in range(2)])
  _train_here(tmp_path / "one", small_dataset)
  runs = completion_helpers.wait_processes(procs)
  for run in runs:
    assert run.returncode == 0, run.stderr[-3000:]
  with np.load(tmp_path / "one" / "model_last.npz") as want, \
      np.load(tmp_path / "two" / "model_last.npz") as got:
    assert sorted(want.files) == sorted(got.files)
    for key in want.files:
      if want[key].dtype.kind == "f":
        # Three Adam steps from the same start: the all-reduce only
        # reorders the gradient's sums, and Adam turns float noise of a
        # near-zero gradient into a fraction of the rate (2e-3, tiny.py);
        # half a batch per process instead of all of it moves weights by
        # about the rate per step.
        np.testing.assert_allclose(got[key], want[key], rtol=0,
                                   atol=1e-4, err_msg=key)
      else:
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
