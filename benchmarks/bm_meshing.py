"""Benchmarks of field evaluation on grids and of marching cubes.

  python benchmarks/bm_meshing.py [--json FILE] [--model PATH]
      [--resolution 128] [--batch_sizes 1,4,16] [--noanalytic]

Analytic records: the steady-state time of a dense 128^3 evaluation and of
the multiresolution one (32^3 -> 128^3), compile time apart, the fraction of
grid points the latter evaluates, marching cubes on the 128^3 grid, and the
peak RSS growth of a dense 256^3 evaluation, measured in a fresh child
process with `resource.getrusage`. Their field is a parameter:
`run(make_field=...)` takes a module-level zero-argument factory returning a
jitted `(c, 3) -> (c,)` logit function; the child process imports the same
factory by its module and name.

Model records, end to end for net-frame clouds of a procedural mug (as
`jaxsc evaluate` and `Model.complete` after preprocessing run them): encode,
the rule's reference statistic, both fields on the grid, marching cubes and
the component filter, uncertain region included (`Model.region_grids`,
`completion.region_meshes`). `dense128_s` and `multires128_s` complete one
shape;
`complete_shapes_per_s_b{1,4,16}` are shapes per second through the batched
path (multiresolution). The model is `--model`, else `$JAXSC_BENCH_MODEL`
(a file, or "paper"), else the committed trinary model, else (or for
"paper") the paper's grid32 trinary architecture with random weights (speed
hardly depends on the weights); each record's config names the one used.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import os
import resource
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxsc.meshing import grid, marching, multiresolution  # noqa: E402

_PEAK_FLAG = "--peak-rss-child"
MODEL_ENV = "JAXSC_BENCH_MODEL"
BATCH_SIZES = (1, 4, 16)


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
        chunk_size: int = 65536, analytic: bool = True,
        model: str | None = None, model_resolution: int = 128,
        batch_sizes=BATCH_SIZES) -> list[dict]:
  """The analytic records, then the model records (module docstring)."""
  records = []
  if analytic:
    records += run_analytic(make_field, resolution=resolution,
                            base_resolution=base_resolution,
                            peak_resolution=peak_resolution,
                            chunk_size=chunk_size)
  if batch_sizes:
    records += run_model(model, resolution=model_resolution,
                         batch_sizes=batch_sizes)
  return records


def run_analytic(make_field=make_analytic_field, *, resolution: int = 128,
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


def bench_model(folder: str, path: str | None = None):
  """The model to time and how the records name it (module docstring).

  `path` (else `$JAXSC_BENCH_MODEL`) is a model file, or "paper" for the
  paper's grid32 trinary architecture with random weights, the model
  PyTorch's figures are for.
  """
  from jaxsc import completion
  from jaxsc.completion import model as model_lib

  path = path or os.environ.get(MODEL_ENV)
  if path and path != "paper":
    return completion.load_model(path), f"{path} ({MODEL_ENV} or --model)"
  if path != "paper" and (model_lib.ASSET_DIR / "trinary.npz").is_file():
    return completion.load_model("trinary"), "committed trinary"
  import completion_helpers

  target = os.path.join(folder, "paper_trinary.npz")
  config = dict(arch="conv_onet_grid", num_classes=3, padding=1.5,
                grid_resolution=32, decoder="mugs")
  completion_helpers.write_random_model(target, config,
                                        metadata={"num_points": 3000})
  return (completion.load_model(target),
          "conv_onet_grid trinary, paper sizes, random weights")


def net_clouds(model, count: int):
  """`count` noisy views of a mug in the net frame, as the evaluation has.

  Algorithm 1's noise, the gravity-aligned frame, resampling to the
  model's input size and the input-bbox normalisation, one azimuth each.
  """
  import completion_helpers

  from jaxsc.data import augment
  from jaxsc.geometry import cameras, frames
  from jaxsc.types import PointCloud

  rng = np.random.default_rng(0)
  points, masks = [], []
  for azimuth in np.linspace(np.pi / 2, 3 * np.pi / 2, count):
    _, view = completion_helpers.mug_view(float(azimuth))
    noisy = augment.augment(view.points_cam, view.normals_cam, rng)
    gravity = cameras.apply_transform(
      frames.camera_to_gravity_from_extrinsic(view.camera_to_world), noisy)
    cloud, mask = frames.resample(gravity, model.num_points, rng)
    center, scale = frames.net_normalisation(cloud, mask)
    points.append(frames.to_net(cloud, center, scale).astype(np.float32))
    masks.append(mask)
  return PointCloud(points=np.stack(points), mask=np.stack(masks))


def complete_shapes(model, cloud, settings) -> list:
  """Both meshes of every cloud of a batch, through the batched path."""
  from jaxsc import completion

  grids = model.region_grids(cloud, settings)
  return [completion.region_meshes(grids.occupied[i], grids.uncertain[i],
                            grids.fields, settings, padding=model.padding)
          for i in range(cloud.points.shape[0])]


def run_model(path: str | None = None, *, resolution: int = 128,
              batch_sizes=BATCH_SIZES) -> list[dict]:
  """Times shape completion end to end with a real model."""
  with tempfile.TemporaryDirectory() as folder:
    model, weights = bench_model(folder, path)
    clouds = net_clouds(model, max(batch_sizes))
    config = {"resolution": resolution, "method": model.default_method,
              "model": weights, "num_points": model.num_points,
              "stages": "encode, reference, occupied + uncertain grids, "
                        "marching cubes, components"}
    records = []
    for multires in (False, True):
      settings = model.settings(resolution=resolution, multires=multires)
      seconds, _ = common.time_call(
        lambda s=settings: complete_shapes(
          model, jax.tree.map(lambda x: x[:1], clouds), s),
        warmup=1, iters=5)
      kind = "multires" if multires else "dense"
      records.append(common.record(
        f"{kind}{resolution}_s", seconds, "s", True,
        dict(config, multires=multires, batch_size=1)))
    settings = model.settings(resolution=resolution, multires=True)
    for b in batch_sizes:
      batch = jax.tree.map(lambda x, b=b: x[:b], clouds)
      seconds, _ = common.time_call(
        lambda batch=batch: complete_shapes(model, batch, settings),
        warmup=1, iters=3)
      records.append(common.record(
        f"complete_shapes_per_s_b{b}", b / seconds, "shapes/s", False,
        dict(config, multires=True, batch_size=b)))
  return records


def _parse_model_flags() -> dict:
  """This module's own flags; leaves the rest (--json) to `common.main`."""
  parser = argparse.ArgumentParser(add_help=False)
  parser.add_argument("--model", default=None)
  parser.add_argument("--resolution", type=int, default=128)
  parser.add_argument("--batch_sizes", default=",".join(map(str,
                                                             BATCH_SIZES)))
  parser.add_argument("--noanalytic", action="store_true")
  args, rest = parser.parse_known_args()
  sys.argv = sys.argv[:1] + rest
  sizes = tuple(int(v) for v in args.batch_sizes.split(",") if v)
  if any(b < 1 for b in sizes):
    parser.error(f"--batch_sizes must be positive, got {args.batch_sizes}")
  return dict(model=args.model, model_resolution=args.resolution,
              batch_sizes=sizes, analytic=not args.noanalytic)


if __name__ == "__main__":
  if len(sys.argv) == 5 and sys.argv[1] == _PEAK_FLAG:
    _child_main(*sys.argv[2:])
  else:
    common.main(functools.partial(run, **_parse_model_flags()))
