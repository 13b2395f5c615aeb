"""`jaxsc figure`: a view with a hidden handle and its uncertain region.

  jaxsc figure -o uncertain.png [--seed=0 --azimuth=180]
  jaxsc figure -o uncertain.png --dataset=data/mugs --view=17

Like the paper's Fig. 1: the input points, the true (hidden) handle and the
ground-truth uncertain region, seen from above and from the side, in the
gravity-aligned frame (x: away from the camera, z: up; millimetres about
the input's centre). Without `--dataset` the first procedural mug from
`--seed` on that has a handle is rendered and labelled on the spot.

Exit status: 0 on success, 1 if the dataset cannot be read or the picture
written, 2 for a usage error.
"""

from __future__ import annotations

import sys

import numpy as np
from absl import app

from jaxsc import atomic
from jaxsc.cli import command

COMMAND = command.Command("figure", __doc__)
_define = COMMAND.define
_OUTPUT = COMMAND.output(text="PNG file to write", required=True)
_SEED = COMMAND.seed("first procedural mug seed (the first mug from here "
                     "with a handle is drawn)")
_AZIMUTH = _define(
  "float", "azimuth", 180.0, "camera azimuth from the handle, degrees (180: "
  "the handle is behind the body)")
_ELEVATION = _define("float", "elevation", 25.0, "camera elevation, deg")
_DATASET = _define("string", "dataset", None,
                   "draw a stored view of this dataset instead")
_VIEW = _define("integer", "view", None, "global view index (--dataset); "
                "default: the first view with a region", lower_bound=0)


def _from_mug(seed: int, azimuth: float, elevation: float) -> dict:
  """Renders and labels one view of a procedural mug."""
  from jaxsc.data import queries, uncertain, views

  # Mug 0 has no handle: seeds 0 and 1 draw the same mug.
  _, shape = command.mug_with_handle(seed)
  points, kinds = queries.sample_queries(
    shape.mesh, np.random.default_rng(0),
    queries.QueryConfig(num_surface=0))
  labeller = uncertain.RegionLabeller(shape, points)
  view = views.synthesize_view_at(
    shape, handle_azimuth=np.deg2rad(azimuth),
    elevation=np.deg2rad(elevation), distance=0.6, size=0.1,
    renderer=labeller.renderer)
  region = labeller.region(view)
  to_gravity = (view.camera_to_gravity @ view.world_to_camera
                @ view.object_to_world)
  return {"cloud": view.points_gravity, "queries": points,
          "uncertain": region.uncertain, "to_gravity": to_gravity,
          "shape": shape, "status": region.status,
          "title": f"{shape.name}, azimuth {azimuth:.0f} deg, elevation "
                   f"{elevation:.0f} deg"}


def _from_dataset(root: str, index: int | None) -> dict:
  """Reads one stored view (the first with a region by default)."""
  from jaxsc.data import dataset, objects
  from jaxsc.geometry import cameras

  ds = dataset.Dataset(root)
  count = ds.num_objects * ds.views_per_object
  if index is not None and index >= count:
    raise app.UsageError(f"--view={index}: {root} holds views "
                         f"0..{count - 1}")
  if index is None:
    index = next((i for i in range(count) if ds.view(i).status == "ok"),
                 None)
    if index is None:
      raise app.UsageError(f"--dataset={root}: no view has a region")
  view = ds.view(index)
  obj = ds.object(view.object_index)
  shape = objects.make_shape(obj.meta["source"])
  return {"cloud": cameras.apply_transform(view.camera_to_gravity,
                                           view.points),
          "queries": obj.queries, "uncertain": view.uncertain,
          "to_gravity": view.object_to_gravity, "shape": shape,
          "status": view.status,
          "title": f"{shape.name}, view {index} of {root}"}


def draw(scene: dict, path: str) -> None:
  """Writes the two-panel picture of a scene atomically.

  Args:
    scene: `cloud` (k, 3) gravity-frame input, `queries` (m, 3) canonical,
      `uncertain` (m,) bool, `to_gravity` (4, 4), `shape`, `title`.
    path: the PNG to write.
  """
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import trimesh

  from jaxsc.geometry import cameras

  center = 0.5 * (scene["cloud"].min(0) + scene["cloud"].max(0))

  def mm(points):
    return 1000.0 * (points - center)

  cloud = mm(scene["cloud"])
  region = mm(cameras.apply_transform(
    scene["to_gravity"], scene["queries"][scene["uncertain"]]))
  layers = [(cloud, "input points", "0.25", 2, 1.0)]
  handle_mesh = scene["shape"].handle_mesh
  if handle_mesh is not None:
    samples = trimesh.sample.sample_surface(handle_mesh, 4000, seed=0)[0]
    handle = mm(cameras.apply_transform(scene["to_gravity"], samples))
    layers.append((handle, "true handle (hidden)", "tab:red", 2, 0.8))
  # Drawn last and translucent, so the handle shows through the region.
  layers.append((region, "uncertain region", "tab:blue", 6, 0.3))
  figure, axes = plt.subplots(1, 2, figsize=(10, 4.8))
  for ax, (a, b), name in ((axes[0], (0, 1), "from above (x-y)"),
                           (axes[1], (0, 2), "from the side (x-z)")):
    for points, label, colour, size, alpha in layers:
      ax.scatter(points[:, a], points[:, b], s=size, c=colour, alpha=alpha,
                 linewidths=0, label=label)
    ax.set_title(name)
    ax.set_xlabel("x: away from the camera [mm]")
    ax.set_ylabel(("y" if b == 1 else "z: up") + " [mm]")
    ax.set_aspect("equal")
    ax.annotate("<- camera", xy=(0.02, 0.03), xycoords="axes fraction",
                ha="left", va="bottom", color="0.4")
  axes[1].legend(loc="upper right", markerscale=3, fontsize=8)
  figure.suptitle(f"{scene['title']} ({scene['status']}, "
                  f"{int(scene['uncertain'].sum())} uncertain queries)")
  figure.tight_layout()
  try:
    with atomic.replacing(path) as tmp:
      figure.savefig(tmp, dpi=120, format="png")
  finally:
    plt.close(figure)


def main(argv: list[str]) -> int:
  """Draws the picture (absl main); returns the exit status."""
  del argv  # no positional arguments (the builder checks)
  if _DATASET.value:
    from jaxsc.data.dataset import DatasetError
    try:
      scene = _from_dataset(_DATASET.value, _VIEW.value)
    except DatasetError as e:
      print(f"error: --dataset: {e}", file=sys.stderr)
      return 1
  else:
    scene = _from_mug(_SEED.value, _AZIMUTH.value, _ELEVATION.value)
  say = (lambda *a: None) if COMMAND.quiet.value else print
  if scene["status"] != "ok":
    say(f"note: this view has no uncertain region ({scene['status']})")
  try:
    draw(scene, _OUTPUT.value)
  except OSError as err:
    print(f"error: cannot write {_OUTPUT.value} ({err})", file=sys.stderr)
    return 1
  say(f"wrote {_OUTPUT.value}")
  return 0


def run(argv: list[str]) -> None:
  """Entry point used by `jaxsc.cli.main`."""
  COMMAND.run(main, argv)


if __name__ == "__main__":
  run([COMMAND.program] + sys.argv[1:])
