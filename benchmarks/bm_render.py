"""Ray-cast depth + normal images of a ~10k-triangle procedural mug.

Records `render_view_ms` (640x480, the Kinect camera, mug of 10 cm at
0.6 m: the typical training view), the same at quarter resolution (the
uncertain-label re-renders), and the one-off BVH build.
"""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

import common  # noqa: E402

from jaxsc.data import views  # noqa: E402
from jaxsc.geometry import cameras  # noqa: E402
from jaxsc.render import raycast  # noqa: E402
from jaxsc.shapes import mugs  # noqa: E402

_SEED = 2  # a round-handled mug of 10.5k triangles


def run() -> list[dict]:
  shape = mugs.make_mug(_SEED)
  pose = views.object_pose(shape.mesh, shape.axis_point, size=0.1,
                           stretch=1.0, yaw=0.3)
  centre = cameras.apply_transform(pose, shape.mesh.bounds.mean(axis=0))
  world_to_camera = cameras.look_at(
    centre + 0.6 * np.array([0.6, -0.5, 0.62]) / np.linalg.norm(
      [0.6, -0.5, 0.62]), centre)
  config = {"triangles": len(shape.mesh.faces), "distance_m": 0.6,
            "size_m": 0.1}
  build_s = common.time_first_call(
    lambda: raycast.Renderer(shape.mesh).render(cameras.KINECT.scaled(0.05),
                                               world_to_camera, pose))
  renderer = raycast.Renderer(shape.mesh)
  records = [common.record("renderer_build_and_first_render_ms",
                           build_s * 1e3, "ms", True, config)]
  for name, intrinsics in [("render_view_ms", cameras.KINECT),
                           ("render_view_quarter_ms",
                            cameras.KINECT.scaled(0.25))]:
    image = renderer.render(intrinsics, world_to_camera, pose)
    seconds, _ = common.time_call(
      lambda i=intrinsics: renderer.render(i, world_to_camera, pose),
      warmup=2, iters=20)
    records.append(common.record(
      name, seconds * 1e3, "ms", True,
      {**config, "image": f"{intrinsics.width}x{intrinsics.height}",
       "hit_pixels": int(image.hit.sum())}))
  return records


if __name__ == "__main__":
  common.main(run)
