"""Tests of `jaxsc.cli.compile_cache`: fresh `jaxsc complete` processes
share compiled programs through the cache; bad, off or unwritable caches
change nothing but speed."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(__file__)))

import completion_helpers  # noqa: E402

from jaxsc.cli import compile_cache  # noqa: E402
from jaxsc.io import clouds  # noqa: E402

# The programs whose compilation the cache saves (grids.py's timings).
# A one-pass method refines both fields together ("both_grids"), the
# gradient rule each apart.
DEVICE_TIMINGS = ("encode", "base_grid", "both_grids", "occupied_grid",
                  "uncertain_grid")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
  """`(model, ply)`: a tiny random model and one mug view."""
  folder = tmp_path_factory.mktemp("inputs")
  model = completion_helpers.write_random_model(
    folder / "tiny.npz", completion_helpers.tiny_config(3),
    metadata={"num_points": 256})
  view = completion_helpers.mug_view()[1]
  ply = folder / "view.ply"
  clouds.write_cloud(ply, view.points_cam)
  return model, ply


def _complete(inputs, out: pathlib.Path, cache: str, *flags: str,
              **env) -> dict:
  """Runs a fresh `jaxsc complete` process with `JAXSC_COMPILATION_CACHE=
  cache` (and the interpreter's `flags`); returns its stderr, result.json
  and labels."""
  model, ply = inputs
  command = [sys.executable, *flags, "-m", "jaxsc.cli.main", "complete",
             str(ply), "-o", str(out), "--model", str(model), "--resolution=16",
             "--formats=ply", "--nopreview", "--quiet"]
  env = dict(os.environ, JAX_PLATFORMS="cpu",
             JAXSC_COMPILATION_CACHE=cache, **env)
  env.pop("JAX_COMPILATION_CACHE_DIR", None)
  done = subprocess.run(command, env=env, capture_output=True, text=True,
                        timeout=1200)
  assert done.returncode == 0, done.stderr
  folder = out / "view"
  with np.load(folder / "labels.npz") as labels:
    return {"stderr": done.stderr,
            "result": json.loads((folder / "result.json").read_text()),
            "labels": labels["labels"].copy(),
            "mesh": (folder / "mesh.ply").read_bytes()}


def _entries(cache: pathlib.Path) -> list[pathlib.Path]:
  return sorted(cache.glob("*-cache"))


def _device_seconds(run: dict) -> float:
  timings = run["result"]["timings_s"]
  return sum(timings.get(name, 0.0) for name in DEVICE_TIMINGS)


def _same_output(run: dict, reference: dict) -> None:
  np.testing.assert_array_equal(run["labels"], reference["labels"])
  assert run["mesh"] == reference["mesh"]
  assert run["result"]["volumes"] == reference["result"]["volumes"]


@pytest.fixture(scope="module")
def runs(inputs, tmp_path_factory):
  """The same view completed without a cache, then twice with one."""
  folder = tmp_path_factory.mktemp("runs")
  cache = folder / "cache"
  home = folder / "home"
  # With the cache off, not even the default folder may appear.
  off = _complete(inputs, folder / "off", "off", HOME=str(home),
                  XDG_CACHE_HOME=str(folder / "xdg"))
  assert not home.exists() and not (folder / "xdg").exists()
  cold = _complete(inputs, folder / "cold", str(cache))
  entries = {path.name: path.stat().st_mtime_ns
             for path in _entries(cache)}
  programs = _programs(cache)
  warm = _complete(inputs, folder / "warm", str(cache))
  imports = _complete(inputs, folder / "imports", str(cache),
                      "-X", "importtime")
  return {"off": off, "cold": cold, "warm": warm, "cache": cache,
          "entries": entries, "programs": programs, "imports": imports}


def _programs(cache: pathlib.Path) -> dict[str, int]:
  """The stored traced programs beside `cache`, with their mtimes."""
  folder = compile_cache.programs_dir(cache)
  return {path.name: path.stat().st_mtime_ns
          for path in sorted(folder.glob("*.jaxexport"))}


def test_second_process_loads_programs_from_the_cache(runs):
  assert len(runs["entries"]) >= 3
  # The warm run compiled nothing new: no entry was added or rewritten.
  assert {path.name: path.stat().st_mtime_ns
          for path in _entries(runs["cache"])} == runs["entries"]
  assert _device_seconds(runs["warm"]) < _device_seconds(runs["cold"])
  assert (runs["warm"]["result"]["timings_s"]["encode"]
          < runs["cold"]["result"]["timings_s"]["encode"])
  _same_output(runs["warm"], runs["cold"])
  _same_output(runs["cold"], runs["off"])
  # The encoder and the fields were stored traced by the first process and
  # read, not traced and written again, by the second.
  assert len(runs["programs"]) >= 2
  assert _programs(runs["cache"]) == runs["programs"]
  for run in ("off", "cold", "warm"):
    assert "warning" not in runs[run]["stderr"]


def _imported(stderr: str) -> set[str]:
  """The modules a `-X importtime` process imported."""
  return {line.rsplit("|", 1)[1].strip() for line in stderr.splitlines()
          if line.startswith("import time:") and line.count("|") == 2}


def test_a_warm_process_never_builds_the_model(runs):
  # Its programs are all stored: it reads the weights from the file and
  # calls them, without importing flax (a third of a second) or building
  # the model (another quarter).
  modules = _imported(runs["imports"]["stderr"])
  assert "jax" in modules and "jaxsc.completion.programs" in modules
  assert not any(m == "flax" or m.startswith("flax.") for m in modules)
  assert "jaxsc.models.factory" not in modules
  _same_output(runs["imports"], runs["cold"])


def test_corrupt_entries_are_compiled_afresh_and_removed(runs, inputs,
                                                         tmp_path):
  # In place, not a copy: on GPU the key holds the folder's path (JAX's
  # autotuning cache lives there), so a copy would only miss.
  cache = runs["cache"]
  entries = _entries(cache)
  for entry in entries:  # a killed write, or a disk that lost the tail
    data = entry.read_bytes()
    entry.write_bytes(data[:len(data) // 2])
  run = _complete(inputs, tmp_path / "out", str(cache))
  _same_output(run, runs["off"])
  # The bad entries were removed and written again, whole.
  assert [path.name for path in _entries(cache)] == [
    path.name for path in entries]
  assert not compile_cache.remove_unreadable(cache)
  lines = [line for line in run["stderr"].splitlines() if line.strip()]
  assert len(lines) == 1 and "compilation cache" in lines[0], lines
  again = _complete(inputs, tmp_path / "again", str(cache))
  assert not again["stderr"].strip()
  _same_output(again, runs["off"])


def test_cache_dir_from_the_environment(tmp_path):
  home = pathlib.Path.home()
  assert compile_cache.cache_dir({}) == home / ".cache/jaxsc/jax"
  assert compile_cache.cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == (
    tmp_path / "jaxsc/jax")
  # The XDG spec ignores a relative path.
  assert compile_cache.cache_dir({"XDG_CACHE_HOME": "rel"}) == (
    home / ".cache/jaxsc/jax")
  assert compile_cache.cache_dir({"JAXSC_COMPILATION_CACHE": str(tmp_path),
                                  "XDG_CACHE_HOME": "/x"}) == tmp_path
  for off in ("off", "OFF", "0", " ", "false"):
    assert compile_cache.cache_dir({"JAXSC_COMPILATION_CACHE": off}) is None


def test_enable_leaves_jax_alone_when_off_unwritable_or_jax_configured(
    tmp_path, capsys):
  import jax

  before = jax.config.jax_compilation_cache_dir
  assert compile_cache.enable({"JAXSC_COMPILATION_CACHE": "off"}) is None
  assert compile_cache.enable({"JAX_COMPILATION_CACHE_DIR": "/j"}) is None
  assert not capsys.readouterr().err
  blocker = tmp_path / "file"
  blocker.write_text("")  # a file where a folder should be: even root fails
  assert compile_cache.enable(
    {"JAXSC_COMPILATION_CACHE": str(blocker / "cache")}) is None
  err = capsys.readouterr().err.splitlines()
  assert len(err) == 1 and "not writable" in err[0], err
  assert jax.config.jax_compilation_cache_dir == before


def test_enable_stores_programs_beside_the_cache_unless_told_not_to(
    tmp_path, monkeypatch):
  import warnings

  import jax

  from jaxsc.completion import programs

  names = ("jax_compilation_cache_dir",
           "jax_persistent_cache_min_compile_time_secs",
           "jax_persistent_cache_min_entry_size_bytes")
  before = {name: getattr(jax.config, name) for name in names}
  monkeypatch.setattr(warnings, "showwarning", warnings.showwarning)
  cache = tmp_path / "cache"
  try:
    assert compile_cache.enable({"JAXSC_COMPILATION_CACHE": str(cache)})
    assert programs.current().folder == tmp_path / "cache-programs"
    programs.enable(None)
    assert compile_cache.enable({"JAXSC_COMPILATION_CACHE": str(cache),
                                 compile_cache.PROGRAMS_ENV: "off"})
    assert programs.current() is None
  finally:
    programs.enable(None)
    for name, value in before.items():
      jax.config.update(name, value)
