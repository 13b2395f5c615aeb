"""`jaxsc demo`: complete a synthetic mug view; no data, no network.

  jaxsc demo -o demo_out/

Builds a procedural mug with a handle, renders two depth views of it on a
virtual table (one from the far side, the handle hidden behind the body;
one from the side, the handle in sight), adds the training noise
(Algorithm 1), completes both with the default model, writes
OUT/handle_hidden/ and OUT/handle_visible/ (as `jaxsc complete` does) and
prints the metrics against ground truth: occupied IoU, uncertain IoU (the
uncertain labels of `jaxsc.data.uncertain`) and Chamfer-L1 (x100, in units
of the mug's size, as the paper's tables).

Exit status: 0 on success, 1 if the model cannot be loaded, 2 for a usage
error.
"""

from __future__ import annotations

import math
import pathlib
import sys

import numpy as np
from absl import app

from jaxsc.cli import command
from jaxsc.completion import methods

COMMAND = command.Command("demo", __doc__, quiet="the metrics")
_OUTPUT = COMMAND.output("jaxsc_demo")
_MODEL = COMMAND.define(
  "string", "model", None, "model name or .npz file; default: the method's "
  "committed model")
_METHOD = COMMAND.define(
  "enum", "method", None,
  "uncertain-region method; default trinary (or the --model's own)",
  enum_values=list(methods.METHODS))
_RESOLUTION = COMMAND.define("integer", "resolution", 128,
                             "grid voxels per axis")
_SEED = COMMAND.seed(
  "the first mug seed: the first mug from here with a handle is used, and "
  "its seed also seeds the noise and the query points")
_NUM_QUERIES = COMMAND.define(
  "integer", "num_queries", 100_000, "uniform points the IoUs are counted "
  "on", lower_bound=1)
_PREVIEW = COMMAND.define("bool", "preview", True, "draw preview.png")

# (folder, camera azimuth relative to the handle in degrees): 180 looks from
# the far side, so the body hides the handle; 90 sees it from the side.
VIEWS = (("handle_hidden", 180.0), ("handle_visible", 90.0))
ELEVATION_DEG = 35.0
DISTANCE_M = 0.6
SIZE_M = 0.1


def synthesize(shape, seed: int) -> list:
  """The demo's views: `(name, View, noisy camera-frame points)`."""
  from jaxsc.data import augment, views

  rng = np.random.default_rng(seed)
  out = []
  for name, azimuth in VIEWS:
    view = views.synthesize_view_at(
      shape, np.deg2rad(azimuth), np.deg2rad(ELEVATION_DEG), DISTANCE_M,
      size=SIZE_M)
    out.append((name, view, augment.augment(view.points_cam,
                                            view.normals_cam, rng)))
  return out


def canonical_to_net(view, result) -> np.ndarray:
  """`(4, 4)` map from the mug's canonical frame to a result's net frame."""
  to_camera = view.world_to_camera @ view.object_to_world
  return np.linalg.inv(result.net_to_output) @ to_camera


def predicted_labels(result, net_points: np.ndarray) -> np.ndarray:
  """`(m,)` labels of the result's grid at net-frame points (nearest voxel);
  points outside the grid's cube are free."""
  lo, hi = result.grid_bounds
  r = result.resolution
  index = np.floor((net_points - lo) / (hi - lo) * r).astype(np.int64)
  inside = ((index >= 0) & (index < r)).all(axis=1)
  out = np.zeros(len(net_points), np.uint8)
  i, j, k = index[inside].T
  out[inside] = result.labels[i, j, k]
  return out


def score(shape, view, result, labeller, gt_occupied) -> dict:
  """Occupied/uncertain IoU and Chamfer-L1 x100 of one completed view."""
  from jaxsc.data import uncertain
  from jaxsc.evaluation import metrics
  from jaxsc.geometry import cameras
  from jaxsc.meshing import marching

  region = labeller.region(view)
  labels = uncertain.labels_of(gt_occupied, region.uncertain)
  net = cameras.apply_transform(canonical_to_net(view, result),
                                labeller.queries)
  pred = predicted_labels(result, net)
  counts = metrics.region_metrics(labels, pred == 1, pred == 2)
  gt_mesh = marching.transform_mesh(
    shape.mesh, view.world_to_camera @ view.object_to_world)
  chamfer = metrics.chamfer_l1(result.occupied_mesh, gt_mesh,
                               num_samples=30_000)
  return {"occupied_iou": float(counts["occupied/iou"]),
          "uncertain_iou": float(counts["uncertain/iou"]),
          "chamfer_l1_x100": 100.0 * chamfer, "gt_uncertain": region.status}


def _cell(value: float) -> str:
  return "   n/a" if math.isnan(value) else f"{value:6.3f}"


def main(argv: list[str]) -> int:
  """Runs the demo (absl main); returns the exit status."""
  del argv  # no positional arguments (the builder checks)
  from jaxsc import completion
  from jaxsc.data import uncertain
  from jaxsc.io.errors import InputError
  from jaxsc.shapes.occupancy import OccupancyOracle

  say = (lambda *a: None) if COMMAND.quiet.value else print
  name = _MODEL.value or methods.get(_METHOD.value or methods.METHODS[0]).model
  try:
    model = completion.load_model(name)
    settings = dict(method=_METHOD.value, resolution=_RESOLUTION.value)
    model.settings(**settings)
  except InputError as err:
    print(f"error: {err}", file=sys.stderr)
    return 1
  except ValueError as err:
    raise app.UsageError(str(err)) from None
  # Mug 0 has no handle: seeds 0 and 1 give the same demo.
  seed, shape = command.mug_with_handle(_SEED.value)
  say(f"mug {shape.name}: synthesizing {len(VIEWS)} views")
  views = synthesize(shape, seed)
  results = model.complete_many(
    [{"points": points, "camera_to_world": view.camera_to_world,
      "source": name} for name, view, points in views],
    batch_size=len(views), **settings)
  queries = np.random.default_rng(seed).uniform(
    -0.55, 0.55, (_NUM_QUERIES.value, 3))
  oracle = OccupancyOracle(shape.mesh)
  labeller = uncertain.RegionLabeller(shape, queries, oracle=oracle)
  gt = oracle.contains(queries)
  out = pathlib.Path(_OUTPUT.value)
  rows = []
  for (name, view, _), result in zip(views, results, strict=True):
    result.save(out / name, preview=_PREVIEW.value)
    rows.append((name, score(shape, view, result, labeller, gt)))
    say(f"wrote {out / name}/")
  print(f"model {model.id}, method {results[0].method}, tau "
        f"{results[0].threshold:.3g}, tau_u "
        f"{results[0].uncertain_threshold:.3g}")
  print(f"{'view':<16}{'occ IoU':>9}{'unc IoU':>9}{'CD-L1x100':>11}  "
        "GT uncertain")
  for name, row in rows:
    print(f"{name:<16}{_cell(row['occupied_iou']):>9}"
          f"{_cell(row['uncertain_iou']):>9}"
          f"{_cell(row['chamfer_l1_x100']):>11}  {row['gt_uncertain']}")
  return 0


def run(argv: list[str]) -> None:
  """Entry point used by `jaxsc.cli.main`."""
  COMMAND.run(main, argv)


if __name__ == "__main__":
  run([COMMAND.program] + sys.argv[1:])
