"""Mesh intake: read a user's mesh, make it a watertight canonical `Shape`.

Meshes from the wild (ShapeNet above all) are y-up, arbitrarily placed and
scaled, and often not watertight: parts overlap, handles are open pipes,
walls have zero thickness. `load_mesh` rotates them z-up, centres and scales
them to the canonical frame, and repairs them:

- Closed parts (every component watertight) are unioned exactly with
  manifold3d, so overlapping parts give one solid and disjoint parts stay.
- Anything else is solidified on a voxel grid: the surface cells (dilated
  by one cell) are walls, everything the outside reaches by flood fill is
  free, the rest is solid; so zero-thickness walls and open pipes become
  thin solids and every part is kept. Marching cubes on the signed distance
  to the free space, taken one cell inside the walls (which undoes most of
  the dilation), gives the watertight surface.

The symmetry axis is estimated from circles fitted to horizontal slabs.
"""

from __future__ import annotations

import math
import os
import pathlib

import manifold3d
import numpy as np
import scipy.ndimage
import skimage.measure
import trimesh

from jaxsc.shapes import voxels
from jaxsc.shapes.shape import Shape

FORMATS = (".obj", ".off", ".ply", ".stl")
UP_AXES = ("x", "y", "z")

_REPAIR_RESOLUTION = 192
# Just enough blur that marching cubes does not follow the cells' steps.
_FIELD_SMOOTHING = 0.6
_AXIS_SAMPLES = 60_000
_AXIS_SLABS = 15


class MeshError(ValueError):
  """A file that cannot be turned into a watertight mesh; names the file."""


def load_mesh(path: str | os.PathLike, up: str = "z",
              resolution: int = _REPAIR_RESOLUTION) -> Shape:
  """Reads a mesh file into a watertight `Shape` in the canonical frame.

  Args:
    path: an OBJ, OFF, PLY or STL file. In ShapeNet's layout
      (`<synset>/<id>/models/model_normalized.obj`) the name is the id.
    up: the file's up axis, one of "x", "y", "z" (ShapeNet: "y").
    resolution: voxel cells along the longest side for the repair of meshes
      that are not watertight.

  Returns:
    The shape, z up, bbox-centred, unit max extent, axis estimated.

  Raises:
    MeshError: if the file is missing, not a mesh, empty, holds NaN or
      infinite coordinates, or cannot be made watertight.
  """
  path = pathlib.Path(path)
  if up not in UP_AXES:
    raise ValueError(f"up must be one of {UP_AXES}, got {up!r}")
  mesh = _read(path)
  mesh.apply_transform(_up_to_z(up))
  mesh = _normalised(mesh)[0]
  mesh, repair = _watertight(mesh, path, resolution)
  mesh, center, scale = _normalised(mesh)
  axis_point, radius, handle_angle = estimate_axis(mesh)
  return Shape(
      mesh=mesh, name=_name(path), up=np.array([0.0, 0.0, 1.0]),
      axis_point=axis_point, axis_dir=np.array([0.0, 0.0, 1.0]),
      handle_mesh=None, handle_angle=handle_angle,
      params={"kind": "mesh_file", "source": str(path), "up": up,
              "repair": repair, "body_radius": radius,
              "repair_center": center.tolist(), "repair_scale": scale})


def load_mesh_dir(directory: str | os.PathLike, up: str = "z",
                  resolution: int = _REPAIR_RESOLUTION) -> tuple[
                      list[Shape], list[tuple[str, str]]]:
  """Loads every mesh file under `directory`, going on past bad ones.

  Args:
    directory: searched recursively for OBJ, OFF, PLY and STL files.
    up: the files' up axis (see `load_mesh`).
    resolution: see `load_mesh`.

  Returns:
    The shapes in sorted path order, and `(path, reason)` for every file
    refused.

  Raises:
    MeshError: if `directory` is not a directory.
  """
  directory = pathlib.Path(directory)
  if not directory.is_dir():
    raise MeshError(f"{directory}: not a directory")
  shapes, refused = [], []
  for path in sorted(directory.rglob("*")):
    if not path.is_file() or path.suffix.lower() not in FORMATS:
      continue
    try:
      shapes.append(load_mesh(path, up=up, resolution=resolution))
    except MeshError as error:
      refused.append((str(path), str(error)))
  return shapes, refused


def _read(path: pathlib.Path) -> trimesh.Trimesh:
  """The raw triangles of a file, validated."""
  if path.suffix.lower() not in FORMATS:
    raise MeshError(f"{path}: unsupported format {path.suffix!r}, expected "
                    f"one of {FORMATS}")
  if not path.is_file():
    raise MeshError(f"{path}: no such file")
  try:
    loaded = trimesh.load(path, force="mesh", process=False,
                          skip_materials=True)
  except Exception as error:  # noqa: BLE001 - any parser failure is bad input
    raise MeshError(f"{path}: not a readable mesh ({error})") from error
  if not isinstance(loaded, trimesh.Trimesh):
    raise MeshError(f"{path}: not a triangle mesh ({type(loaded).__name__})")
  vertices = np.asarray(loaded.vertices, dtype=np.float64)
  faces = np.asarray(loaded.faces, dtype=np.int64)
  if len(faces) == 0 or len(vertices) == 0:
    raise MeshError(f"{path}: empty, no triangles")
  if not np.all(np.isfinite(vertices)):
    raise MeshError(f"{path}: vertices hold NaN or infinite coordinates")
  if faces.min() < 0 or faces.max() >= len(vertices):
    raise MeshError(f"{path}: faces index missing vertices")
  mesh = trimesh.Trimesh(vertices, faces, process=True, validate=True)
  if len(mesh.faces) == 0 or not np.max(mesh.extents) > 0:
    raise MeshError(f"{path}: only degenerate triangles")
  return mesh


def _up_to_z(up: str) -> np.ndarray:
  """`(4, 4)` rotation taking the `up` axis to +z (x stays x for "y")."""
  if up == "y":
    return trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0])
  if up == "x":
    return trimesh.transformations.rotation_matrix(-math.pi / 2, [0, 1, 0])
  return np.eye(4)


def _normalised(mesh: trimesh.Trimesh) -> tuple[
    trimesh.Trimesh, np.ndarray, float]:
  """The mesh bbox-centred at the origin with unit max extent."""
  center = 0.5 * (mesh.bounds[0] + mesh.bounds[1])
  scale = 1.0 / float(np.max(mesh.extents))
  transform = np.diag([scale, scale, scale, 1.0])
  transform[:3, 3] = -center * scale
  mesh = mesh.copy()
  mesh.apply_transform(transform)
  return mesh, center, scale


def _watertight(mesh: trimesh.Trimesh, path: pathlib.Path,
                resolution: int) -> tuple[trimesh.Trimesh, str]:
  """A watertight version of `mesh` and the route taken to it."""
  if mesh.is_watertight and mesh.is_winding_consistent:
    route, solid = "union", _union_of_parts(mesh)
  else:
    route, solid = "voxel", None
  if solid is None:
    route, solid = "voxel", _solidified(mesh, resolution)
  if solid is None or not (solid.is_watertight and solid.volume > 0):
    raise MeshError(f"{path}: cannot be made watertight")
  return solid, route


def _union_of_parts(mesh: trimesh.Trimesh) -> trimesh.Trimesh | None:
  """Exact union of closed parts; None if manifold3d refuses one."""
  parts = []
  for part in mesh.split(only_watertight=False):
    if part.volume < 0:
      part.invert()
    solid = manifold3d.Manifold(manifold3d.Mesh64(
        vert_properties=np.ascontiguousarray(part.vertices),
        tri_verts=np.ascontiguousarray(part.faces, dtype=np.uint64)))
    if solid.status() != manifold3d.Error.NoError or solid.is_empty():
      return None
    parts.append(solid)
  union = manifold3d.Manifold.batch_boolean(parts, manifold3d.OpType.Add)
  if union.status() != manifold3d.Error.NoError or union.is_empty():
    return None
  out = union.to_mesh64()
  return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3],
                         np.asarray(out.tri_verts, dtype=np.int64),
                         process=False)


def _solidified(mesh: trimesh.Trimesh,
                resolution: int) -> trimesh.Trimesh | None:
  """Watertight surface of a mesh with holes, open parts or overlaps.

  Cells are solid if the outside cannot reach them without crossing the
  surface's cells, or if ray parity along all three axes says so (which
  closes leaks through small holes). Cells next to the surface take the
  parity answer where the rays agree it is outside, so closed surfaces are
  not inflated; zero-thickness sheets keep their own cells.

  Args:
    mesh: any surface, unit max extent.
    resolution: cells along the longest side.

  Returns:
    The repaired mesh, or None if nothing solid remains.
  """
  grid = voxels.VoxelGrid.around(mesh.bounds, resolution, pad=3)
  core = voxels.surface_cells(mesh, grid, dilated=False)
  walls = voxels.dilate(core)
  free, _ = scipy.ndimage.label(~walls)
  reached = free == free[0, 0, 0]
  solid = ~reached
  agree, inside = _parity_votes(mesh, grid)
  solid |= (agree == 3) & (inside >= 2)
  # Parity is wrong where parts overlap, so only cells the outside reaches
  # within the walls' thickness are trimmed.
  outside = (agree >= 2) & (inside == 0)
  outside &= voxels.dilate(voxels.dilate(voxels.dilate(reached)))
  solid &= ~(walls & ~core & outside)
  solid &= ~(core & outside & (agree == 3))
  # Trimming can enclose single cells; as bubbles they would become inner
  # shells of marching cubes.
  free, _ = scipy.ndimage.label(~solid)
  solid = free != free[0, 0, 0]
  if not solid.any():
    return None
  field = scipy.ndimage.gaussian_filter(solid.astype(np.float32),
                                        _FIELD_SMOOTHING)
  # Marching cubes samples cell centres, hence the half-cell offset.
  vertices, faces, _, _ = skimage.measure.marching_cubes(
      field, level=0.5, spacing=(grid.size,) * 3, allow_degenerate=False)
  vertices = vertices + grid.origin + 0.5 * grid.size
  surface = trimesh.Trimesh(vertices, faces, process=True)
  if surface.volume < 0:
    surface.invert()
  # The blur closes one-cell channels into bubbles: inner shells (negative
  # volume) and specks under a cell's volume are dropped.
  parts = [part for part in surface.split(only_watertight=False)
           if part.volume > grid.size**3]
  if not parts:
    return None
  return _simplified(trimesh.util.concatenate(parts), 0.25 * grid.size)


def _parity_votes(mesh: trimesh.Trimesh, grid: voxels.VoxelGrid) -> tuple[
    np.ndarray, np.ndarray]:
  """Per cell, how many axes' rays cross an even number of times in all
  (they agree with themselves), and how many of those say inside."""
  agree = np.zeros(grid.shape, dtype=np.uint8)
  inside = np.zeros(grid.shape, dtype=np.uint8)
  for axis in range(3):
    axis_inside, broken = voxels.parity_fill(mesh, grid, axis)
    agree += ~broken
    inside += axis_inside & ~broken
  return agree, inside


def _simplified(mesh: trimesh.Trimesh, tolerance: float) -> trimesh.Trimesh:
  """Fewer triangles, shape kept within `tolerance`, still watertight."""
  solid = manifold3d.Manifold(manifold3d.Mesh64(
      vert_properties=np.ascontiguousarray(mesh.vertices),
      tri_verts=np.ascontiguousarray(mesh.faces, dtype=np.uint64)))
  if solid.status() != manifold3d.Error.NoError:
    return mesh
  out = solid.simplify(tolerance).to_mesh64()
  return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3],
                         np.asarray(out.tri_verts, dtype=np.int64),
                         process=False)


def _name(path: pathlib.Path) -> str:
  """ShapeNet's object id for its layout, else the file stem."""
  parts = path.parts
  if len(parts) >= 3 and parts[-2] == "models":
    return parts[-3]
  return path.stem


def estimate_axis(mesh: trimesh.Trimesh) -> tuple[np.ndarray, float,
                                                 float | None]:
  """Vertical symmetry axis of a z-up body from circles fitted to slabs.

  Like the paper's most-circular-slice rule, but every slab gets a trimmed
  circle fit (so a handle crossing it is rejected as outliers) and the
  centres of the most circular half of the slabs are combined by median.

  Args:
    mesh: a z-up mesh.

  Returns:
    `(3,)` axis point at z = 0, the body radius (median over slabs), and
    the azimuth of the surface mass outside the body (a handle) in radians,
    or None if there is none to speak of.
  """
  points, _ = trimesh.sample.sample_surface(mesh, _AXIS_SAMPLES, seed=0)
  z_lo, z_hi = mesh.bounds[:, 2]
  height = z_hi - z_lo
  fits = []
  for k in range(_AXIS_SLABS):
    z = z_lo + (k + 0.5) / _AXIS_SLABS * height
    slab = points[np.abs(points[:, 2] - z) < 0.5 * height / _AXIS_SLABS]
    if len(slab) >= 20:
      fits.append(fit_circle(slab[:, :2]))
  if not fits:
    center = 0.5 * (mesh.bounds[0] + mesh.bounds[1])
    return np.array([center[0], center[1], 0.0]), 0.5, None
  fits.sort(key=lambda fit: fit[2])
  best = fits[:max(1, len(fits) // 2)]
  center = np.median([fit[0] for fit in best], axis=0)
  radius = float(np.median([fit[1] for fit in best]))
  offset = points[:, :2] - center
  far = np.linalg.norm(offset, axis=1) > 1.15 * radius
  angle = None
  if far.mean() > 0.02:
    mean = offset[far].mean(axis=0)
    angle = float(math.atan2(mean[1], mean[0]))
  return np.array([center[0], center[1], 0.0]), radius, angle


def fit_circle(xy: np.ndarray, rounds: int = 4) -> tuple[
    np.ndarray, float, float]:
  """Trimmed algebraic (Kasa) circle fit.

  Args:
    xy: `(n, 2)` points, n >= 3.
    rounds: refits, each dropping points far from the last circle.

  Returns:
    `(2,)` centre, radius, and the non-circularity: the inliers' RMS
    distance from the circle over the radius plus the outlier fraction.
  """
  keep = np.ones(len(xy), dtype=bool)
  for _ in range(rounds):
    center, radius = _kasa(xy[keep])
    residual = np.abs(np.linalg.norm(xy - center, axis=1) - radius)
    scale = np.median(residual[keep]) + 1e-3 * radius
    keep = residual < 3.0 * scale
    if keep.sum() < 3:
      keep = residual <= np.sort(residual)[2]
  center, radius = _kasa(xy[keep])
  residual = np.abs(np.linalg.norm(xy[keep] - center, axis=1) - radius)
  roughness = math.sqrt(float(np.mean(residual**2))) / max(radius, 1e-12)
  return center, radius, roughness + (1.0 - keep.mean())


def _kasa(xy: np.ndarray) -> tuple[np.ndarray, float]:
  """Least-squares circle through points: centre `(2,)` and radius."""
  a = np.concatenate([2.0 * xy, np.ones((len(xy), 1))], axis=1)
  b = np.sum(xy**2, axis=1)
  (cx, cy, c), *_ = np.linalg.lstsq(a, b, rcond=None)
  radius = math.sqrt(max(c + cx * cx + cy * cy, 0.0))
  return np.array([cx, cy]), radius
