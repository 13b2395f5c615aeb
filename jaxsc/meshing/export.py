"""Writing meshes and the Fig. 1 scene: occupied, uncertain, input points.

Every file is written to a temporary name in its target directory and then
renamed, so readers never see a partial file. Formats follow the suffix:
PLY, OBJ, OFF, STL (binary) and GLB for one mesh; GLB for the scene, where
the uncertain region is its own node with a red, alpha-blended, double-sided
material, so glTF viewers show the occupied mesh through it; planned grasps
are green gripper meshes, one node each ("grasp_0" the best).
"""

from __future__ import annotations

import pathlib

import numpy as np
import trimesh
from trimesh.visual.material import PBRMaterial

from jaxsc import atomic

MESH_FORMATS = ("ply", "obj", "off", "stl", "glb")

OCCUPIED_RGBA = (178, 178, 178, 255)
UNCERTAIN_RGBA = (255, 0, 0, 96)
POINTS_RGBA = (30, 90, 255, 255)
GRASP_RGBA = (40, 170, 60, 255)


def _suffix(path, allowed) -> str:
  suffix = pathlib.Path(path).suffix.lower().lstrip(".")
  if suffix not in allowed:
    raise ValueError(f"path: unsupported suffix {suffix!r} of {path}; "
                     f"expected one of {allowed}")
  return suffix


def write_mesh(path, mesh: trimesh.Trimesh) -> None:
  """Writes one mesh; the format follows the suffix (`MESH_FORMATS`).

  Args:
    path: output file.
    mesh: triangle mesh; its vertices are written as they are (the caller's
      frame and units).
  """
  data = trimesh.exchange.export.export_mesh(
    mesh, file_obj=None, file_type=_suffix(path, MESH_FORMATS))
  atomic.write_bytes(path, data.encode() if isinstance(data, str) else data)


def _material(name: str, rgba, blend: bool) -> PBRMaterial:
  return PBRMaterial(name=name, baseColorFactor=list(rgba),
                     metallicFactor=0.0, roughnessFactor=0.9,
                     alphaMode="BLEND" if blend else "OPAQUE",
                     doubleSided=blend)


def _painted(mesh: trimesh.Trimesh, name: str, rgba, blend: bool
             ) -> trimesh.Trimesh:
  mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
  mesh.visual = trimesh.visual.TextureVisuals(
    material=_material(name, rgba, blend))
  return mesh


def build_scene(occupied: trimesh.Trimesh | None = None,
                uncertain: trimesh.Trimesh | None = None,
                points=None, *, grasps=(), occupied_rgba=OCCUPIED_RGBA,
                uncertain_rgba=UNCERTAIN_RGBA,
                points_rgba=POINTS_RGBA) -> trimesh.Scene:
  """A scene of the completion: nodes "occupied", "uncertain", "points"
  and "grasp_<i>".

  Args:
    occupied: the occupied-region mesh, opaque.
    uncertain: the uncertain-region mesh, translucent (alpha-blended).
    points: `(n, 3)` input point cloud, drawn as points.
    grasps: gripper meshes (`grasping.Gripper.mesh`), best first, opaque
      green.
    occupied_rgba: 0-255 colour of the occupied mesh.
    uncertain_rgba: 0-255 colour and opacity of the uncertain mesh.
    points_rgba: 0-255 colour of the points.

  Returns:
    A scene holding the non-empty parts, each its own named node.
  """
  scene = trimesh.Scene()
  parts = (("occupied", occupied, occupied_rgba, False),
           ("uncertain", uncertain, uncertain_rgba, True),
           *((f"grasp_{i}", hand, GRASP_RGBA, False)
             for i, hand in enumerate(grasps)))
  for name, mesh, rgba, blend in parts:
    if mesh is not None and len(mesh.faces):
      scene.add_geometry(_painted(mesh, name, rgba, blend), node_name=name,
                         geom_name=name)
  if points is not None:
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
      raise ValueError(f"points: expected (n, 3), got shape {points.shape}")
    if len(points):
      colors = np.tile(np.asarray(points_rgba, np.uint8), (len(points), 1))
      scene.add_geometry(trimesh.PointCloud(points, colors=colors),
                         node_name="points", geom_name="points")
  return scene


def write_scene(path, occupied: trimesh.Trimesh | None = None,
                uncertain: trimesh.Trimesh | None = None, points=None, *,
                grasps=(), occupied_rgba=OCCUPIED_RGBA,
                uncertain_rgba=UNCERTAIN_RGBA,
                points_rgba=POINTS_RGBA) -> None:
  """Writes the completion scene of `build_scene` as binary glTF (.glb).

  Args:
    path: output `.glb` file.
    occupied: the occupied-region mesh, opaque.
    uncertain: the uncertain-region mesh, translucent.
    points: `(n, 3)` input points.
    grasps: gripper meshes, best first.
    occupied_rgba: 0-255 colour of the occupied mesh.
    uncertain_rgba: 0-255 colour and opacity of the uncertain mesh.
    points_rgba: 0-255 colour of the points.
  """
  _suffix(path, ("glb",))
  scene = build_scene(occupied, uncertain, points, grasps=grasps,
                      occupied_rgba=occupied_rgba,
                      uncertain_rgba=uncertain_rgba, points_rgba=points_rgba)
  if not scene.geometry:
    raise ValueError("nothing to write: occupied, uncertain and points are "
                     "all empty")
  atomic.write_bytes(path, scene.export(file_type="glb"))
