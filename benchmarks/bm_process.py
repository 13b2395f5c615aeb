"""A fresh `jaxsc complete` process on one view, end to end.

`complete_process_s`: a new process with an empty compilation cache:
imports, model load, compilation, completion of one PLY (128^3
multiresolution) and every output file, as a first run on a machine.
`complete_process_warm_s`: the same again, a second process finding the
programs in the cache (`jaxsc.cli.compile_cache`), traced and compiled, as
every later run: it reads the weights and calls the stored programs
without building the model (the store's model layout).
`complete_process_warm_built_s`: the same with the layout removed before
each process, which then builds the model and imports flax, as before the
layouts (and writes the layout again). `complete_process_warm_traced_s`: a
warm process with the compilation cache only (`JAXSC_STORED_PROGRAMS=off`:
every program traced again, as before the stored programs), after a cold
one of its own. Each the median of 3 processes, the three kinds in turns;
`stored_programs_speedup` and `model_layout_speedup` the ratios of the
traced and the built medians to the warm one.

Each record's config holds the process's CPU seconds (user + system) beside
the wall time, which a loaded machine inflates, and the cache's size. The
model is `bm_meshing.bench_model`'s (the committed trinary one by default).
"""

import os
import pathlib
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

import bm_meshing  # noqa: E402
import common  # noqa: E402
import completion_helpers  # noqa: E402

from jaxsc.cli import compile_cache  # noqa: E402
from jaxsc.completion import programs as completion_programs  # noqa: E402
from jaxsc.data import augment  # noqa: E402
from jaxsc.io import clouds  # noqa: E402


def _view_ply(path: str) -> None:
  """One noisy mug view, handle hidden, as a camera-frame PLY."""
  _, view = completion_helpers.mug_view(np.pi / 2)
  points = augment.augment(view.points_cam, view.normals_cam,
                           np.random.default_rng(0))
  clouds.write_cloud(path, points)


def _cpu_seconds() -> float:
  usage = resource.getrusage(resource.RUSAGE_CHILDREN)
  return usage.ru_utime + usage.ru_stime


def _process(model, ply: str, out: str, cache: str,
             programs: bool = True, layout: bool = True
             ) -> tuple[float, float]:
  """`(wall, cpu)` seconds of one `jaxsc complete` process (`layout`:
  False removes the stored model layouts first)."""
  if not layout:
    for path in compile_cache.programs_dir(pathlib.Path(cache)).glob(
        "*" + completion_programs.LAYOUT_SUFFIX):
      path.unlink()
  command = [sys.executable, "-m", "jaxsc.cli.main", "complete", ply, "-o",
             out, "--model", str(model.path), "--quiet"]
  env = dict(os.environ, JAX_PLATFORMS="cpu", JAXSC_COMPILATION_CACHE=cache,
             JAXSC_STORED_PROGRAMS="on" if programs else "off")
  cpu = _cpu_seconds()
  start = time.perf_counter()
  subprocess.run(command, check=True, env=env)
  return time.perf_counter() - start, _cpu_seconds() - cpu


WARM_TURNS = 3


def _size(folder: str) -> tuple[int, int]:
  """`(entries, bytes)` of a compilation cache folder."""
  names = [n for n in os.listdir(folder) if n.endswith("-cache")]
  return len(names), sum(os.path.getsize(os.path.join(folder, n))
                         for n in names)


def run() -> list[dict]:
  with tempfile.TemporaryDirectory() as folder:
    model, weights = bm_meshing.bench_model(folder)
    ply, cache = os.path.join(folder, "view.ply"), os.path.join(folder, "jax")
    _view_ply(ply)
    config = {"resolution": 128, "multires": True, "model": weights,
              "method": model.default_method, "views": 1,
              "outputs": "mesh, uncertain, scene, labels, uncertain points, "
                         "preview, json"}
    cold, cold_cpu = _process(model, ply, os.path.join(folder, "a"), cache)
    entries, size = _size(cache)
    # Plain jit programs lower to other modules than the stored ones: a
    # cache of their own, filled by a cold process first.
    plain = os.path.join(folder, "jax_plain")
    _process(model, ply, os.path.join(folder, "c"), plain, programs=False)
    # The warm processes in turns, the median of each (one process is
    # seconds of wall time that the shared machine's drift moves).
    kinds = {"warm": (cache, True, True), "built": (cache, True, False),
             "traced": (plain, False, True)}
    runs = {kind: [] for kind in kinds}
    for turn in range(WARM_TURNS):
      for kind, (where, programs, layout) in kinds.items():
        runs[kind].append(_process(
          model, ply, os.path.join(folder, f"w{turn}{kind}"), where,
          programs=programs, layout=layout))
    (warm, warm_cpu), (built, built_cpu), (traced, traced_cpu) = (
      tuple(np.median(np.array(runs[kind]), axis=0)) for kind in kinds)
  return [
    common.record("complete_process_s", cold, "s", True,
                  dict(config, cache="empty", cpu_s=round(cold_cpu, 2))),
    common.record("complete_process_warm_s", warm, "s", True,
                  dict(config, cache=f"warm: {entries} entries, "
                       f"{size / 2**20:.1f} MiB", cpu_s=round(warm_cpu, 2),
                       turns=WARM_TURNS)),
    common.record("complete_process_warm_built_s", built, "s", True,
                  dict(config, cache="warm, model layout removed",
                       cpu_s=round(built_cpu, 2), turns=WARM_TURNS)),
    common.record("complete_process_warm_traced_s", traced, "s", True,
                  dict(config, cache="warm, stored programs off",
                       cpu_s=round(traced_cpu, 2), turns=WARM_TURNS)),
    common.record("stored_programs_speedup", traced / warm, "x", False,
                  config),
    common.record("model_layout_speedup", built / warm, "x", False, config),
  ]


if __name__ == "__main__":
  common.main(run)
