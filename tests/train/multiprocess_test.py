"""`jaxsc train` over two processes (jax.distributed on localhost, one CPU
device each, each reading only its half of every batch) gives the
parameters of one process with the same global batch."""

import sys

import completion_helpers
import numpy as np


def _command(workdir, dataset, *extra):
  return [sys.executable, "-m", "jaxsc.cli.main", "train", "--config=tiny",
          f"--workdir={workdir}", "--config.data.source=views",
          f"--config.data.directory={dataset}", "--config.train.num_steps=3",
          "--config.train.batch_size=4", "--config.train.checkpoint_every=3",
          "--config.train.log_every=1", "--config.eval.every=0",
          "--config.data.num_points=256", "--config.data.num_queries=256",
          "--quiet", *extra]


def test_two_processes_train_as_one(tmp_path, small_dataset):
  job = ["--num_processes=2", "--coordinator_address=localhost:{port}"]
  runs = completion_helpers.run_processes(
    [_command(tmp_path / "two", small_dataset, *job, f"--process_id={k}")
     for k in range(2)] + [_command(tmp_path / "one", small_dataset)])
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
