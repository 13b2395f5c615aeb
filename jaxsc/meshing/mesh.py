"""Triangle meshes as two arrays, for the path that needs no trimesh.

`Mesh` is what `jaxsc complete` meshes, filters, moves, writes and
ray-casts. Importing trimesh, with the scipy and networkx it brings, takes
most of a second, a quarter of a warm `jaxsc complete` process, and the
completion needs none of its analysis. `Mesh.to_trimesh()` gives the
trimesh object where that analysis is wanted; every function here also
takes a trimesh (anything with `vertices` and `faces`).

The normals and bounds follow trimesh's rules exactly (degenerate faces
get a zero normal; bounds cover the referenced vertices only), so a render
of a `Mesh` equals the render of the same trimesh to the bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# trimesh's `tol.zero`: a cross product shorter than this is a degenerate
# face, whose normal is zero.
_ZERO = 1e-13


@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
  """A triangle mesh.

  Attributes:
    vertices: `(v, 3)` float64 positions.
    faces: `(f, 3)` int64 vertex indices, wound counter-clockwise seen from
      outside.
  """

  vertices: np.ndarray
  faces: np.ndarray

  def __post_init__(self):
    vertices = np.asarray(self.vertices, np.float64).reshape(-1, 3)
    faces = np.asarray(self.faces, np.int64).reshape(-1, 3)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
      raise ValueError(f"Mesh: face indices must lie in [0, {len(vertices)})"
                       f", got [{faces.min()}, {faces.max()}]")
    object.__setattr__(self, "vertices", vertices)
    object.__setattr__(self, "faces", faces)

  @classmethod
  def of(cls, mesh) -> Mesh:
    """The `Mesh` of anything with `vertices` and `faces` (a trimesh)."""
    if isinstance(mesh, Mesh):
      return mesh
    return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces))

  @classmethod
  def empty(cls) -> Mesh:
    """A mesh without vertices or faces."""
    return cls(np.zeros((0, 3)), np.zeros((0, 3), np.int64))

  def to_trimesh(self):
    """The same arrays as a `trimesh.Trimesh` (not processed or merged)."""
    import trimesh

    return trimesh.Trimesh(self.vertices, self.faces, process=False)

  @property
  def triangles(self) -> np.ndarray:
    """`(f, 3, 3)` the corners of each face."""
    return self.vertices[self.faces]

  @property
  def bounds(self) -> np.ndarray | None:
    """`(2, 3)` min and max corner of the referenced vertices (None if no
    face)."""
    if not len(self.faces):
      return None
    referenced = np.zeros(len(self.vertices), bool)
    referenced[self.faces] = True
    used = self.vertices[referenced]
    return np.array([used.min(axis=0), used.max(axis=0)])

  @property
  def face_normals(self) -> np.ndarray:
    """`(f, 3)` unit normals by the right-hand rule, zero for degenerate
    faces."""
    corners = self.triangles
    edges = corners[:, 1:] - corners[:, :2]
    cross = np.cross(edges[:, 0], edges[:, 1])
    norm = np.sqrt(np.dot(cross * cross, [1.0, 1.0, 1.0]))
    valid = norm > _ZERO
    normals = np.zeros_like(cross)
    normals[valid] = cross[valid] / norm[valid, None]
    return normals


def like(template, vertices: np.ndarray, faces: np.ndarray):
  """A mesh of `template`'s kind: a `Mesh` for a `Mesh`, else a trimesh.

  Args:
    template: a `Mesh` or a `trimesh.Trimesh`.
    vertices: `(v, 3)` positions.
    faces: `(f, 3)` indices.
  """
  mesh = Mesh(vertices, faces)
  return mesh if isinstance(template, Mesh) else mesh.to_trimesh()


def concatenate(meshes) -> Mesh:
  """One mesh of several (vertices stacked, faces re-indexed).

  Args:
    meshes: `Mesh`es or trimeshes.
  """
  meshes = [Mesh.of(m) for m in meshes]
  if not meshes:
    return Mesh.empty()
  offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
  return Mesh(np.concatenate([m.vertices for m in meshes]),
              np.concatenate([m.faces + o for m, o in zip(meshes, offsets,
                                                          strict=True)]))
