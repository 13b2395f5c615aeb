"""`jaxsc figure`: a view with a hidden handle and its uncertain region.

  jaxsc figure --output=uncertain.png [--seed=1 --azimuth=180]
  jaxsc figure --output=uncertain.png --dataset=data/mugs --view=17

Like the paper's Fig. 1: the input points, the true (hidden) handle and the
ground-truth uncertain region, seen from above and from the side, in the
gravity-aligned frame (x: away from the camera, z: up; millimetres about
the input's centre). Without `--dataset` a procedural mug is rendered and
labelled on the spot.
"""

from __future__ import annotations

import numpy as np
from absl import app, flags

from jaxsc import atomic

_OUTPUT = flags.DEFINE_string("output", None, "PNG file to write")
_SEED = flags.DEFINE_integer("seed", 1, "procedural mug seed")
_AZIMUTH = flags.DEFINE_float(
  "azimuth", 180.0, "camera azimuth from the handle, degrees (180: the "
  "handle is behind the body)")
_ELEVATION = flags.DEFINE_float("elevation", 25.0, "camera elevation, deg")
_DATASET = flags.DEFINE_string("dataset", None,
                               "draw a stored view of this dataset instead")
_VIEW = flags.DEFINE_integer("view", None, "global view index (--dataset); "
                             "default: the first view with a region")


def _from_mug(seed: int, azimuth: float, elevation: float) -> dict:
  """Renders and labels one view of a procedural mug."""
  from jaxsc.data import queries, uncertain, views
  from jaxsc.shapes import mugs

  shape = mugs.make_mug(seed)
  if shape.handle_mesh is None:
    raise app.UsageError(f"--seed={seed}: this mug has no handle")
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
  if index is None:
    index = next((i for i in range(ds.num_objects * ds.views_per_object)
                  if ds.view(i).status == "ok"), None)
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


def main(argv: list[str]) -> None:
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  if not _OUTPUT.value:
    raise app.UsageError("--output is required")
  if _DATASET.value:
    from jaxsc.data.dataset import DatasetError
    try:
      scene = _from_dataset(_DATASET.value, _VIEW.value)
    except DatasetError as e:
      raise app.UsageError(str(e)) from e
  else:
    scene = _from_mug(_SEED.value, _AZIMUTH.value, _ELEVATION.value)
  if scene["status"] != "ok":
    print(f"note: this view has no uncertain region ({scene['status']})")
  draw(scene, _OUTPUT.value)
  print(f"wrote {_OUTPUT.value}")


def run(argv: list[str] | None = None) -> None:
  """Entry point used by `jaxsc figure`."""
  app.run(main, argv=argv)


if __name__ == "__main__":
  run()
