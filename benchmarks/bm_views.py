"""One augmented robot-world view of a procedural mug, end to end.

`view_synthesis_ms`: random camera and object pose, 640x480 render,
back-projection, Algorithm-1 noise and the move to the net frame, with the
mug's renderer cached (as a data worker holds it).
"""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

import common  # noqa: E402

from jaxsc.data import augment, views  # noqa: E402
from jaxsc.geometry import cameras, frames  # noqa: E402
from jaxsc.render import raycast  # noqa: E402
from jaxsc.shapes import mugs  # noqa: E402


def _net_view(shape, renderer, rng):
  view = views.synthesize_view(shape, rng, renderer=renderer)
  points = augment.augment(view.points_cam, view.normals_cam, rng)
  gravity = cameras.apply_transform(view.camera_to_gravity, points)
  center, scale = frames.net_normalisation(gravity)
  return frames.to_net(gravity, center, scale)


def run() -> list[dict]:
  shape = mugs.make_mug(2)
  renderer = raycast.Renderer(shape.mesh)
  rng = np.random.default_rng(0)
  sizes = [len(_net_view(shape, renderer, rng)) for _ in range(20)]
  seconds, _ = common.time_call(lambda: _net_view(shape, renderer, rng),
                                warmup=2, iters=30)
  return [common.record(
    "view_synthesis_ms", seconds * 1e3, "ms", True,
    {"triangles": len(shape.mesh.faces), "image": "640x480",
     "median_points": int(np.median(sizes))})]


if __name__ == "__main__":
  common.main(run)
