"""A result's files for a planner, and look-ups of points in its grids.

`labels.npz` (`np.savez_compressed`, plain arrays: `np.load(path,
allow_pickle=False)` reads it):

  labels           `(r, r, r)` uint8: 0 free, 1 occupied, 2 uncertain,
                   indexed `[i, j, k]` (x, y, z of the net-frame grid);
  occupied         `(r, r, r)` float16 p(occupied): the sigmoid of the
                   occupied field, the occupancy logit (trinary: its
                   occupied-vs-rest logit; dropout and VAE: the logit of
                   the mean probability over the samples);
  uncertain        `(r, r, r)` float16 sigmoid of the uncertain field, a
                   *masked* logit (`uncertainty.rules.masked_field`):
                   inside the uncertain region it is the method's
                   `uncertain_meaning` (trinary: p(uncertain); gradient,
                   dropout, VAE: the occupancy probability of their rule's
                   low band), outside it `sigmoid(logit(tau_u) - 0.1)`,
                   just below tau_u; so `uncertain >= tau_u` is the region
                   for every method;
  index_to_output  `(4, 4)` float64: grid index `(i, j, k, 1)` -> output
                   frame point (voxel centres; the caller's units).

`uncertain_points.ply`: the uncertain voxels' centres in the output frame,
binary little-endian, float properties `x y z probability` (`uncertain`
above at that voxel).

`query` interpolates the two fields trilinearly in logits, as marching
cubes does along the grid's edges, so at the occupied mesh's vertices the
occupied probability is tau. Around the grid lies one layer of padding
voxels (logit -1e6, as marching cubes pads it): a region that touches the
grid's outermost voxel centres ends there in a cliff, and beyond the grid
every point is free with probability 0.
"""

from __future__ import annotations

import json
import os
import pathlib
import zipfile
from typing import NamedTuple

import numpy as np

from jaxsc import atomic
from jaxsc.io import clouds
from jaxsc.io.errors import InputError
from jaxsc.meshing import export, marching
from jaxsc.meshing.grid import interpolate
from jaxsc.meshing.mesh import Mesh
from jaxsc.uncertainty import measures

LABELS_FILE = "labels.npz"
POINTS_FILE = "uncertain_points.ply"
_KEYS = ("labels", "occupied", "uncertain", "index_to_output")


class LabelGrids(NamedTuple):
  """The arrays of `labels.npz` (module docstring)."""

  labels: np.ndarray
  occupied: np.ndarray
  uncertain: np.ndarray
  index_to_output: np.ndarray


class PointLabels(NamedTuple):
  """Labels and probabilities at query points.

  Attributes:
    labels: `(n,)` uint8, 0 free, 1 occupied, 2 uncertain.
    occupied: `(n,)` float64 p(occupied).
    uncertain: `(n,)` float64 probability of the uncertain field (module
      docstring: `>= tau_u` exactly where uncertain, unless occupied).
  """

  labels: np.ndarray
  occupied: np.ndarray
  uncertain: np.ndarray


def index_to_output(grid_bounds, resolution: int, net_to_output
                    ) -> np.ndarray:
  """`(4, 4)` map from grid indices `(i, j, k, 1)` to the output frame.

  Args:
    grid_bounds: `(2, 3)` net-frame corners of the grid's cube.
    resolution: voxels per axis, `r`.
    net_to_output: `(4, 4)` net frame -> output frame.

  Returns:
    `net_to_output @ [[s I, lo + s / 2], [0, 1]]`, `s` the voxel side.
  """
  bounds = np.asarray(grid_bounds, np.float64)
  side = (bounds[1] - bounds[0]) / resolution
  to_net = np.eye(4)
  to_net[:3, :3] = np.diag(side)
  to_net[:3, 3] = bounds[0] + side / 2.0
  return np.asarray(net_to_output, np.float64) @ to_net


def query(points, occupied_field, uncertain_field, to_output, tau: float,
          tau_u: float) -> PointLabels:
  """Labels and probabilities at output-frame points (module docstring).

  Args:
    points: `(n, 3)` output-frame points.
    occupied_field: `(r, r, r)` occupied logits.
    uncertain_field: `(r, r, r)` uncertain (masked) logits.
    to_output: `(4, 4)` grid index -> output frame (`index_to_output`).
    tau: occupancy threshold.
    tau_u: uncertainty threshold.

  Returns:
    `PointLabels`: occupied where the occupied logit reaches `logit(tau)`,
    else uncertain where the uncertain one reaches `logit(tau_u)`, as the
    grid's labels are made.
  """
  points = np.asarray(points, np.float64)
  if points.ndim != 2 or points.shape[1] != 3:
    raise ValueError(f"points: expected (n, 3), got shape {points.shape}")
  if not np.isfinite(points).all():
    raise ValueError("points: contains NaN or infinite entries")
  inverse = np.linalg.inv(to_output)
  index = points @ inverse[:3, :3].T + inverse[:3, 3]
  occupied = interpolate(occupied_field, index, marching.PAD_VALUE)
  uncertain = interpolate(uncertain_field, index, marching.PAD_VALUE)
  is_occupied = occupied >= float(measures.logit(tau))
  is_uncertain = ~is_occupied & (uncertain >= float(measures.logit(tau_u)))
  labels = np.where(is_occupied, 1, np.where(is_uncertain, 2, 0))
  return PointLabels(labels.astype(np.uint8), measures.sigmoid(occupied),
                     measures.sigmoid(uncertain))


def write_labels(path: str | os.PathLike, grids: LabelGrids) -> None:
  """Writes `labels.npz` atomically (probabilities as float16)."""
  arrays = dict(labels=np.asarray(grids.labels, np.uint8),
                occupied=np.asarray(grids.occupied, np.float16),
                uncertain=np.asarray(grids.uncertain, np.float16),
                index_to_output=np.asarray(grids.index_to_output,
                                           np.float64))
  # np.savez_compressed's archive at zlib level 1 instead of 6: half the
  # time of the largest file of a result, 6 % larger.
  with atomic.replacing(path, suffix=".tmp.npz") as tmp, zipfile.ZipFile(
      tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
    for key, array in arrays.items():
      with archive.open(f"{key}.npy", "w", force_zip64=True) as member:
        np.lib.format.write_array(member, array, allow_pickle=False)


# float16's smallest normal number (6.1e-5): `probabilities` stores 0 below.
_HALF_NORMAL = np.float32(np.finfo(np.float16).smallest_normal)
_HALF_NORMAL_LOGIT = float(np.log(_HALF_NORMAL / (1 - _HALF_NORMAL)))


def probabilities(field) -> np.ndarray:
  """float16 sigmoid of a float32 logit field, any shape.

  `1 / (1 + exp(-x))` in float32 (`_sigmoid`): half the time of scipy's
  `expit` on a 128^3 grid (a saved result writes two) and a sixteenth of
  `measures.sigmoid`'s, within one float16 step of it.
  Probabilities below float16's smallest normal number (6.1e-5) are
  stored as 0: most of a grid lies far from the object, and numpy turns
  such values into float16 subnormals about ten times slower.
  """
  field = np.asarray(field, np.float32)
  # Only logits above about -9.7 reach the smallest normal; the sigmoid of
  # the rest (most of an occupied grid) is not computed at all. The margin
  # of 1 keeps the exact test below on the sigmoid itself.
  near = field > _HALF_NORMAL_LOGIT - 1
  if 2 * np.count_nonzero(near) > field.size:
    # Mostly near (an uncertain field is `level - margin` outside its
    # region): one pass over the grid, without the gather and scatter.
    # `~(p >= ...)` also zeroes NaN, which `near` leaves out.
    p = _sigmoid(field)
    p[~(p >= _HALF_NORMAL)] = 0
    return p.astype(np.float16)
  out = np.zeros(field.shape, np.float16)
  p = _sigmoid(field[near])
  out[near] = np.where(p < _HALF_NORMAL, np.float32(0), p)
  return out


def _sigmoid(x: np.ndarray) -> np.ndarray:
  """float32 sigmoid; 0 (no overflow warning) far below zero."""
  with np.errstate(over="ignore"):
    p = np.exp(-x)
  p += np.float32(1)
  return np.reciprocal(p, out=p)


def read_labels(path: str | os.PathLike) -> LabelGrids:
  """Reads and checks `labels.npz`.

  Raises:
    InputError: naming the file, if it is missing, corrupt, or its arrays
      have the wrong shapes, types or values.
  """
  path = pathlib.Path(path)
  arrays = {}
  for key in _KEYS:
    array, found = clouds.read_array(path, (key,))
    if found != key:
      raise InputError(path, f"not a jaxsc labels file: no {key!r} array")
    arrays[key] = array
  labels = arrays["labels"]
  if labels.ndim != 3 or len(set(labels.shape)) != 1 or labels.shape[0] < 2:
    raise InputError(path, f"labels: expected an (r, r, r) grid, got shape "
                     f"{labels.shape}")
  if labels.dtype != np.uint8 or (labels > 2).any():
    raise InputError(path, "labels: expected uint8 values 0, 1 or 2")
  for key in ("occupied", "uncertain"):
    values = arrays[key]
    if values.shape != labels.shape or values.dtype.kind != "f":
      raise InputError(path, f"{key}: expected float {labels.shape}, got "
                       f"{values.dtype} {values.shape}")
    if not ((values >= 0) & (values <= 1)).all():
      raise InputError(path, f"{key}: probabilities outside [0, 1]")
  to_output = arrays["index_to_output"]
  if (to_output.shape != (4, 4) or to_output.dtype.kind != "f"
      or not np.isfinite(to_output).all()
      or abs(np.linalg.det(to_output[:3, :3])) < 1e-300):
    raise InputError(path, "index_to_output: expected a finite invertible "
                     "(4, 4) float matrix")
  return LabelGrids(labels, arrays["occupied"], arrays["uncertain"],
                    to_output.astype(np.float64))


def write_uncertain_points(path, points, probability) -> None:
  """Writes `uncertain_points.ply` (module docstring)."""
  clouds.write_cloud(path, points, properties={"probability": probability})


def read_json_object(path: pathlib.Path) -> dict:
  """The JSON object of a file of a result folder (`result.json`,
  `grasps.json`); an `InputError` naming it if it is missing or corrupt."""
  if not path.is_file():
    raise InputError(path, "no such file (not a jaxsc result folder?)")
  try:
    data = json.loads(path.read_text())
  # ValueError: also a number of over 4300 digits; RecursionError: deep
  # nesting.
  except (ValueError, RecursionError, UnicodeDecodeError) as err:
    raise InputError(path, f"corrupt JSON ({err})") from None
  if not isinstance(data, dict):
    raise InputError(path, f"{path.name} must hold a JSON object")
  return data


def result_fields(folder: pathlib.Path) -> dict:
  """`CompletionResult` keyword arguments from a saved folder.

  Reads `result.json` and `labels.npz`; the meshes from the first mesh
  file there (or the scene), the input points from `scene.glb` (empty
  without it), the uncertain points from the labels.
  """
  path = folder / "result.json"
  summary = read_json_object(path)
  grids = read_labels(folder / LABELS_FILE)
  try:
    norm = summary["normalisation"]
    thresholds = summary["thresholds"]
    fields = dict(
      source=str(summary["input"]), model=dict(summary["model"]),
      method=str(summary["method"]),
      threshold=float(thresholds["threshold"]),
      uncertain_threshold=float(thresholds["uncertain_threshold"]),
      operating_point=str(thresholds["operating_point"]),
      frame=str(summary["frame"]["output"]),
      frame_source=str(summary["frame"]["orientation_from"]),
      units=str(summary["frame"]["units"]),
      center=finite_array(norm["center_gravity_m"], (3,)),
      scale=float(norm["scale_m"]),
      camera_to_gravity=finite_array(norm["camera_to_gravity"], (4, 4)),
      net_to_output=finite_array(norm["net_to_output"], (4, 4)),
      grid_bounds=finite_array(norm["grid_bounds_net"], (2, 3)),
      counts=dict(summary.get("points", {})),
      timings=dict(summary.get("timings_s", {})),
      warnings=list(summary.get("warnings", [])))
  except (KeyError, TypeError, ValueError, OverflowError) as err:
    raise InputError(path, f"not a jaxsc result.json "
                     f"({type(err).__name__}: {err})") from None
  resolution = grids.labels.shape[0]
  expected = index_to_output(fields["grid_bounds"], resolution,
                             fields["net_to_output"])
  if not np.allclose(grids.index_to_output, expected, rtol=1e-6,
                     atol=1e-9 * np.abs(expected).max()):
    raise InputError(folder / LABELS_FILE, "index_to_output disagrees "
                     "with result.json's normalisation")
  occupied, uncertain = _meshes(folder)
  ijk = np.argwhere(grids.labels == 2).astype(np.float64)
  return dict(
    fields, labels=grids.labels,
    occupied_field=_logits(grids.occupied),
    uncertain_field=_logits(grids.uncertain),
    occupied_surface=occupied, uncertain_surface=uncertain,
    uncertain_points=ijk @ expected[:3, :3].T + expected[:3, 3],
    points=_scene_points(folder))


def finite_array(value, shape: tuple[int, ...]) -> np.ndarray:
  """`value` as float64 of `shape` (a -1 matches any length, an empty list
  has length 0 there), every number finite.

  Raises:
    ValueError: for another shape or a NaN / infinite number.
  """
  array = np.asarray(value, np.float64)
  if array.size == 0 and -1 in shape:
    array = array.reshape([0 if n == -1 else n for n in shape])
  if array.ndim != len(shape) or any(
      n not in (-1, m) for n, m in zip(shape, array.shape, strict=True)
  ) or not np.isfinite(array).all():
    raise ValueError(f"expected finite numbers of shape {shape}, got "
                     f"{array.shape}")
  return array


def _logits(probs) -> np.ndarray:
  return measures.logit(np.asarray(probs, np.float64)).astype(np.float32)


def _meshes(folder: pathlib.Path):
  """The occupied and uncertain meshes of a folder, empty where absent."""
  for fmt in export.MESH_FORMATS[:-1]:
    names = (folder / f"mesh.{fmt}", folder / f"uncertain.{fmt}")
    if all(p.is_file() for p in names):
      return tuple(_load_mesh(p) for p in names)
  scene = _scene(folder)
  return tuple(Mesh.empty() if scene is None or name not in scene.geometry
               else Mesh.of(scene.geometry[name])
               for name in ("occupied", "uncertain"))


def _load_mesh(path) -> Mesh:
  import trimesh

  try:
    mesh = trimesh.load(path, force="mesh", process=False)
  except Exception as err:  # trimesh raises many types on bad files
    raise InputError(path, f"unreadable mesh ({err})") from None
  # trimesh loads a mesh without faces as an empty Scene.
  return Mesh.of(mesh) if isinstance(mesh, trimesh.Trimesh) else Mesh.empty()


def _scene(folder: pathlib.Path):
  path = folder / "scene.glb"
  if not path.is_file():
    return None
  import trimesh

  try:
    return trimesh.load(path, force="scene")
  except Exception as err:  # trimesh raises many types on bad files
    raise InputError(path, f"unreadable glTF scene ({err})") from None


def _scene_points(folder: pathlib.Path) -> np.ndarray:
  scene = _scene(folder)
  if scene is None or "points" not in scene.geometry:
    return np.zeros((0, 3))
  return np.asarray(scene.geometry["points"].vertices, np.float64)


def to_open3d(result) -> dict:
  """Open3D geometries of a result: "occupied", "uncertain" (meshes),
  "points" and "uncertain_points" (clouds), coloured as `scene.glb`.

  Raises:
    ImportError: when Open3D is not installed (jaxsc does not need it).
  """
  try:
    import open3d
  except ImportError as err:
    raise ImportError("CompletionResult.to_open3d needs Open3D, which "
                      "jaxsc does not install: pip install open3d") from err
  vectors = open3d.utility.Vector3dVector

  def mesh(part, rgba):
    out = open3d.geometry.TriangleMesh(
      vectors(np.asarray(part.vertices, np.float64)),
      open3d.utility.Vector3iVector(np.asarray(part.faces, np.int32)))
    out.compute_vertex_normals()
    out.paint_uniform_color(np.asarray(rgba[:3], np.float64) / 255.0)
    return out

  def cloud(points, rgba):
    out = open3d.geometry.PointCloud(vectors(np.asarray(points,
                                                        np.float64)))
    out.paint_uniform_color(np.asarray(rgba[:3], np.float64) / 255.0)
    return out

  return {"occupied": mesh(result.occupied_mesh, export.OCCUPIED_RGBA),
          "uncertain": mesh(result.uncertain_mesh, export.UNCERTAIN_RGBA),
          "points": cloud(result.points, export.POINTS_RGBA),
          "uncertain_points": cloud(result.uncertain_points,
                                    export.UNCERTAIN_RGBA)}
