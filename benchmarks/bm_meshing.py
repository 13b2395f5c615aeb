"""Benchmarks of field evaluation on grids and of marching cubes.

  python benchmarks/bm_meshing.py [--json FILE]

Records the steady-state time of a dense 128^3 evaluation and of the
multiresolution one (32^3 -> 128^3), compile time apart, the fraction of
grid points the latter evaluates, marching cubes on the 128^3 grid, and the
peak RSS growth of a dense 256^3 evaluation, measured in a fresh child
process with `resource.getrusage`.

The field is a parameter: `run(make_field=...)` takes a module-level
zero-argument factory returning a jitted `(c, 3) -> (c,)` logit function;
the child process imports the same factory by its module and name. The
default is an analytic sphere, to be swapped for a trained model.
"""

from __future__ import annotations

import importlib
import json
import os
import resource
import subprocess
import sys

sys.path.insert(0, os.path.dirname(__file__))

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxsc.meshing import grid, marching, multiresolution  # noqa: E402

_PEAK_FLAG = "--peak-rss-child"


def make_analytic_field():
  """A jitted sphere of radius 0.75: logits `20 (0.75 - |p|)`, `(c,)`."""
  return jax.jit(lambda p: 20.0 * (0.75 - jnp.linalg.norm(p, axis=-1)))


def measure_peak_rss_mib(make_field, resolution: int, chunk_size: int
                         ) -> float:
  """Peak RSS growth of one dense evaluation, after a compiling warm-up."""
  fn = make_field()
  grid.evaluate_grid(fn, resolution=4, chunk_size=chunk_size)
  before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
  grid.evaluate_grid(fn, resolution=resolution, chunk_size=chunk_size)
  after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
  return (after - before) / 1024.0  # ru_maxrss is in KiB on Linux


def _factory_name(make_field) -> str:
  qualname = make_field.__qualname__
  if "<" in qualname:
    raise ValueError(f"make_field must be a module-level function, got "
                     f"{qualname}")
  return f"{make_field.__module__}:{qualname}"


# A process inherits its parent's peak RSS through fork and exec, so a child
# of this (large) process would report our peak; a small launcher in
# between gives the measuring process a fresh, small starting peak.
_LAUNCHER = "import subprocess, sys; sys.exit(subprocess.call(sys.argv[1:]))"


def _peak_in_child(make_field, resolution: int, chunk_size: int) -> float:
  """Runs `measure_peak_rss_mib` in a fresh interpreter; returns MiB."""
  out = subprocess.run(
    [sys.executable, "-c", _LAUNCHER, sys.executable,
     os.path.abspath(__file__), _PEAK_FLAG, _factory_name(make_field),
     str(resolution), str(chunk_size)],
    check=True, capture_output=True, text=True)
  return float(json.loads(out.stdout.strip().splitlines()[-1])["peak_mib"])


def _child_main(name: str, resolution: str, chunk_size: str) -> None:
  module, qualname = name.split(":")
  # This file runs as __main__ in the child: its factories are local.
  owner = (sys.modules[__name__] if module in ("__main__", "bm_meshing")
           else importlib.import_module(module))
  peak = measure_peak_rss_mib(getattr(owner, qualname), int(resolution),
                              int(chunk_size))
  print(json.dumps({"peak_mib": peak}))


def run(make_field=make_analytic_field, *, resolution: int = 128,
        base_resolution: int = 32, peak_resolution: int = 256,
        chunk_size: int = 65536) -> list[dict]:
  """Times dense and multiresolution evaluation and marching cubes."""
  fn = make_field()
  config = {"resolution": resolution, "chunk_size": chunk_size,
            "field": make_field.__name__}
  chunk = np.zeros((chunk_size, 3), np.float32)
  compile_s = common.time_first_call(lambda: fn(chunk).block_until_ready())
  dense_s, _ = common.time_call(
    lambda: grid.evaluate_grid(fn, resolution=resolution,
                               chunk_size=chunk_size), iters=3)
  multi = multiresolution.evaluate_multires(
    fn, 0.0, resolution=resolution, base_resolution=base_resolution,
    chunk_size=chunk_size)
  multi_s, _ = common.time_call(
    lambda: multiresolution.evaluate_multires(
      fn, 0.0, resolution=resolution, base_resolution=base_resolution,
      chunk_size=chunk_size), iters=3)
  marching_s, _ = common.time_call(
    lambda: marching.extract_mesh(multi.values, 0.0), iters=3)
  peak = _peak_in_child(make_field, peak_resolution, chunk_size)
  multi_config = {**config, "base_resolution": base_resolution}
  return [
    common.record("query_chunk_compile_s", compile_s, "s", True, config),
    common.record(f"dense{resolution}_analytic_s", dense_s, "s", True,
                  config),
    common.record(f"multires{resolution}_analytic_s", multi_s, "s", True,
                  multi_config),
    common.record(f"multires{resolution}_points_fraction",
                  multi.num_evaluated / resolution**3, "fraction", True,
                  multi_config),
    common.record(f"marching{resolution}_s", marching_s, "s", True, config),
    common.record(f"dense{peak_resolution}_peak_mib", peak, "MiB", True,
                  {**config, "resolution": peak_resolution}),
  ]


if __name__ == "__main__":
  if len(sys.argv) == 5 and sys.argv[1] == _PEAK_FLAG:
    _child_main(*sys.argv[2:])
  else:
    common.main(run)
