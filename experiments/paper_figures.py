r"""The paper's figures: threshold sweeps, the uncertainty slice, a gallery.

  python experiments/paper_figures.py sweeps --output=docs/paper \
      --sweep=trinary=runs/sweep_trinary --sweep=gradient=runs/sweep_binary \
      --sweep=dropout=runs/sweep_dropout --sweep=vae=runs/sweep_vae
  python experiments/paper_figures.py slice --output=docs/paper \
      --dataset=data/vessels --protocol=instance --split=test \
      --model=trinary --method=trinary --model=binary --method=gradient \
      --model=dropout --method=dropout --model=vae --method=vae
  python experiments/paper_figures.py qualitative --output=docs/paper \
      --dataset=data/vessels --protocol=instance --split=test \
      --model=trinary --method=trinary --model=binary --method=gradient \
      --model=dropout --method=dropout --model=vae --method=vae

`sweeps` (docs/paper/sweeps.png): per method, the occupied IoU against tau
and the uncertain IoU against tau_u at the chosen tau, from the sweep.csv
and sweep.json that `jaxsc sweep --output=FOLDER` wrote; the chosen `iou`
pair and the `safe` pair are marked (the paper's Fig. "hyper").

`slice` (docs/paper/slice.png): one hidden-handle test view (the first
with a true uncertain region, or `--view`), cut by the vertical plane
through the body's axis and the handle (gravity-aligned frame, z up;
millimetres about the axis, s towards the handle). Per method the quantity
its rule thresholds: trinary p(uncertain), gradient |grad| of the occupancy
(of the logit or probability, as the model's sidecar says), dropout and
vae the variance of the sampled p(occupied); over it the predicted
occupied boundary (white, at tau) and uncertain region (magenta, dashed),
the true object's cut (black), the true uncertain region (red, rebuilt
the way the labels were made, `evaluation.uncertain_truth`) and the
input points within `--band` of the plane (cyan).

`qualitative` (docs/paper/qualitative.png): one row per test view (hidden
and visible handles mixed, or `--views`), columns: the input cloud, the
ground truth (mesh grey, uncertain region red) and each method's
completion (occupied grey, uncertain red), ray-cast by
`completion.preview.draw` from behind-left of the input camera.

Models are committed names (`jaxsc/assets/models/`) or .npz paths, each
at its default operating point unless `--operating_point`; inputs carry
Algorithm 1's noise, as in `jaxsc evaluate`. Nothing here reads the
ground truth to complete a view.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxsc import atomic

_TITLES = {"trinary": "trinary: p(uncertain)",
           "gradient": "gradient: |grad occupancy|",
           "dropout": "dropout: variance", "vae": "vae: variance"}


def _figure(width: float, height: float) -> Figure:
  # The object API with its own Agg canvas: headless, pyplot untouched.
  fig = Figure(figsize=(width, height))
  FigureCanvasAgg(fig)
  return fig


def _save(fig: Figure, path: pathlib.Path) -> pathlib.Path:
  path.parent.mkdir(parents=True, exist_ok=True)
  with atomic.replacing(path) as tmp:
    fig.savefig(tmp, dpi=120, format="png")
  return path


# --- sweeps -----------------------------------------------------------------

def read_choice(folder: pathlib.Path) -> dict:
  """The chosen pairs of a `jaxsc sweep` folder's sweep.json.

  Returns:
    `{"iou": (tau, tau_u), "safe": (tau, tau_u)}` (no "safe" where the
    sweep had no hidden handle; tau_u NaN where none was defined), plus
    the json itself under "json".
  """
  path = folder / "sweep.json"

  def pair(entry):
    tau_u = entry.get("uncertain_threshold")  # None: no view defined one
    return (float(entry["threshold"]),
            float("nan") if tau_u is None else float(tau_u))

  try:
    data = json.loads(path.read_text())
    out = {"iou": pair(data)}
    if data.get("safe"):
      out["safe"] = pair(data["safe"])
  except (OSError, ValueError, KeyError, TypeError) as err:
    raise ValueError(f"{path}: not a `jaxsc sweep` result ({err})") from None
  return {**out, "json": data}


def sweeps_figure(entries: list[tuple[str, pathlib.Path]]) -> Figure:
  """One panel per `(method, sweep folder)`: IoU against threshold."""
  from jaxsc.evaluation import thresholds

  fig = _figure(4.2 * len(entries), 3.6)
  for k, (method, folder) in enumerate(entries):
    ax = fig.add_subplot(1, len(entries), k + 1)
    sweep = thresholds.read_sweep_csv(folder / "sweep.csv")
    choice = read_choice(folder)
    data = choice.pop("json")
    thresholds.draw_sweep(ax, sweep, tau=choice["iou"][0], marks=choice)
    ious = [data.get(key) for key in ("occupied_iou", "uncertain_iou")]
    ax.set_title(f"{method}: IoU occupied {_pct(ious[0])}, uncertain "
                 f"{_pct(ious[1])}", fontsize=9)
  fig.tight_layout()
  return fig


def _pct(value) -> str:
  return "-" if value is None else f"{100 * value:.1f} %"


# --- views of a split -------------------------------------------------------

def _models(args) -> list[tuple[str, object, object]]:
  """`(method, model, settings)` of each `--model` / `--method`."""
  from jaxsc import completion

  if args.method and len(args.method) != len(args.model):
    raise SystemExit(f"error: give one --method per --model, got "
                     f"{len(args.method)} for {len(args.model)}")
  out = []
  for k, name in enumerate(args.model):
    model = completion.load_model(name)
    settings = model.settings(
      method=args.method[k] if args.method else None,
      resolution=args.resolution, seed=args.seed,
      operating_point=args.operating_point)
    out.append((settings.method, model, settings))
  return out


def _dataset(args, model):
  from jaxsc.data import pipeline
  from jaxsc.evaluation import views

  return pipeline.evaluation_dataset(
    args.dataset, views.protocol_name(args.protocol), args.split,
    views.pipeline_config(model, seed=args.seed))


def _kind(record, handle) -> str:
  """"hidden" (a true uncertain region), "visible" (a seen handle) or
  "other", of a stored `ViewRecord` and its object's handle queries."""
  if handle is None or not handle.any():
    return "other"  # handle-less objects are "handle_visible" too
  if record.status == "handle_visible":
    return "visible"
  return "hidden" if record.status == "ok" and record.uncertain.any() else (
    "other")


def pick_views(args, wanted: list[str], chosen: list[int] | None = None
               ) -> list[int]:
  """Positions in the split of views of the `wanted` kinds.

  Args:
    args: `--dataset`, `--protocol`, `--split`.
    wanted: a kind (`_kind`) per view to pick; a kind the split lacks is
      replaced by the next view of any kind.
    chosen: global view indices to take instead (`--view`, `--views`).

  Returns:
    Positions into the split's `evaluation_dataset`, distinct objects
    first where the split has them.
  """
  from jaxsc.data import dataset as dataset_lib
  from jaxsc.evaluation import views

  dataset = dataset_lib.Dataset(args.dataset)
  indices = [int(i) for i in dataset.split(
    views.protocol_name(args.protocol), args.split)]
  if chosen:
    missing = sorted(set(chosen) - set(indices))
    if missing:
      raise SystemExit(f"error: views {missing} are not in the "
                       f"{args.protocol} {args.split} split of "
                       f"{args.dataset}")
    return [indices.index(v) for v in chosen]
  records = [dataset.view(i) for i in indices]
  handles = {r.object_index: dataset.object(r.object_index).handle
             for r in records}
  kinds = [_kind(r, handles[r.object_index]) for r in records]
  picked: list = [None] * len(wanted)
  for distinct in (True, False):
    seen = {records[p].object_index for p in picked if p is not None}
    for p, record in enumerate(records):
      free = [k for k, want in enumerate(wanted)
              if picked[k] is None and want == kinds[p]]
      if free and p not in picked and not (
          distinct and record.object_index in seen):
        picked[free[0]] = p
        seen.add(record.object_index)
  rest = iter(p for p in range(len(records)) if p not in picked)
  picked = [next(rest, None) if p is None else p for p in picked]
  if not picked or picked[0] is None:
    raise SystemExit(f"error: {args.dataset} has no {wanted[0]}-handle view "
                     f"in the {args.protocol} {args.split} split")
  return [p for p in picked if p is not None]


def _cloud(elements):
  from jaxsc.types import PointCloud

  return PointCloud(points=np.stack([e["points"] for e in elements]),
                    mask=np.stack([e["mask"] for e in elements]))


# --- slice ------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Plane:
  """A vertical plane in the gravity frame, metres.

  Attributes:
    origin: `(3,)` on the body axis, at the object's mid-height.
    u: `(3,)` unit, horizontal, towards the handle.
    v: `(3,)` unit, along the body axis (up).
    centre: `(2,)` in-plane `(s, t)` of the square drawn, around the
      object's cut.
    half: half the side of that square.
  """

  origin: np.ndarray
  u: np.ndarray
  v: np.ndarray
  centre: np.ndarray
  half: float

  @property
  def normal(self) -> np.ndarray:
    return np.cross(self.u, self.v)

  def grid(self, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """`(r, r, 3)` gravity points of the square (rows up), `(2, r)` its
    `s` and `t` axes."""
    axes = (self.centre[:, None]
            + np.linspace(-self.half, self.half, resolution)[None])
    t, s = np.meshgrid(axes[1], axes[0], indexing="ij")
    return (self.origin + s[..., None] * self.u
            + t[..., None] * self.v), axes

  def coords(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(k, 2)` in-plane `(s, t)` and `(k,)` signed distance of points."""
    rel = np.asarray(points, np.float64) - self.origin
    return rel @ np.stack([self.u, self.v], 1), rel @ self.normal


def handle_plane(shape, object_to_gravity: np.ndarray) -> Plane:
  """The plane through the body axis and the handle's centroid.

  Args:
    shape: the `Shape` (canonical frame), with a handle.
    object_to_gravity: `(4, 4)` canonical -> gravity-aligned frame.
  """
  from jaxsc.geometry import cameras

  if shape.handle_mesh is None:
    raise ValueError(f"{shape.name} has no handle to cut through")
  move = np.asarray(object_to_gravity, np.float64)

  def at(points):
    return cameras.apply_transform(move, np.atleast_2d(points))[0]

  axis_point = at(shape.axis_point)
  up = move[:3, :3] @ shape.axis_dir
  up /= np.linalg.norm(up)
  vertices = cameras.apply_transform(move, shape.mesh.vertices)
  centre = 0.5 * (vertices.min(0) + vertices.max(0))
  origin = axis_point + up * ((centre - axis_point) @ up)
  towards = at(shape.handle_mesh.centroid) - origin
  towards -= (towards @ up) * up
  towards /= np.linalg.norm(towards)
  # The square around the object's footprint in the plane, handle too.
  st = (vertices - origin) @ np.stack([towards, up], 1)
  lo, hi = st.min(0), st.max(0)
  return Plane(origin, towards, up, 0.5 * (lo + hi),
               0.58 * float((hi - lo).max()))


def true_region_on(plane_points, element, truth) -> np.ndarray:
  """`(...)` true uncertain region (0..1, trilinear) at gravity points."""
  import scipy.ndimage

  from jaxsc.geometry import cameras

  region, grid, centre = truth.canonical_region(int(element["view"]))
  to_canonical = np.linalg.inv(np.asarray(element["object_to_gravity"]))
  canonical = cameras.apply_transform(to_canonical,
                                      plane_points.reshape(-1, 3))
  axis = grid.axis().astype(np.float64)
  index = (canonical - centre - axis[0]) / (axis[1] - axis[0])
  values = scipy.ndimage.map_coordinates(region.astype(np.float32), index.T,
                                         order=1, cval=0.0)
  return values.reshape(plane_points.shape[:-1])


def slice_fields(model, settings, element, points):
  """A method's rule quantity and regions at gravity-frame points.

  Args:
    model: the model; settings: its `Settings`.
    element: the view (this model's `evaluation_dataset` element).
    points: `(r, r, 3)` gravity-frame points.

  Returns:
    `(quantity, occupied, uncertain)`, each `(r, r)`: the rule's second
    input (`Method.point_inputs`), NaN outside the net cube, and the
    rule's regions at the settings' thresholds.
  """
  from jaxsc.completion import methods
  from jaxsc.evaluation import views
  from jaxsc.geometry import frames

  net = frames.to_net(points.reshape(1, -1, 3), element["center"],
                      element["scale"]).astype(np.float32)
  encoded = model.encode_views(_cloud([element]), settings)
  outputs = views.query_outputs(model, encoded.fields, encoded.state, net)
  description = methods.get(settings.method)
  quantity = np.asarray(description.point_inputs(outputs)[1], np.float64)
  regions = description.regions(outputs, settings.threshold,
                                settings.uncertain_threshold,
                                encoded.reference)
  inside = (np.abs(net) <= 0.5 * (1 + model.padding)).all(-1)
  shape = points.shape[:-1]
  return (np.where(inside, quantity, np.nan).reshape(shape),
          np.asarray(regions.occupied).reshape(shape),
          np.asarray(regions.uncertain).reshape(shape))


def slice_figure(args, models) -> tuple[Figure, dict]:
  """The slice figure (module docstring) and what it drew."""
  import trimesh
  from matplotlib.collections import LineCollection

  from jaxsc.data import dataset as dataset_lib
  from jaxsc.data import objects
  from jaxsc.evaluation import uncertain_truth
  from jaxsc.geometry import cameras, frames

  datasets = [_dataset(args, model) for _, model, _ in models]
  position = pick_views(args, ["hidden"],
                        None if args.view is None else [args.view])[0]
  elements = [ds[position] for ds in datasets]
  first = elements[0]
  source = dataset_lib.read_manifest(args.dataset)["sources"][
    int(first["object"])]
  shape = objects.make_shape(source)
  to_gravity = np.asarray(first["object_to_gravity"])
  plane = handle_plane(shape, to_gravity)
  points, axes = plane.grid(args.slice_resolution)
  mm = 1000 * axes
  extent = (mm[0, 0], mm[0, -1], mm[1, 0], mm[1, -1])
  truth = uncertain_truth.UncertainTruth(args.dataset, args.truth_cells)
  region = true_region_on(points, first, truth)
  mesh = shape.mesh.copy().apply_transform(to_gravity)
  cut = trimesh.intersections.mesh_plane(mesh, plane.normal, plane.origin)
  cut = 1000 * np.stack([plane.coords(s)[0] for s in cut]) if len(cut) else (
    np.zeros((0, 2, 2)))
  cloud = frames.from_net(first["points"][first["mask"]], first["center"],
                          first["scale"])
  st, distance = plane.coords(cloud)
  near = 1000 * st[np.abs(distance) <= args.band]
  fig = _figure(3.6 * len(models), 3.9)
  for k, ((method, model, settings), element) in enumerate(
      zip(models, elements, strict=True)):
    quantity, occupied, uncertain = slice_fields(model, settings, element,
                                                 points)
    ax = fig.add_subplot(1, len(models), k + 1)
    # The 99th percentile tops the scale: the gradient peaks sharply on
    # the surface, and would leave the rest of the slice dark.
    image = ax.imshow(quantity, origin="lower", extent=extent,
                      cmap="viridis", vmin=0.0,
                      vmax=float(np.nanpercentile(quantity, 99)) or None)
    fig.colorbar(image, ax=ax, fraction=0.046, pad=0.03)
    for field, colour, style in ((occupied, "white", "-"),
                                 (uncertain, "magenta", "--"),
                                 (region, "red", "-")):
      if np.ptp(np.asarray(field, float)) > 0:
        ax.contour(mm[0], mm[1], np.asarray(field, float), [0.5], colors=colour,
                   linestyles=style, linewidths=1.0)
    ax.add_collection(LineCollection(cut, colors="black", linewidths=0.8))
    ax.scatter(near[:, 0], near[:, 1], s=2, c="cyan", linewidths=0)
    tau, tau_u = settings.threshold, settings.uncertain_threshold
    ax.set_title(f"{_TITLES[method]}\n{model.name}, tau {tau:.3g}, tau_u "
                 f"{tau_u:.3g}", fontsize=8)
    ax.set_xlabel("s: towards the handle [mm]", fontsize=8)
    if k == 0:
      ax.set_ylabel("z: up [mm]", fontsize=8)
  fig.suptitle(f"view {int(first['view'])} of {args.dataset} "
               f"({shape.name}, hidden handle)\npredicted occupied (white), "
               "uncertain (magenta); true object (black), true uncertain "
               "(red); input points (cyan)", fontsize=8)
  fig.tight_layout()
  handle = cameras.apply_transform(to_gravity, shape.handle_mesh.vertices)
  return fig, {"plane": plane, "view": int(first["view"]),
               "handle": handle, "near": near, "region": region}


# --- qualitative ------------------------------------------------------------

def qualitative_figure(args, models) -> tuple[Figure, list[int]]:
  """The gallery (module docstring) and its global view indices."""
  from jaxsc import completion
  from jaxsc.completion import preview
  from jaxsc.evaluation import uncertain_truth, views
  from jaxsc.render import raycast

  datasets = [_dataset(args, model) for _, model, _ in models]
  wanted = ["hidden", "visible"] * ((args.rows + 1) // 2)
  positions = pick_views(args, wanted[:args.rows], args.views)
  truth = views.GroundTruth(args.dataset)
  region_truth = uncertain_truth.UncertainTruth(args.dataset,
                                                args.truth_cells)
  rows = [datasets[0][p] for p in positions]
  kinds = [views.handle_view(e) for e in rows]
  columns = ["input", "ground truth"] + [
    f"{method} ({model.name})" for method, model, _ in models]
  meshes = [[(None, None), (truth.net_mesh(e), region_truth.net_mesh(
    e, models[0][1].padding))] for e in rows]
  for (_, model, settings), ds in zip(models, datasets, strict=True):
    elements = [ds[p] for p in positions]
    grids = model.region_grids(_cloud(elements), settings)
    for i, (element, base) in enumerate(zip(elements, rows, strict=True)):
      # This model's net frame -> the first model's (the figure's).
      ratio = float(element["scale"]) / float(base["scale"])
      affine = np.diag([ratio] * 3 + [1.0])
      affine[:3, 3] = (np.asarray(element["center"])
                       - np.asarray(base["center"])) / float(base["scale"])
      meshes[i].append(completion.region_meshes(
        grids.occupied[i], grids.uncertain[i], grids.fields, settings,
        padding=model.padding, affine=affine))
  fig = _figure(2.3 * len(columns), 2.4 * len(rows))
  for i, element in enumerate(rows):
    points = element["points"][element["mask"]]
    for j, title in enumerate(columns):
      ax = fig.add_subplot(len(rows), len(columns), i * len(columns) + j + 1)
      renderers = [raycast.Renderer(m) if m is not None and len(m.faces)
                   else None for m in meshes[i][j]]
      image, uv = preview.draw(*renderers, points, args.azimuth,
                               args.elevation)
      ax.imshow(image, interpolation="nearest")
      if j < 2:
        ax.scatter(uv[:, 0], uv[:, 1], s=0.3, c="tab:blue", linewidths=0)
      ax.set_xticks([])
      ax.set_yticks([])
      if i == 0:
        ax.set_title(title, fontsize=8)
      if j == 0:
        ax.set_ylabel(f"view {int(element['view'])}\n({kinds[i]} "
                      "handle)", fontsize=8)
  fig.suptitle("occupied (grey), uncertain (red), input (blue)", fontsize=8)
  fig.tight_layout()
  return fig, [int(e["view"]) for e in rows]


# --- command line -----------------------------------------------------------

def _sweep_entry(text: str) -> tuple[str, pathlib.Path]:
  from jaxsc.completion import methods

  method, sep, folder = text.partition("=")
  if not sep or method not in methods.METHODS:
    raise argparse.ArgumentTypeError(
      f"--sweep={text}: expected METHOD=FOLDER, METHOD one of "
      f"{methods.METHODS}")
  path = pathlib.Path(folder)
  for name in ("sweep.csv", "sweep.json"):
    if not (path / name).is_file():
      raise argparse.ArgumentTypeError(f"--sweep={text}: no {path / name}")
  return method, path


def parser() -> argparse.ArgumentParser:
  """The command line (module docstring)."""
  main = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  sub = main.add_subparsers(dest="figure", required=True)
  sweeps = sub.add_parser("sweeps", help="threshold sweeps per method")
  sweeps.add_argument("--sweep", action="append", type=_sweep_entry,
                      required=True, help="METHOD=FOLDER of `jaxsc sweep`")
  for name, help_ in (("slice", "the uncertainty slice of one view"),
                      ("qualitative", "completions of a few test views")):
    p = sub.add_parser(name, help=help_)
    p.add_argument("--dataset", required=True)
    p.add_argument("--protocol", default="instance")
    p.add_argument("--split", default="test")
    p.add_argument("--model", action="append", required=True,
                   help="committed model name or .npz; repeat per column")
    p.add_argument("--method", action="append", default=[],
                   help="method of each --model (default the model's own)")
    p.add_argument("--operating_point", default=None, help="iou or safe")
    p.add_argument("--resolution", type=int, default=64,
                   help="mesh grid of `qualitative`")
    p.add_argument("--truth_cells", type=int, default=48,
                   help="grid nodes per object size of the true region")
    p.add_argument("--seed", type=int, default=0)
  for p in sub.choices.values():
    p.add_argument("--output", default="docs/paper", help="PNG folder")
  sl, qual = sub.choices["slice"], sub.choices["qualitative"]
  sl.add_argument("--view", type=int, default=None,
                  help="global view index; default the first hidden one")
  sl.add_argument("--slice_resolution", type=int, default=160)
  sl.add_argument("--band", type=float, default=0.004,
                  help="input points within this of the plane (m)")
  qual.add_argument("--rows", type=int, default=4)
  qual.add_argument("--views", type=lambda s: [int(v) for v in s.split(",")],
                    default=None, help="global view indices, comma-separated")
  qual.add_argument("--azimuth", type=float, default=40.0,
                    help="net-frame azimuth (the camera is at 180)")
  qual.add_argument("--elevation", type=float, default=30.0)
  return main


def run(argv: list[str]) -> pathlib.Path:
  """Draws one figure; returns the PNG's path."""
  args = parser().parse_args(argv)
  clock = time.perf_counter()
  out = pathlib.Path(args.output) / f"{args.figure}.png"
  if args.figure == "sweeps":
    fig = sweeps_figure(args.sweep)
  elif args.figure == "slice":
    fig = slice_figure(args, _models(args))[0]
  else:
    fig = qualitative_figure(args, _models(args))[0]
  _save(fig, out)
  print(f"wrote {out} ({time.perf_counter() - clock:.0f} s)")
  return out


if __name__ == "__main__":
  run(sys.argv[1:])
