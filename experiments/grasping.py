"""What the uncertain region is worth downstream: grasps judged on the truth.

  python experiments/grasping.py --data=data/vessels \
      --output=docs/grasping_results.md --figure=docs/grasping_examples.png

For every test view of a dataset made by `jaxsc data --family vessels`
(hidden-handle views, visible-handle views and handle-less objects), plan
`--grasps` K grasps with `jaxsc.grasping` and judge each against the
ground-truth solid, hidden handle included (`grasping.evaluate_grasps`:
success, or failure by kind: handle, collision, no_contact). Planners:

  <method>, avoid uncertain  on the method's completion (its occupied mesh),
                             the hand kept out of the occupied and the
                             uncertain region, the points and the table
                             (`CompletionResult.grasps(avoid="uncertain")`);
  <method>, no region        the same completion, the uncertain region
                             ignored: a completion without any region;
  points (convex hull)       no completion: grasps on the convex hull of
                             the input points, the hand kept out of the
                             hull, the points and the table: the closed
                             solid the points alone imply;
  points (dilated)           no completion: the points' occupancy grown by
                             a ball of `--dilation` (5 mm), meshed: a shell
                             over what the camera saw, so its grasps close
                             on seen walls and rims (or across the shell,
                             one finger behind the seen surface), the hand
                             kept out of the shell and the table;
  ground truth               on the true mesh, kept out of the true solid
                             (upper bound).

Methods: trinary (3-class model), gradient (binary model + gradient
rule), dropout (MC-dropout voxel net) and vae (PSSNet-style VAE), from
the committed models unless `--<method>_model` names another; each at its
default operating point.
Everything is in the gravity-aligned frame of each view, metres, with the
table at the object's true bottom (a robot knows its table). Inputs carry
Algorithm 1's noise as in `jaxsc evaluate`. Rates are over all grasps of a
group; the 95 % intervals bootstrap the views (`--bootstrap` resamples).
Writes a markdown table (`--output`), a JSON beside it and a figure of
typical successes and handle collisions (`--figure`).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import matplotlib

matplotlib.use("Agg")  # headless; set here, never in the library

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import trimesh  # noqa: E402

KINDS = ("hidden", "visible", "none")
OUTCOMES = ("success", "handle", "collision", "no_contact")
METHODS = ("trinary", "gradient", "dropout", "vae")


def _shapes(root: str):
  """object index -> (canonical mesh, canonical handle mesh or None)."""
  from jaxsc.data import dataset as dataset_lib
  from jaxsc.data import objects

  sources = dataset_lib.read_manifest(root)["sources"]
  cache = {}

  def get(obj: int):
    if obj not in cache:
      shape = objects.make_shape(sources[obj])
      cache.clear()  # a split lists an object's views together
      cache[obj] = (shape.mesh, shape.handle_mesh)
    return cache[obj]

  return get


def _moved(mesh, transform):
  if mesh is None:
    return None
  out = mesh.copy()
  out.apply_transform(transform)
  return out


def _net_to_gravity(element) -> np.ndarray:
  out = np.diag([float(element["scale"])] * 3 + [1.0])
  out[:3, 3] = element["center"]
  return out


def _completion(model, settings, grids, i, element):
  """The `CompletionResult` of view `i` of a batch, gravity frame, metres."""
  from jaxsc.completion import grids as grids_lib
  from jaxsc.completion import result as result_lib

  occupied, uncertain = grids.occupied[i], grids.uncertain[i]
  fields = grids.fields
  labels = np.where(occupied >= fields.occupied_level, 1, np.where(
    uncertain >= fields.uncertain_level, 2, 0)).astype(np.uint8)
  affine = _net_to_gravity(element)
  occupied_mesh, uncertain_mesh = grids_lib.region_meshes(
    occupied, uncertain, fields, settings, padding=model.padding,
    affine=affine)
  points = _gravity_points(element)
  return result_lib.CompletionResult(
    source=f"view_{int(element['view'])}", occupied_surface=occupied_mesh,
    uncertain_surface=uncertain_mesh, uncertain_points=np.zeros((0, 3)),
    points=points, labels=labels,
    occupied_field=occupied.astype(np.float32),
    uncertain_field=uncertain.astype(np.float32),
    grid_bounds=result_lib.grid_bounds(model.padding),
    net_to_output=affine, center=np.asarray(element["center"]),
    scale=float(element["scale"]), camera_to_gravity=np.eye(4),
    method=settings.method, threshold=settings.threshold,
    uncertain_threshold=settings.uncertain_threshold, model=model.describe(),
    frame="gravity-aligned", frame_source="dataset", units="m")


def _gravity_points(element) -> np.ndarray:
  net = np.asarray(element["points"])[np.asarray(element["mask"], bool)]
  affine = _net_to_gravity(element)
  return net @ affine[:3, :3].T + affine[:3, 3]


def _plan_on_mesh(mesh, points, table, args, seed):
  """Grasps on a closed mesh, kept out of it, the points and the table."""
  from jaxsc import grasping

  grid = grasping.RegionGrid.from_meshes({"occupied": mesh}, args.voxel,
                                         oracle_resolution=96)
  return grasping.plan_grasps(
    mesh, grasping.Gripper(), args.grasps, rng=np.random.default_rng(seed),
    grid=grid, points=points, table_height=table,
    avoid=("occupied", "points", "table"), num_samples=args.samples).grasps


def _plan_on_dilation(points, table, args, seed):
  """Grasps on the points grown by a ball (the module docstring)."""
  import scipy.ndimage

  from jaxsc import grasping
  from jaxsc.completion import lookup
  from jaxsc.meshing import marching

  margin = args.dilation + 2 * args.voxel
  lo, hi = points.min(0) - margin, points.max(0) + margin
  side = float((hi - lo).max())
  res = int(np.ceil(side / args.voxel))
  # A cube grid of side `side` around the points, as a result's grid with
  # padding 0: voxel centres of `VoxelGrid(res, 0.0)` scaled to metres.
  affine = np.diag([side] * 3 + [1.0])
  affine[:3, 3] = 0.5 * (lo + hi)
  to_frame = lookup.index_to_output(np.array([[-0.5] * 3, [0.5] * 3]), res,
                                    affine)
  index = np.rint((points - to_frame[:3, 3]) / (side / res)).astype(int)
  seeds = np.zeros((res,) * 3, bool)
  seeds[tuple(np.clip(index, 0, res - 1).T)] = True
  inside = scipy.ndimage.distance_transform_edt(
    ~seeds, sampling=side / res) <= args.dilation
  mesh = marching.extract_mesh(np.where(inside, 1.0, -1.0), 0.0,
                               padding=0.0, affine=affine)
  grid = grasping.RegionGrid.from_labels(inside.astype(np.uint8), to_frame,
                                         {"occupied": (1,)})
  return grasping.plan_grasps(
    mesh, grasping.Gripper(), args.grasps, rng=np.random.default_rng(seed),
    grid=grid, table_height=table, avoid=("occupied", "table"),
    num_samples=args.samples).grasps


def _judge(truth, grasps, table):
  from jaxsc import grasping

  return grasping.evaluate_grasps(truth, grasping.Gripper(), grasps.poses,
                                  grasps.widths, table_height=table).failure


def _row(element, kind, planner, failure) -> dict:
  failure = np.asarray(failure, str)
  counts = {"success": int((failure == "").sum())}
  counts.update({k: int((failure == k).sum()) for k in OUTCOMES[1:]})
  return {"view": int(element["view"]), "object": int(element["object"]),
          "handle_view": kind, "planner": planner, "grasps": len(failure),
          "top1_success": bool(len(failure) and failure[0] == ""), **counts}


def run(args) -> tuple[list[dict], list[dict]]:
  """Every planner on every selected view: rows and figure examples."""
  from jaxsc import completion, grasping
  from jaxsc.completion import methods as methods_lib
  from jaxsc.evaluation import views

  shapes = _shapes(args.data)
  rows, examples = [], []
  for m, method in enumerate(args.methods):
    name = getattr(args, f"{method}_model") or methods_lib.get(method).model
    model = completion.load_model(name)
    settings = model.settings(method=method, resolution=args.resolution,
                              seed=args.seed)
    config = views.pipeline_config(model, seed=args.seed)
    for batch in views.view_batches(args.data, args.protocol, args.split,
                                    config, max_views=args.max_views,
                                    batch_size=args.batch_size):
      grids = model.region_grids(batch.cloud, settings)
      for i, element in enumerate(batch.elements):
        clock = time.perf_counter()
        kind = views.handle_view(element)
        mesh, handle = shapes(int(element["object"]))
        to_gravity = np.asarray(element["object_to_gravity"])
        true_mesh = _moved(mesh, to_gravity)
        truth = grasping.GroundTruth(true_mesh, _moved(handle, to_gravity))
        table = float(true_mesh.bounds[0, 2])
        seed = args.seed + int(element["view"])
        planned = {}
        result = _completion(model, settings, grids, i, element)
        for avoid in ("uncertain", "none"):
          planned[f"{method}/{avoid}"] = result.grasps(
            args.grasps, avoid=avoid, table_height=table, seed=seed,
            num_samples=args.samples).grasps
        points = result.points
        if m == 0:  # the baselines do not depend on the method
          planned["points"] = _plan_on_mesh(
            trimesh.convex.convex_hull(points), points, table, args, seed)
          planned["dilated"] = _plan_on_dilation(points, table, args,
                                                 seed)
          planned["truth"] = _plan_on_mesh(true_mesh, points, table, args,
                                           seed)
        for planner, grasps in planned.items():
          failure = _judge(truth, grasps, table)
          rows.append(_row(element, kind, planner, failure))
          _keep_examples(examples, planner, kind, failure, grasps,
                         true_mesh, truth.handle_mesh, points)
        if not args.quiet:
          print(f"{method} view {int(element['view'])} ({kind}): "
                f"{time.perf_counter() - clock:.1f} s", flush=True)
  return rows, examples


def _keep_examples(examples, planner, kind, failure, grasps, mesh, handle,
                   points, per_kind: int = 2) -> None:
  """The first few successes and handle collisions of each kind of view."""
  for outcome, code in (("success", ""), ("handle", "handle")):
    have = sum(e["outcome"] == outcome and e["kind"] == kind
               for e in examples)
    hits = np.flatnonzero(np.asarray(failure) == code)
    if have < per_kind and len(hits) and planner not in ("truth",):
      j = int(hits[0])
      examples.append({"outcome": outcome, "kind": kind, "planner": planner,
                       "pose": grasps.poses[j], "width": grasps.widths[j],
                       "mesh": mesh, "handle": handle, "points": points})


def _bootstrap(rows, key, resamples, rng) -> tuple[float, float, float]:
  """Rate of `key` per grasp over rows, with a 95 % view bootstrap."""
  hits = np.array([r[key] for r in rows], float)
  total = np.array([r["grasps"] for r in rows], float)
  if total.sum() == 0:
    return float("nan"), float("nan"), float("nan")
  rate = hits.sum() / total.sum()
  index = rng.integers(0, len(rows), (resamples, len(rows)))
  sums = total[index].sum(1)
  samples = hits[index].sum(1)[sums > 0] / sums[sums > 0]
  lo, hi = np.percentile(samples, [2.5, 97.5])
  return float(rate), float(lo), float(hi)


def summarise(rows, resamples: int, seed: int) -> dict:
  """planner -> view kind ("all" too) -> rates with intervals."""
  rng = np.random.default_rng(seed)
  out = {}
  for planner in dict.fromkeys(r["planner"] for r in rows):
    out[planner] = {}
    for kind in (*KINDS, "all"):
      group = [r for r in rows if r["planner"] == planner
               and (kind == "all" or r["handle_view"] == kind)]
      if not group:
        continue
      entry = {"views": len(group), "grasps": sum(r["grasps"] for r in group),
               "views_without_grasps": sum(r["grasps"] == 0 for r in group),
               "top1_success": float(np.mean([r["top1_success"]
                                              for r in group]))}
      for outcome in OUTCOMES:
        entry[outcome] = _bootstrap(group, outcome, resamples, rng)
      out[planner][kind] = entry
  return out


_NAMES = {"points": "points (convex hull)", "dilated": "points (dilated)",
          "truth": "ground truth"}


def _label(planner: str) -> str:
  if planner in _NAMES:
    return _NAMES[planner]
  method, avoid = planner.split("/")
  return f"{method}, " + ("avoid uncertain" if avoid == "uncertain"
                          else "no region")


def _cell(value) -> str:
  rate, lo, hi = value
  if rate != rate:
    return "-"
  return f"{100 * rate:.1f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def markdown(summary, args) -> str:
  lines = ["# Downstream experiment: grasps judged on the true solid", "",
           f"Generated by `python experiments/grasping.py --data="
           f"{args.data} --max_views={args.max_views} --grasps={args.grasps}"
           f" --resolution={args.resolution}` ({args.protocol} protocol, "
           f"{args.split} split). Per planner and view kind: views, grasps "
           "judged (K per view at most), success, hidden-part (handle) "
           "collision, other collision and no-contact rates in percent of "
           "the grasps with 95 % view-bootstrap intervals, and the success "
           "of each view's best grasp (top-1). See docs/grasping.md for "
           "the planners and the success criterion.", ""]
  for kind in (*KINDS, "all"):
    title = {"hidden": "Hidden-handle views", "visible":
             "Visible-handle views", "none": "Handle-less objects",
             "all": "All views"}[kind]
    lines += [f"## {title}", "",
              "| planner | views | grasps | success | handle | collision "
              "| no contact | top-1 success |", "|---|---|---|---|---|---|---|"
              "---|"]
    for planner, kinds in summary.items():
      if kind not in kinds:
        continue
      e = kinds[kind]
      lines.append(f"| {_label(planner)} | {e['views']} | {e['grasps']} | "
                   + " | ".join(_cell(e[o]) for o in OUTCOMES)
                   + f" | {100 * e['top1_success']:.0f} |")
    lines.append("")
  return "\n".join(lines)


def _shade(normals: np.ndarray) -> np.ndarray:
  """`(h, w, 1)` Lambert shading of camera-facing normals."""
  return 0.35 + 0.65 * np.abs(normals[..., 2:3])


def figure(examples, path: pathlib.Path) -> None:
  """Typical successes (green hand) and handle collisions (red hand)."""
  from jaxsc import grasping
  from jaxsc.geometry import cameras
  from jaxsc.render import raycast

  chosen = ([e for e in examples if e["outcome"] == "success"][:3]
            + [e for e in examples if e["outcome"] == "handle"][:3])
  if not chosen:
    return
  size = 240
  fig, axes = plt.subplots(1, len(chosen), figsize=(2.6 * len(chosen), 3.0),
                           squeeze=False)
  for ax, e in zip(axes[0], chosen, strict=True):
    hand = grasping.Gripper().mesh(e["pose"], e["width"])
    centre = e["mesh"].bounds.mean(0)
    radius = 0.6 * float(np.linalg.norm(e["mesh"].extents)) + 0.05
    eye = centre + 3.0 * radius * np.array([0.55, -0.65, 0.5])
    focal = 0.5 * size * 3.0 / 1.1
    intrinsics = cameras.Intrinsics(focal, focal, (size - 1) / 2,
                                    (size - 1) / 2, size, size)
    extrinsic = cameras.look_at(eye, centre)
    # The handle first: where its surface is the object's, ties go to it.
    parts = [(e["handle"], (0.55, 0.4, 0.2)), (e["mesh"], (0.75,) * 3)]
    parts = [(m, c) for m, c in parts if m is not None]
    stacked, source = raycast.composite(
      [raycast.Renderer(m).render(intrinsics, extrinsic) for m, _ in parts])
    colours = np.array([c for _, c in parts])
    image = np.ones((size, size, 3))
    hit = stacked.hit
    image[hit] = colours[source[hit]] * _shade(stacked.normals)[hit]
    # The hand translucent over the object, so that both show.
    drawn = raycast.Renderer(hand).render(intrinsics, extrinsic)
    over = drawn.hit & (~hit | (drawn.depth < stacked.depth))
    colour = np.array((0.2, 0.7, 0.25) if e["outcome"] == "success"
                      else (0.85, 0.1, 0.1))
    image[over] = (0.45 * image[over]
                   + 0.55 * (colour * _shade(drawn.normals))[over])
    ax.imshow(np.clip(image, 0, 1))
    ax.set_title(f"{e['outcome']}: {_label(e['planner'])}\n"
                 f"({e['kind']} handle)", fontsize=7)
    ax.set_axis_off()
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--data", required=True)
  parser.add_argument("--protocol", default="instance")
  parser.add_argument("--split", default="test")
  parser.add_argument("--methods", default=",".join(METHODS))
  for method in METHODS:
    parser.add_argument(f"--{method}_model", default=None,
                        help=f"model of {method}; default the committed one")
  parser.add_argument("--max_views", type=int, default=120)
  parser.add_argument("--grasps", type=int, default=10, help="K per view")
  parser.add_argument("--samples", type=int, default=1000,
                      help="surface samples of the grasp sampler")
  parser.add_argument("--resolution", type=int, default=128)
  parser.add_argument("--voxel", type=float, default=0.003,
                      help="voxel side (m) of the baselines' solid grids")
  parser.add_argument("--dilation", type=float, default=0.005,
                      help="ball radius (m) of the dilated-points baseline")
  parser.add_argument("--batch_size", type=int, default=4)
  parser.add_argument("--bootstrap", type=int, default=2000)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--output", default="docs/grasping_results.md")
  parser.add_argument("--figure", default="docs/grasping_examples.png")
  parser.add_argument("--quiet", action="store_true")
  args = parser.parse_args()
  args.methods = [m for m in args.methods.split(",") if m]
  unknown = sorted(set(args.methods) - set(METHODS))
  if unknown:
    parser.error(f"--methods: unknown {unknown}; choose from {METHODS}")
  rows, examples = run(args)
  summary = summarise(rows, args.bootstrap, args.seed)
  output = pathlib.Path(args.output)
  output.parent.mkdir(parents=True, exist_ok=True)
  output.with_suffix(".json").write_text(json.dumps(
    {"args": {k: v for k, v in vars(args).items()}, "summary": summary,
     "views": rows}, indent=1) + "\n")
  output.write_text(markdown(summary, args))
  figure(examples, pathlib.Path(args.figure))


if __name__ == "__main__":
  main()
