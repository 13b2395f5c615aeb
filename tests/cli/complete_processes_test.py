"""`jaxsc complete` shared by two processes (jax.distributed on localhost):
the same result folders and summary as one process."""

import json
import sys

import completion_helpers
import numpy as np

from jaxsc.cli import complete
from jaxsc.io import clouds


def _command(out, model, *extra):
  return [sys.executable, "-m", "jaxsc.cli.main", "complete", *extra,
          "-o", str(out), "--model", str(model), "--resolution=32",
          "--batch_size=2", "--nopreview", "--formats=ply", "--quiet"]


def test_two_processes_write_what_one_process_writes(tmp_path,
                                                     trinary_model_path):
  rng = np.random.default_rng(3)
  inputs = tmp_path / "in"
  inputs.mkdir()
  for i in range(5):
    cloud = rng.normal(size=(400, 3)) * [0.03, 0.03, 0.04] + [0, 0, 0.6]
    clouds.write_cloud(inputs / f"view_{i}.ply", cloud)
  (inputs / "broken.ply").write_text("not a ply")
  # The inputs listed in a manifest, relative to it.
  manifest = tmp_path / "list.txt"
  manifest.write_text("# the views\n" + "".join(
    f"in/{name}\n" for name in sorted(p.name for p in inputs.iterdir())))
  one, two = tmp_path / "one", tmp_path / "two"
  job = ["--manifest", str(manifest), "--num_processes=2",
         "--coordinator_address=localhost:{port}"]
  runs = completion_helpers.run_processes([
    _command(two, trinary_model_path, *job, f"--process_id={k}")
    for k in range(2)] + [_command(one, trinary_model_path, str(inputs))])
  for run in runs:
    # 1: the broken input failed, in every process's view of the job.
    assert run.returncode == 1, run.stderr
  summaries = [json.loads((out / complete.SUMMARY).read_text())
               for out in (one, two)]
  assert summaries[1].pop("processes") == 2
  assert summaries[0].pop("processes") == 1
  assert summaries[0] == summaries[1]
  assert (summaries[0]["done"], summaries[0]["failed"]) == (5, 1)
  for i in range(5):
    with np.load(one / f"view_{i}" / "labels.npz") as want, \
        np.load(two / f"view_{i}" / "labels.npz") as got:
      assert sorted(want.files) == sorted(got.files)
      for key in want.files:
        np.testing.assert_array_equal(want[key], got[key])
  # Each process wrote its share; the parts are merged and gone.
  assert not list(two.glob(".summary.*"))
  assert sorted(p.name for p in two.iterdir() if not p.name.startswith(
    ".")) == sorted(p.name for p in one.iterdir() if not p.name.startswith(
      "."))


def test_a_job_without_its_coordinator_is_a_usage_error(tmp_path,
                                                        trinary_model_path):
  (tmp_path / "v.ply").write_text("")
  code = completion_helpers.run_command(
    complete.run, "jaxsc complete", tmp_path / "v.ply", "-o",
    tmp_path / "o", "--model", trinary_model_path, "--num_processes=2")
  assert code == 2
  code = completion_helpers.run_command(
    complete.run, "jaxsc complete", "--watch", tmp_path, "-o",
    tmp_path / "o", "--model", trinary_model_path, "--num_processes=2",
    "--coordinator_address=localhost:1")
  assert code == 2
