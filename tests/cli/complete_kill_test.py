"""`jaxsc complete` on a folder: killed at a random point and rerun with
--skip_existing, every result folder is whole and the rest gets done."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from jaxsc.completion import model as model_lib
from jaxsc.io import clouds

_FILES = ("mesh.ply", "uncertain.ply", "scene.glb", "labels.npz",
          "uncertain_points.ply", "result.json")


def _inputs(folder, count):
  rng = np.random.default_rng(0)
  folder.mkdir()
  for i in range(count):
    cloud = rng.normal(size=(400, 3)) * [0.03, 0.03, 0.04] + [0, 0, 0.6]
    clouds.write_cloud(folder / f"view_{i}.ply", cloud)


def _command(inputs, out, model):
  return [sys.executable, "-m", "jaxsc.cli.main", "complete", str(inputs),
          "-o", str(out), "--model", str(model), "--resolution=32",
          "--batch_size=1", "--nopreview", "--skip_existing", "--quiet"]


def _whole(out):
  """Names of result folders; asserts each one holds every file."""
  names = []
  for folder in out.iterdir():
    if folder.name.startswith(".") or folder.name == "summary.json":
      continue
    assert sorted(p.name for p in folder.iterdir()) == sorted(_FILES), folder
    names.append(folder.name)
  return sorted(names)


@pytest.mark.parametrize("kill_after", [2])
def test_killed_and_rerun_finishes_every_view(tmp_path, trinary_model_path,
                                              kill_after):
  inputs, out = tmp_path / "in", tmp_path / "out"
  _inputs(inputs, 6)
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  proc = subprocess.Popen(_command(inputs, out, trinary_model_path),
                          env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
  deadline = time.time() + 240
  while time.time() < deadline and proc.poll() is None:
    if out.is_dir() and len(_whole(out)) >= kill_after:
      break
    time.sleep(0.05)
  proc.send_signal(signal.SIGKILL)
  proc.wait()
  first = _whole(out)
  assert len(first) >= kill_after
  stamps = {n: (out / n / "result.json").stat().st_mtime_ns for n in first}
  done = subprocess.run(_command(inputs, out, trinary_model_path), env=env,
                        capture_output=True, text=True, timeout=300)
  assert done.returncode == 0, done.stderr
  assert _whole(out) == [f"view_{i}" for i in range(6)]
  # Views finished before the kill were skipped, not redone.
  assert {n: (out / n / "result.json").stat().st_mtime_ns
          for n in first} == stamps
  assert not [p for p in out.iterdir() if p.name.endswith(".tmpdir")]
  summary = json.loads((out / "summary.json").read_text())
  assert (summary["skipped"], summary["done"]) == (len(first),
                                                   6 - len(first))


def test_iter_complete_reads_one_batch_ahead_of_its_results(trinary_model_path):
  model = model_lib.load_model(trinary_model_path)
  rng = np.random.default_rng(1)
  pulled = []

  def views():
    for i in range(7):
      pulled.append(i)
      yield {"points": rng.normal(size=(300, 3)) * 0.03 + [0, 0, 0.6]}

  seen = []
  for index, result in model.iter_complete(views(), batch_size=2,
                                           resolution=32):
    seen.append(index)
    # A batch's results come out while the next batch is computed (the
    # two-stage pipeline); the inputs are read no further than that one.
    assert len(pulled) <= 2 * (-(-len(seen) // 2) + 1)
    assert result.labels.shape == (32, 32, 32)
  assert sorted(seen) == list(range(7))


def test_second_run_on_one_output_folder_is_refused(tmp_path,
                                                    trinary_model_path):
  from jaxsc import atomic

  inputs, out = tmp_path / "in", tmp_path / "out"
  _inputs(inputs, 1)
  out.mkdir()
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  # flock belongs to an open file: this process holding the lock stands
  # for another run writing the folder.
  with atomic.exclusive(out):
    refused = subprocess.run(_command(inputs, out, trinary_model_path),
                             env=env, capture_output=True, text=True,
                             timeout=300)
  assert refused.returncode == 1
  assert "another `jaxsc complete` run is writing this folder" in (
    refused.stderr)
  assert [p.name for p in out.iterdir()] == [atomic.LOCK_FILE]
