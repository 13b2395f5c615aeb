"""Streaming many views: peak memory stays flat in the number of views.

`complete_many_peak_mib`: peak RSS growth of one process completing 1,000
views through `Model.iter_complete` (batch 4, 32^3 multiresolution, each
result written as `jaxsc complete` writes it, then deleted), above the
process's peak after a compiling warm-up of one batch.
`complete_many_peak_mib_100`: the same after the first 100 views: equal
figures mean memory does not grow with the number of views.
`complete_many_views_per_s`: views per second over the 1,000, writing
included.

Inputs are noisy copies of eight rendered views of a procedural mug
(Algorithm 1's noise drawn anew per view), so no two inputs are equal
and rendering does not dominate.
"""

import os
import resource
import shutil
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

import common  # noqa: E402
import completion_helpers  # noqa: E402

import jaxsc  # noqa: E402
from jaxsc.data import augment  # noqa: E402

VIEWS = 1000
BATCH = 4
RESOLUTION = 32


def _peak_mib() -> float:
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _inputs(count: int, seed: int = 0):
  """`count` camera-frame inputs, made lazily (a generator)."""
  rendered = [completion_helpers.mug_view(float(a))[1]
              for a in np.linspace(np.pi / 2, 3 * np.pi / 2, 8)]
  rng = np.random.default_rng(seed)
  for i in range(count):
    view = rendered[i % len(rendered)]
    yield {"points": augment.augment(view.points_cam, view.normals_cam, rng),
           "camera_to_world": view.camera_to_world, "source": f"view_{i}"}


def run() -> list[dict]:
  model = jaxsc.load_model("trinary")
  options = dict(batch_size=BATCH, resolution=RESOLUTION)
  out = tempfile.mkdtemp(prefix="bm_complete_many_")
  try:
    for _, result in model.iter_complete(_inputs(BATCH, seed=1), **options):
      result.save(os.path.join(out, "warmup"), preview=False)
    base = _peak_mib()
    peaks = {}
    start = time.perf_counter()
    for done, (_, result) in enumerate(
        model.iter_complete(_inputs(VIEWS), **options), 1):
      folder = os.path.join(out, result.source)
      result.save(folder, preview=False)
      shutil.rmtree(folder)
      if done in (100, VIEWS):
        peaks[done] = _peak_mib() - base
    seconds = time.perf_counter() - start
  finally:
    shutil.rmtree(out, ignore_errors=True)
  config = {"views": VIEWS, "batch_size": BATCH, "resolution": RESOLUTION,
            "model": model.id, "baseline_peak_mib": round(base, 1)}
  return [
    common.record("complete_many_peak_mib", peaks[VIEWS], "MiB", True,
                  config),
    common.record("complete_many_peak_mib_100", peaks[100], "MiB", True,
                  config),
    common.record("complete_many_views_per_s", VIEWS / seconds, "views/s",
                  False, config)]


if __name__ == "__main__":
  common.main(run)
