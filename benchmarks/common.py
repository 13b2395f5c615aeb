"""Shared pieces of every benchmark: timing, records, the table and JSON.

A record is `{"name", "value", "unit", "lower_is_better", "config",
"device", "versions"}`. Each `bm_<op>.py` defines `run() -> list[dict]` and
calls `main(run)` when executed directly; `run_all.py` gathers them.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable

_PACKAGES = ("jax", "jaxlib", "flax", "numpy", "trimesh", "embreex",
             "manifold3d", "scikit-image", "grain", "optax")


def versions() -> dict[str, str]:
  """Versions of Python and the packages a benchmark's speed depends on."""
  out = {"python": platform.python_version()}
  for name in _PACKAGES:
    try:
      out[name] = importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
      pass
  out["jaxsc"] = importlib.metadata.version("jaxsc")
  return out


def device() -> str:
  """The JAX default device and the CPU count, e.g. 'cpu (2 cores)'."""
  try:
    import jax
    kind = jax.devices()[0].device_kind
  except Exception:  # noqa: BLE001 - jax may be absent for numpy benchmarks
    kind = "cpu"
  return f"{kind} ({os.cpu_count()} cores, {platform.machine()})"


def record(name: str, value: float, unit: str, lower_is_better: bool,
           config: dict | None = None) -> dict:
  """One benchmark record of the run_all convention."""
  return {"name": name, "value": float(value), "unit": unit,
          "lower_is_better": bool(lower_is_better), "config": config or {},
          "device": device(), "versions": versions()}


def time_call(fn: Callable[[], object], *, warmup: int = 1, iters: int = 5,
              min_time: float = 0.0) -> tuple[float, list[float]]:
  """Median wall time of `fn()` in seconds, after `warmup` untimed calls.

  `fn` must block until its result is ready (call `block_until_ready`).
  Runs at least `iters` calls and until `min_time` seconds have passed.
  """
  for _ in range(warmup):
    fn()
  times = []
  start = time.perf_counter()
  while len(times) < iters or time.perf_counter() - start < min_time:
    t0 = time.perf_counter()
    fn()
    times.append(time.perf_counter() - t0)
  return statistics.median(times), times


def time_interleaved(fns: dict[str, Callable[[], object]], *,
                     warmup: int = 1, iters: int = 10) -> dict[str, float]:
  """Median wall time of each `fn()`, the calls taken in turns.

  For A/B comparisons on a shared machine: a slow spell hits every
  candidate alike instead of one of them.
  """
  for _ in range(warmup):
    for fn in fns.values():
      fn()
  times = {name: [] for name in fns}
  for _ in range(iters):
    for name, fn in fns.items():
      t0 = time.perf_counter()
      fn()
      times[name].append(time.perf_counter() - t0)
  return {name: statistics.median(t) for name, t in times.items()}


def time_first_call(fn: Callable[[], object]) -> float:
  """Wall time of one call, meant for the first (compiling) call."""
  t0 = time.perf_counter()
  fn()
  return time.perf_counter() - t0


def print_table(records: list[dict], file=sys.stdout) -> None:
  """Prints records as an aligned table."""
  width = max([len(r["name"]) for r in records] + [4])
  print(f"{'name':<{width}}  {'value':>14}  unit", file=file)
  for r in records:
    print(f"{r['name']:<{width}}  {r['value']:>14.6g}  {r['unit']}",
          file=file)


def write_json(records: list[dict], path: str) -> None:
  """Writes records atomically (temporary name, then rename)."""
  tmp = f"{path}.tmp"
  with open(tmp, "w") as f:
    json.dump(records, f, indent=1)
  os.replace(tmp, path)


def main(run: Callable[[], list[dict]]) -> None:
  """Command line of one benchmark module: prints a table, optional JSON."""
  parser = argparse.ArgumentParser()
  parser.add_argument("--json", default=None, help="write records here")
  args = parser.parse_args()
  records = run()
  print_table(records)
  if args.json:
    write_json(records, args.json)
