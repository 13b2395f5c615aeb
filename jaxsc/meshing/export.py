"""Writing meshes and the Fig. 1 scene: occupied, uncertain, input points.

Every file is written to a temporary name in its target directory and then
renamed, so readers never see a partial file. Formats follow the suffix:
PLY (binary), OBJ, OFF, STL (binary) and GLB for one mesh; GLB for the
scene, where the uncertain region is its own node with a red,
alpha-blended, double-sided material, so glTF viewers show the occupied
mesh through it; planned grasps are green gripper meshes, one node each
("grasp_0" the best). Meshes are `meshing.mesh.Mesh`es or trimeshes.

The files are laid out here, as trimesh writes them (float32 PLY and GLB
vertices, uchar-counted PLY faces), without importing trimesh: a warm
`jaxsc complete` process would spend a quarter of its time on that import.
`build_scene` gives the scene as a `trimesh.Scene`.
"""

from __future__ import annotations

import json
import pathlib
import struct

import numpy as np

from jaxsc import atomic
from jaxsc.meshing.mesh import Mesh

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


def write_mesh(path, mesh) -> None:
  """Writes one mesh; the format follows the suffix (`MESH_FORMATS`).

  Args:
    path: output file.
    mesh: triangle mesh; its vertices are written as they are (the caller's
      frame and units).
  """
  atomic.write_bytes(path, _WRITERS[_suffix(path, MESH_FORMATS)](
    Mesh.of(mesh)))


def _ply(mesh: Mesh) -> bytes:
  """Binary little-endian PLY: float32 vertices, uchar-counted int faces."""
  head = (f"ply\nformat binary_little_endian 1.0\n"
          f"element vertex {len(mesh.vertices)}\nproperty float x\n"
          f"property float y\nproperty float z\n"
          f"element face {len(mesh.faces)}\n"
          f"property list uchar int vertex_indices\nend_header\n")
  faces = np.zeros(len(mesh.faces), [("n", "u1"), ("v", "<i4", (3,))])
  faces["n"], faces["v"] = 3, mesh.faces
  return (head.encode() + mesh.vertices.astype("<f4").tobytes()
          + faces.tobytes())


def _lines(fmt: str, rows: np.ndarray) -> str:
  """`fmt` (one row's line) filled with each row of `rows`, in one
  C-level format call rather than one f-string per row."""
  return (fmt * len(rows)) % tuple(rows.ravel().tolist())


def _obj(mesh: Mesh) -> bytes:
  return (_lines("v %.8f %.8f %.8f\n", mesh.vertices)
          + _lines("f %d %d %d\n", mesh.faces + 1)).encode()


def _off(mesh: Mesh) -> bytes:
  return (f"OFF\n{len(mesh.vertices)} {len(mesh.faces)} 0\n"
          + _lines("%.10f %.10f %.10f\n", mesh.vertices)
          + _lines("3 %d %d %d\n", mesh.faces)).encode()


def _stl(mesh: Mesh) -> bytes:
  """Binary STL: an 80-byte header, the count, then per face its normal
  and corners as float32 and a zero attribute."""
  records = np.zeros(len(mesh.faces), [("normal", "<f4", (3,)),
                                       ("corners", "<f4", (3, 3)),
                                       ("attr", "<u2")])
  records["normal"] = mesh.face_normals
  records["corners"] = mesh.triangles
  return (b"jaxsc".ljust(80, b" ") + struct.pack("<I", len(mesh.faces))
          + records.tobytes())


def _glb(mesh: Mesh) -> bytes:
  gltf = _Gltf()
  gltf.add_mesh("mesh", mesh, OCCUPIED_RGBA, False)
  return gltf.glb()


_WRITERS = {"ply": _ply, "obj": _obj, "off": _off, "stl": _stl,
            "glb": _glb}


def build_scene(occupied=None, uncertain=None, points=None, *, grasps=(),
                occupied_rgba=OCCUPIED_RGBA, uncertain_rgba=UNCERTAIN_RGBA,
                points_rgba=POINTS_RGBA):
  """`write_scene`'s scene as a `trimesh.Scene`: nodes "occupied",
  "uncertain", "points" and "grasp_<i>" (the arguments of `write_scene`).

  Raises:
    ValueError: if every part is empty.
  """
  import io

  import trimesh

  return trimesh.load(io.BytesIO(scene_glb(
    occupied, uncertain, points, grasps=grasps, occupied_rgba=occupied_rgba,
    uncertain_rgba=uncertain_rgba, points_rgba=points_rgba)),
    file_type="glb", force="scene")


def write_scene(path, occupied=None, uncertain=None, points=None, *,
                grasps=(), occupied_rgba=OCCUPIED_RGBA,
                uncertain_rgba=UNCERTAIN_RGBA,
                points_rgba=POINTS_RGBA) -> None:
  """Writes the completion scene as binary glTF (.glb).

  Args:
    path: output `.glb` file.
    occupied: the occupied-region mesh, opaque.
    uncertain: the uncertain-region mesh, translucent.
    points: `(n, 3)` input points.
    grasps: gripper meshes, best first.
    occupied_rgba: 0-255 colour of the occupied mesh.
    uncertain_rgba: 0-255 colour and opacity of the uncertain mesh.
    points_rgba: 0-255 colour of the points.

  Raises:
    ValueError: if every part is empty.
  """
  _suffix(path, ("glb",))
  atomic.write_bytes(path, scene_glb(
    occupied, uncertain, points, grasps=grasps, occupied_rgba=occupied_rgba,
    uncertain_rgba=uncertain_rgba, points_rgba=points_rgba))


def scene_glb(occupied=None, uncertain=None, points=None, *, grasps=(),
              occupied_rgba=OCCUPIED_RGBA, uncertain_rgba=UNCERTAIN_RGBA,
              points_rgba=POINTS_RGBA) -> bytes:
  """The bytes of the scene's binary glTF: one named node and mesh per
  non-empty part, each with its PBR material.

  Args:
    occupied: the occupied-region mesh (or None), opaque.
    uncertain: the uncertain-region mesh (or None), alpha-blended and
      double-sided.
    points: `(n, 3)` input points (or None), a point primitive coloured
      `points_rgba`.
    grasps: gripper meshes, best first: nodes "grasp_<i>", opaque green.
    occupied_rgba: 0-255 colour of the occupied mesh.
    uncertain_rgba: 0-255 colour and opacity of the uncertain mesh.
    points_rgba: 0-255 colour of the points.

  Raises:
    ValueError: if every part is empty, or `points` is not `(n, 3)`.
  """
  gltf = _Gltf()
  parts = (("occupied", occupied, occupied_rgba, False),
           ("uncertain", uncertain, uncertain_rgba, True),
           *((f"grasp_{i}", hand, GRASP_RGBA, False)
             for i, hand in enumerate(grasps)))
  for name, mesh, rgba, blend in parts:
    if mesh is not None and len(mesh.faces):
      gltf.add_mesh(name, Mesh.of(mesh), rgba, blend)
  if points is not None:
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
      raise ValueError(f"points: expected (n, 3), got shape {points.shape}")
    if len(points):
      gltf.add_points("points", points, points_rgba)
  if not gltf.nodes:
    raise ValueError("nothing to write: occupied, uncertain and points are "
                     "all empty")
  return gltf.glb()


class _Gltf:
  """A glTF 2.0 document being filled: one binary buffer, one scene."""

  def __init__(self):
    self.nodes, self.meshes, self.materials = [], [], []
    self.accessors, self.views, self._chunks = [], [], []
    self._length = 0

  def _accessor(self, array: np.ndarray, component: int, kind: str,
                **extra) -> int:
    data = np.ascontiguousarray(array).tobytes()
    self.views.append({"buffer": 0, "byteOffset": self._length,
                       "byteLength": len(data)})
    self._chunks.append(data)
    self._length += len(data)  # every element is a multiple of 4 bytes
    self.accessors.append({"bufferView": len(self.views) - 1,
                           "componentType": component, "type": kind,
                           "count": len(array), **extra})
    return len(self.accessors) - 1

  def _positions(self, vertices: np.ndarray) -> int:
    vertices = vertices.astype("<f4")
    return self._accessor(vertices, 5126, "VEC3",
                          min=vertices.min(axis=0).tolist(),
                          max=vertices.max(axis=0).tolist())

  def _add(self, name: str, primitive: dict) -> None:
    self.meshes.append({"name": name, "primitives": [primitive]})
    self.nodes.append({"name": name, "mesh": len(self.meshes) - 1})

  def add_mesh(self, name: str, mesh: Mesh, rgba, blend: bool) -> None:
    indices = mesh.faces.astype("<u4").ravel()
    self.materials.append({
      "name": name, "alphaMode": "BLEND" if blend else "OPAQUE",
      "doubleSided": blend, "pbrMetallicRoughness": {
        "baseColorFactor": [c / 255.0 for c in rgba],
        "metallicFactor": 0.0, "roughnessFactor": 0.9}})
    self._add(name, {
      "attributes": {"POSITION": self._positions(mesh.vertices)},
      "indices": self._accessor(indices, 5125, "SCALAR",
                                min=[int(indices.min())],
                                max=[int(indices.max())]),
      "mode": 4, "material": len(self.materials) - 1})

  def add_points(self, name: str, points: np.ndarray, rgba) -> None:
    colors = np.tile(np.asarray(rgba, np.uint8), (len(points), 1))
    self._add(name, {"attributes": {
      "POSITION": self._positions(points),
      "COLOR_0": self._accessor(colors, 5121, "VEC4", normalized=True)},
      "mode": 0})

  def glb(self) -> bytes:
    document = {
      "asset": {"version": "2.0", "generator": "jaxsc"}, "scene": 0,
      "scenes": [{"nodes": list(range(len(self.nodes)))}],
      "nodes": self.nodes, "meshes": self.meshes, "accessors": self.accessors,
      "bufferViews": self.views, "buffers": [{"byteLength": self._length}]}
    if self.materials:
      document["materials"] = self.materials
    text = json.dumps(document, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    binary = b"".join(self._chunks)
    binary += b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return (struct.pack("<4sII", b"glTF", 2, total)
            + struct.pack("<I4s", len(text), b"JSON") + text
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)
