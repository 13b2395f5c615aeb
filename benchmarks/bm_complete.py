"""Completing views end to end: the API in steady state, and a fresh CLI.

`complete_view_s`: one view (batch 1), cleanup-free, 128^3 multiresolution
occupied and uncertain regions, meshes included, compiled functions warm.
`complete_views_per_s_b16`: 16 views through `complete_many` at batch 16.
`complete_first_call_s`: the first view of a fresh model (compilation).
`complete_views_per_s_b{1,4,16}_{host,device}`: 16 views through
`complete_many` at batch 1, 4 and 16, multiresolution refined level by
level on the host or as one device program (`Settings.device_multires`),
compiled functions warm; `host_syncs_per_batch_b*_*`: how often one batch
waited on the device (`timings["host_syncs"]`).
`complete_views_per_s_b64_host`: 64 views at batch 64, host refinement
(the device program's buffers at that batch are not timed).
`complete_views_per_s_b{1,4,16}_gradient`: 16 views at batch 1, 4 and 16 with
the committed binary model and the gradient rule (the exact gradient near
the surfaces), host refinement; both with their `host_syncs_per_batch_*`.
`complete_views_per_s_b{1,4,16}_{pipelined,serial}`: 32 views with the
two-stage pipeline (one `complete_many` call: a batch's marching cubes run
in a thread while the next batch's fields are computed) and without it
(one call per batch), host refinement, in turns, the faster of two rounds;
`pipeline_speedup_b*` their ratio; `device_idle_fraction_b*_*` the share
of the wall time outside `Model.region_grids` (the batch's device stage).
`batch_speedup_b{4,16}_{trinary,gradient}`: views per second of 16 views
through `complete_many` at batch 4 and 16 over batch 1, the three taken in
turns (median of 5 rounds each): the basis of
`completion.default_batch_size` on a CPU, measured so that a fast or slow
spell hits every batch size alike (records taken one after the other
swing by a third here).
A new `jaxsc complete` process, cold and with a warm compilation cache, is
`bm_process.py`'s.

The model is chosen as in `bm_meshing.bench_model`: `$JAXSC_BENCH_MODEL`
(a file or "paper"), else the committed trinary one, else the paper's
architecture (grid 32, 3 classes) with random weights: speed does not
depend on the weights, though the refined surface area does a little.

`JAXSC_BENCH_QUICK=1` is a smoke test (a tiny random model, 64^3, 4 views
at batch 1 and 4, full device buffers): it checks that the records come
out, its figures mean nothing.
"""

import dataclasses
import functools
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

import bm_meshing  # noqa: E402
import common  # noqa: E402
import completion_helpers  # noqa: E402

from jaxsc.data import augment  # noqa: E402

RESOLUTION = 128
BATCH = 16
BATCHES = (1, 4, 16)
WIDE_BATCH = 64
QUICK_ENV = "JAXSC_BENCH_QUICK"


def _views(count: int) -> list[dict]:
  """Noisy views of one mug from `count` azimuths, camera-frame inputs."""
  rng = np.random.default_rng(0)
  items = []
  for azimuth in np.linspace(np.pi / 2, 3 * np.pi / 2, count):
    _, view = completion_helpers.mug_view(float(azimuth))
    points = augment.augment(view.points_cam, view.normals_cam, rng)
    items.append({"points": points, "camera_to_world": view.camera_to_world})
  return items


def _refining_on(model, device: bool, capacity: float | None) -> None:
  """Makes `model`'s settings refine on the device or on the host (with
  `capacity`, if given): `Model.settings` takes no such option,
  `Settings.device_multires` does."""
  settings = type(model).settings

  def patched(**options):
    out = dataclasses.replace(settings(model, **options),
                              device_multires=device)
    if capacity is not None:
      out = dataclasses.replace(out, multires_capacity=capacity)
    return out

  model.settings = patched


# Record label -> whether the multiresolution refinement runs on the device.
PATHS = {"host": False, "device": True}


def throughput(model, items: list[dict], resolution: int, batches,
               config: dict, capacity: float | None = None,
               paths: dict[str, bool] = PATHS, **settings) -> list[dict]:
  """Views per second and host syncs per batch, for each refinement path
  of `paths` (module docstring), taken in turns for each batch size;
  `settings` go to `complete_many` (e.g. the method)."""
  records = []
  for batch in batches:
    for label, device in paths.items():
      path = "device" if device else "host"
      _refining_on(model, device, capacity)
      options = dict(batch_size=batch, resolution=resolution, **settings)
      model.complete_many(items, **options)  # compiles this batch size
      start = time.perf_counter()
      results = model.complete_many(items, **options)
      seconds = time.perf_counter() - start
      syncs = results[0].timings["host_syncs"]
      fallbacks = sum(r.timings.get("multires_fallbacks", 0)
                      for r in results[::batch])
      cfg = dict(config, batch_size=batch, views=len(items), path=path,
                 resolution=resolution, multires_fallbacks=fallbacks)
      records += [
        common.record(f"complete_views_per_s_b{batch}_{label}",
                      len(items) / seconds, "views/s", False, cfg),
        common.record(f"host_syncs_per_batch_b{batch}_{label}", syncs,
                      "syncs", True, cfg)]
  del model.settings
  return records


class _FieldsClock:
  """Seconds `model` spent computing fields (`Model.region_grids`, the
  batch's device stage): the rest of a run's wall time the device idles."""

  def __init__(self, model):
    self.model, self.seconds = model, 0.0

  def __enter__(self):
    fields = type(self.model).region_grids

    def timed(*args, **kwargs):
      start = time.perf_counter()
      try:
        return fields(self.model, *args, **kwargs)
      finally:
        self.seconds += time.perf_counter() - start

    self.model.region_grids = timed
    return self

  def __exit__(self, *exc):
    del self.model.region_grids


def pipelining(model, items: list[dict], resolution: int, batches,
               config: dict, rounds: int = 2) -> list[dict]:
  """Views per second and the device-idle fraction with the two-stage
  pipeline (`complete_many` over every view: a batch meshes while the next
  one's fields run) and without (one `complete_many` call per batch), in
  turns for `rounds` rounds, the faster of each kept, host refinement;
  `pipeline_speedup_b*` is their ratio. `items` should hold at least two
  batches of the largest size: with one there is nothing to overlap."""
  records = []
  for batch in batches:
    options = dict(batch_size=batch, resolution=resolution)
    model.complete_many(items[:batch], **options)  # compiles this batch size
    best = {}
    for _ in range(rounds):
      for label in ("pipelined", "serial"):
        chunks = ([items] if label == "pipelined" else
                  [items[i:i + batch] for i in range(0, len(items), batch)])
        with _FieldsClock(model) as clock:
          start = time.perf_counter()
          for chunk in chunks:
            model.complete_many(chunk, **options)
          seconds = time.perf_counter() - start
        if label not in best or seconds < best[label][0]:
          best[label] = (seconds, clock.seconds)
    for label, (seconds, busy) in best.items():
      cfg = dict(config, batch_size=batch, views=len(items), path="host",
                 resolution=resolution, pipeline=label, rounds=rounds)
      records += [
        common.record(f"complete_views_per_s_b{batch}_{label}",
                      len(items) / seconds, "views/s", False, cfg),
        common.record(f"device_idle_fraction_b{batch}_{label}",
                      max(0.0, 1.0 - busy / seconds), "fraction", True, cfg)]
    records.append(common.record(
      f"pipeline_speedup_b{batch}", best["serial"][0] / best["pipelined"][0],
      "x", False, dict(config, batch_size=batch, views=len(items),
                       resolution=resolution, rounds=rounds)))
  return records


def batch_speedups(model, items: list[dict], resolution: int, batches,
                   config: dict, iters: int = 5, **settings) -> list[dict]:
  """`batch_speedup_b*_<method>`: views per second at each batch of
  `batches` over batch 1, all of them timed in turns
  (`common.time_interleaved`), host refinement as by default."""
  method = settings.get("method") or model.default_method
  calls = {batch: functools.partial(model.complete_many, items,
                                    batch_size=batch, resolution=resolution,
                                    **settings)
           for batch in (1, *batches)}
  seconds = common.time_interleaved(calls, warmup=1, iters=iters)
  return [common.record(
    f"batch_speedup_b{batch}_{method}", seconds[1] / seconds[batch], "x",
    False, dict(config, method=method, batch_size=batch, views=len(items),
                resolution=resolution, iters=iters,
                seconds_b1=seconds[1], seconds=seconds[batch]))
    for batch in batches]


def _quick() -> list[dict]:
  """The smoke test of `JAXSC_BENCH_QUICK=1`."""
  from jaxsc import completion

  with tempfile.TemporaryDirectory() as folder:
    path = completion_helpers.write_random_model(
      os.path.join(folder, "tiny.npz"), completion_helpers.tiny_config(3),
      metadata={"num_points": 256})
    model = completion.load_model(path)
    # Full buffers: a random model's noisy field overflows the default's.
    config = {"model": "tiny random", "quick": True}
    return (throughput(model, _views(4), 64, (1, 4), config, 1.0)
            + pipelining(model, _views(4), 64, (1, 2), config)
            + batch_speedups(model, _views(4), 64, (2,), config, iters=1))


def run() -> list[dict]:
  if os.environ.get(QUICK_ENV, "") not in ("", "0"):
    return _quick()
  with tempfile.TemporaryDirectory() as folder:
    model, weights = bm_meshing.bench_model(folder)
    items = _views(BATCH)
    config = {"resolution": RESOLUTION, "multires": True,
              "method": model.default_method, "model": weights,
              "num_points": model.num_points}
    first = common.time_first_call(
      lambda: model.complete(**items[0], resolution=RESOLUTION))
    single, _ = common.time_call(
      lambda: model.complete(**items[0], resolution=RESOLUTION),
      warmup=1, iters=3)
    batched, _ = common.time_call(
      lambda: model.complete_many(items, batch_size=BATCH,
                                  resolution=RESOLUTION),
      warmup=1, iters=1)
    paths = throughput(model, items, RESOLUTION, BATCHES, config)
    paths += pipelining(model, _views(2 * BATCH), RESOLUTION, (1, 4, BATCH),
                        config)
    paths += throughput(model, _views(WIDE_BATCH), RESOLUTION,
                        (WIDE_BATCH,), config, paths={"host": False})
    from jaxsc import completion

    binary = completion.load_model("binary")
    paths += throughput(
      binary, items, RESOLUTION, BATCHES,
      dict(config, method="gradient", model="committed binary"),
      paths={"gradient": False}, method="gradient")
    paths += batch_speedups(model, items, RESOLUTION, (4, BATCH), config)
    paths += batch_speedups(
      binary, items, RESOLUTION, (4, BATCH),
      dict(config, model="committed binary"), method="gradient")
  return paths + [
    common.record("complete_view_s", single, "s", True, config),
    common.record("complete_views_per_s_b16", BATCH / batched, "views/s",
                  False, dict(config, batch_size=BATCH)),
    common.record("complete_first_call_s", first, "s", True, config),
  ]


if __name__ == "__main__":
  common.main(run)
