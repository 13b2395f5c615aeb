"""Completing views end to end: the API in steady state, and a fresh CLI.

`complete_view_s`: one view (batch 1), cleanup-free, 128^3 multiresolution
occupied and uncertain regions, meshes included, compiled functions warm.
`complete_views_per_s_b16`: 16 views through `complete_many` at batch 16.
`complete_first_call_s`: the first view of a fresh model (compilation).
A new `jaxsc complete` process, cold and with a warm compilation cache, is
`bm_process.py`'s.

The model is chosen as in `bm_meshing.bench_model`: `$JAXSC_BENCH_MODEL`
(a file or "paper"), else the committed trinary one, else the paper's
architecture (grid 32, 3 classes) with random weights: speed does not
depend on the weights, though the refined surface area does a little.
"""

import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

import bm_meshing  # noqa: E402
import common  # noqa: E402
import completion_helpers  # noqa: E402

from jaxsc.data import augment  # noqa: E402

RESOLUTION = 128
BATCH = 16


def _views(count: int) -> list[dict]:
  """Noisy views of one mug from `count` azimuths, camera-frame inputs."""
  rng = np.random.default_rng(0)
  items = []
  for azimuth in np.linspace(np.pi / 2, 3 * np.pi / 2, count):
    _, view = completion_helpers.mug_view(float(azimuth))
    points = augment.augment(view.points_cam, view.normals_cam, rng)
    items.append({"points": points, "camera_to_world": view.camera_to_world})
  return items


def run() -> list[dict]:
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
  return [
    common.record("complete_view_s", single, "s", True, config),
    common.record("complete_views_per_s_b16", BATCH / batched, "views/s",
                  False, dict(config, batch_size=BATCH)),
    common.record("complete_first_call_s", first, "s", True, config),
  ]


if __name__ == "__main__":
  common.main(run)
