"""Grasp planning speed on one view: sampling and batched collision checks.

  python benchmarks/bm_grasps.py [--json FILE]

The view is a procedural mug (seed 2) scaled to 10 cm, standing on a table
at z = 0, with a 128^3 label grid over a 25 cm cube as a completion makes
(occupied: the mug; uncertain: its handle) and 3000 observed points on its
surface. Records:

  grasp_collisions_compile_s    first call of the grid check (compilation)
  grasp_collisions_per_s_g{G}   grasps checked per second against the label
                                grid (both regions, one lookup), G grasps
                                per call, after warm-up
  grasp_collisions_per_s_g4096_spacing10mm   the same with a 1 cm lattice
  grasp_point_collisions_per_s  grasps per second against the 3000 points
  grasp_samples_per_s           antipodal candidates sampled per second
  grasps_per_s                  candidates sampled and checked (grid,
                                points, table) per second, end to end
                                (`grasping.plan_grasps`)
  complete_with_grasps_s        one noisy mug view through
                                `Model.complete` (128^3 multiresolution,
                                world frame) and `result.grasps(10)`,
                                steady state, with the model of
                                `bm_meshing.bench_model` (the committed
                                trinary one)
  result_grasps_s               the `result.grasps(10)` part of it
"""

import itertools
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

from jaxsc import grasping  # noqa: E402
from jaxsc.completion import lookup  # noqa: E402
from jaxsc.data import augment  # noqa: E402
from jaxsc.meshing.grid import VoxelGrid  # noqa: E402
from jaxsc.shapes import mugs, occupancy  # noqa: E402

_SEED = 2
_SIZE = 0.10          # mug max extent, metres
_RESOLUTION = 128
_CUBE = 0.25          # side of the label grid's cube, metres
_POINTS = 3000
_SAMPLES = 500        # surface samples per view
_APPROACHES = 8
_BATCHES = (256, 1024, 4096, 16384)
_CHUNK = 1024


def _view():
  """The mug in metres on the table, its label grid and observed points."""
  shape = mugs.make_mug(_SEED)
  mesh, handle = shape.mesh.copy(), shape.handle_mesh.copy()
  lift = -mesh.bounds[0, 2] * _SIZE
  for m in (mesh, handle):
    m.apply_scale(_SIZE)
    m.apply_translation([0.0, 0.0, lift])
  half = 0.5 * _CUBE / 1.25
  bounds = np.array([[-1.25] * 3, [1.25] * 3])
  net_to_output = np.diag([half, half, half, 1.0])
  net_to_output[2, 3] = lift
  transform = lookup.index_to_output(bounds, _RESOLUTION, net_to_output)
  centres = VoxelGrid(_RESOLUTION).points(np.arange(_RESOLUTION ** 3))
  centres = centres * half + net_to_output[:3, 3]
  labels = occupancy.OccupancyOracle(mesh).contains(centres).astype(np.uint8)
  labels[occupancy.OccupancyOracle(handle).contains(centres)] = 2
  labels = labels.reshape((_RESOLUTION,) * 3)
  grid = grasping.RegionGrid.from_labels(labels, transform)
  points = mesh.sample(_POINTS, seed=0)
  return mesh, grid, points


def run() -> list[dict]:
  """Times sampling, each check and the whole plan of one view."""
  mesh, grid, points = _view()
  hand = grasping.Gripper()
  rng = np.random.default_rng(0)
  config = {"mug_seed": _SEED, "size_m": _SIZE, "resolution": _RESOLUTION,
            "voxel_m": grid.voxel_size, "points": _POINTS,
            "lattice_points": len(grasping.BoxLattice.of(hand)),
            "spacing_m": grasping.collision.DEFAULT_SPACING,
            "chunk": _CHUNK,
            # The machine may be shared: its load explains slow runs.
            "load_average_1min": os.getloadavg()[0]}
  grasps = grasping.sample_grasps(mesh, hand, _SAMPLES, rng=rng,
                                  num_approaches=_APPROACHES)
  reps = int(np.ceil(max(_BATCHES) / len(grasps)))
  poses = np.tile(grasps.poses, (reps, 1, 1))
  widths = np.tile(grasps.widths, reps)

  def check_grid(count):
    return grasping.grid_collisions(hand, poses[:count], widths[:count],
                                    grid, chunk_size=min(count, _CHUNK))

  records = [common.record(
    "grasp_collisions_compile_s",
    common.time_first_call(lambda: check_grid(_BATCHES[0])), "s", True,
    {**config, "grasps": _BATCHES[0]})]
  for count, in itertools.product(_BATCHES):
    seconds, _ = common.time_call(lambda c=count: check_grid(c), iters=3)
    records.append(common.record(
      f"grasp_collisions_per_s_g{count}", count / seconds, "grasps/s",
      False, {**config, "grasps": count}))
  count = _BATCHES[2]
  # A coarser lattice (1 cm) for comparison: fewer points, thinner regions
  # may slip between them.
  coarse_s, _ = common.time_call(lambda: grasping.grid_collisions(
    hand, poses[:count], widths[:count], grid, spacing=0.01,
    chunk_size=_CHUNK), iters=3)
  records.append(common.record(
    f"grasp_collisions_per_s_g{count}_spacing10mm", count / coarse_s,
    "grasps/s", False,
    {**config, "grasps": count, "spacing_m": 0.01,
     "lattice_points": len(grasping.BoxLattice.of(hand, 0.01))}))
  point_s, _ = common.time_call(lambda: grasping.point_collisions(
    hand, poses[:count], widths[:count], points, chunk_size=_CHUNK), iters=3)
  records.append(common.record(
    "grasp_point_collisions_per_s", count / point_s, "grasps/s", False,
    {**config, "grasps": count}))
  sample_s, _ = common.time_call(lambda: grasping.sample_grasps(
    mesh, hand, _SAMPLES, rng=rng, num_approaches=_APPROACHES), iters=3)
  records.append(common.record(
    "grasp_samples_per_s", len(grasps) / sample_s, "grasps/s", False,
    {**config, "surface_samples": _SAMPLES, "approaches": _APPROACHES,
     "candidates": len(grasps)}))

  def plan():
    return grasping.plan_grasps(mesh, hand, 50, rng=rng, grid=grid,
                                points=points, table_height=0.0,
                                num_samples=_SAMPLES,
                                num_approaches=_APPROACHES,
                                chunk_size=_CHUNK)

  plan()
  plan_s, _ = common.time_call(plan, warmup=0, iters=3)
  result = plan()
  records.append(common.record(
    "grasps_per_s", result.num_candidates / plan_s, "grasps/s", False,
    {**config, "candidates": result.num_candidates,
     "kept": len(result.grasps), "target": 10_000}))
  return records + _complete_with_grasps()


def _complete_with_grasps(count: int = 10, iters: int = 3) -> list[dict]:
  """`complete_with_grasps_s` and `result_grasps_s` (module docstring)."""
  _, view = completion_helpers.mug_view(float(np.pi))
  points = augment.augment(view.points_cam, view.normals_cam,
                           np.random.default_rng(0))
  with tempfile.TemporaryDirectory() as folder:
    model, weights = bm_meshing.bench_model(folder)
    times = {"total": [], "grasps": []}
    for _ in range(iters + 1):  # the first call compiles: not counted
      start = time.perf_counter()
      result = model.complete(points=points,
                              camera_to_world=view.camera_to_world,
                              resolution=128, frame="world")
      middle = time.perf_counter()
      planned = result.grasps(count)
      end = time.perf_counter()
      times["total"].append(end - start)
      times["grasps"].append(end - middle)
  config = {"model": weights, "method": model.default_method,
            "resolution": 128, "frame": "world", "grasps": count,
            "kept": len(planned), "iters": iters,
            "load_average_1min": os.getloadavg()[0]}
  return [common.record("complete_with_grasps_s",
                        float(np.median(times["total"][1:])), "s", True,
                        config),
          common.record("result_grasps_s",
                        float(np.median(times["grasps"][1:])), "s", True,
                        config)]


if __name__ == "__main__":
  common.main(run)
