"""Occupancy labelling speed: the oracle on a procedural mug.

Records `oracle_build_s` (grid construction) and `label_points_per_s`
(1M uniform points in the cube padded by 10 % around the unit mug, after
construction), plus the rotated-pose rate the uncertain labels need and
trimesh's own embree ray test for reference.
"""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

import common  # noqa: E402

from jaxsc.shapes import mugs, occupancy  # noqa: E402

_POINTS = 1_000_000
_HALF = 0.55
_SEED = 2


def run() -> list[dict]:
  """Times oracle construction, plain and rotated queries."""
  shape = mugs.make_mug(_SEED)
  points = np.random.default_rng(0).uniform(-_HALF, _HALF, (_POINTS, 3))
  config = {"mug_seed": _SEED, "points": _POINTS, "cube_half": _HALF,
            "faces": len(shape.mesh.faces)}
  occupancy.OccupancyOracle(shape.mesh)  # warm-up: embree scene, caches
  build_s, _ = common.time_call(
      lambda: occupancy.OccupancyOracle(shape.mesh), warmup=0, iters=3)
  oracle = occupancy.OccupancyOracle(shape.mesh)
  config["resolution"] = max(oracle.grid.shape)
  label_s, _ = common.time_call(lambda: oracle.contains(points), iters=3)
  angles = np.deg2rad(np.arange(0, 180, 5.0))
  few = points[:100_000]
  rotated_s, _ = common.time_call(
      lambda: oracle.contains_rotated(few, angles, shape.axis_point,
                                      shape.axis_dir), warmup=0, iters=1)
  trimesh_s, _ = common.time_call(
      lambda: shape.mesh.contains(few), warmup=0, iters=1)
  return [
      common.record("oracle_build_s", build_s, "s", True, config),
      common.record("label_points_per_s", _POINTS / label_s, "points/s",
                    False, config),
      common.record("label_rotated_points_per_s",
                    len(angles) * len(few) / rotated_s, "points/s", False,
                    {**config, "angles": len(angles), "points": len(few)}),
      common.record("trimesh_contains_points_per_s", len(few) / trimesh_s,
                    "points/s", False, {**config, "points": len(few)}),
  ]


if __name__ == "__main__":
  common.main(run)
