"""`jaxsc complete --watch`: from a file's arrival to its result.json.

`watch_latency_s`: the median, over `--drops` views dropped one at a time
into the watched folder after `--warmup` views (which compile), of the
seconds from a PLY's rename into the folder to its OUT/<name>/result.json
appearing. The watch runs as `jaxsc complete --watch` in its own process
with default settings (128^3 multiresolution, preview, ply + glb, the
default --watch_interval) and `bm_meshing.bench_model`'s model (the
committed trinary one by default); each view is a noisy mug view, handle
hidden. The config holds every latency and the load average, which a
shared machine inflates.

  python benchmarks/bm_watch.py --json watch.json          # the figure
  python benchmarks/bm_watch.py --drops 2 --warmup 1       # a smoke test
"""

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

import bm_meshing  # noqa: E402
import bm_process  # noqa: E402
import common  # noqa: E402

DROPS = 10
WARMUP = 2
# A view that takes longer than this (compilation included) means the
# watch is stuck.
_TIMEOUT_S = 600.0


def _drop(source: str, folder: str, name: str) -> float:
  """Moves a copy of `source` into `folder` as `name` whole (a rename, as
  a careful writer does); returns the arrival time."""
  hidden = os.path.join(folder, f".{name}.part")
  with open(source, "rb") as f_in, open(hidden, "wb") as f_out:
    f_out.write(f_in.read())
  arrival = time.perf_counter()
  os.rename(hidden, os.path.join(folder, name))
  return arrival


def _wait(path: str, process: subprocess.Popen) -> float:
  """The time `path` appears; fails if the watch ends or stalls."""
  deadline = time.perf_counter() + _TIMEOUT_S
  while not os.path.exists(path):
    if process.poll() is not None:
      raise RuntimeError(f"the watch ended (status {process.returncode})")
    if time.perf_counter() > deadline:
      raise RuntimeError(f"no {path} after {_TIMEOUT_S:.0f} s")
    time.sleep(0.002)
  return time.perf_counter()


def run(drops: int = DROPS, warmup: int = WARMUP) -> list[dict]:
  with tempfile.TemporaryDirectory() as folder:
    model, weights = bm_meshing.bench_model(folder)
    source = os.path.join(folder, "view.ply")
    bm_process._view_ply(source)
    watched, out = os.path.join(folder, "in"), os.path.join(folder, "out")
    os.mkdir(watched)
    command = [sys.executable, "-m", "jaxsc.cli.main", "complete",
               "--watch", watched, "-o", out, "--model", str(model.path),
               "--quiet"]
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               JAXSC_COMPILATION_CACHE="off")
    process = subprocess.Popen(command, env=env)
    latencies = []
    try:
      for i in range(warmup + drops):
        name = f"view_{i:03d}"
        arrival = _drop(source, watched, f"{name}.ply")
        seconds = _wait(os.path.join(out, name, "result.json"),
                        process) - arrival
        if i == 0:
          first = seconds
        if i >= warmup:
          latencies.append(seconds)
      process.send_signal(signal.SIGINT)
      status = process.wait(timeout=60)
    finally:
      if process.poll() is None:
        process.kill()
        process.wait()
    if status != 0:
      raise RuntimeError(f"the watch exited {status} on SIGINT")
  config = {"model": weights, "method": model.default_method,
            "resolution": 128, "multires": True,
            "outputs": "mesh, uncertain, scene, labels, uncertain points, "
                       "preview, json",
            "warmup": warmup, "drops": drops,
            "latencies_s": [round(s, 3) for s in latencies],
            "first_s": round(first, 2),  # compilation included
            # The machine may be shared: its load explains slow runs.
            "load_average_1min": os.getloadavg()[0]}
  return [common.record("watch_latency_s", statistics.median(latencies),
                        "s", True, config)]


def _parse_flags() -> dict:
  """This module's own flags; leaves the rest (--json) to `common.main`."""
  parser = argparse.ArgumentParser(add_help=False)
  parser.add_argument("--drops", type=int, default=DROPS)
  parser.add_argument("--warmup", type=int, default=WARMUP)
  args, rest = parser.parse_known_args()
  if args.drops < 1 or args.warmup < 1:
    parser.error("--drops and --warmup must be at least 1")
  sys.argv = sys.argv[:1] + rest
  return dict(drops=args.drops, warmup=args.warmup)


if __name__ == "__main__":
  flags = _parse_flags()
  common.main(lambda: run(**flags))
