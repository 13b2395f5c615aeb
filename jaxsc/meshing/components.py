"""Connected components of triangle meshes: floaters out, main parts kept.

Components are clusters of triangles connected through shared edges, as
Open3D's `cluster_connected_triangles` (used by the official
`vis_inference.py::process_mesh`) defines them; vertices must be merged, as
marching cubes returns them. Each function takes a `mesh.Mesh` or a
trimesh and returns the same kind.
"""

from __future__ import annotations

import numpy as np

from jaxsc.geometry import graphs
from jaxsc.meshing import mesh as mesh_lib


def face_adjacency(faces) -> np.ndarray:
  """Pairs of faces that share an edge, as trimesh's `face_adjacency`.

  An edge counts only where exactly two faces hold it (a non-manifold edge
  joins nothing), and a face is never its own neighbour.

  Args:
    faces: `(f, 3)` int vertex indices.

  Returns:
    `(p, 2)` int64 face pairs, each sorted.
  """
  faces = np.asarray(faces, np.int64).reshape(-1, 3)
  edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
  owner = np.repeat(np.arange(len(faces)), 3)
  codes = edges[:, 0] * (int(faces.max(initial=0)) + 1) + edges[:, 1]
  order = np.argsort(codes, kind="stable")
  codes = codes[order]
  # Runs of equal codes in the sorted order: an edge held by exactly two
  # faces is a run of length two.
  start = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1]])
  count = np.diff(np.r_[start, len(codes)])
  start = start[count == 2]
  pairs = np.stack([owner[order[start]], owner[order[start + 1]]], axis=1)
  return np.sort(pairs[pairs[:, 0] != pairs[:, 1]], axis=1)


def face_components(mesh) -> np.ndarray:
  """Labels each triangle with its edge-connected component.

  Args:
    mesh: triangle mesh with `f` faces.

  Returns:
    `(f,)` int component ids in `[0, k)`, numbered by each component's
    first face.
  """
  faces = np.asarray(mesh.faces)
  if len(faces) == 0:
    return np.zeros(0, np.int64)
  return graphs.connected_components(len(faces), face_adjacency(faces))


def select_faces(mesh, keep):
  """The sub-mesh of the kept faces, without unreferenced vertices.

  Args:
    mesh: triangle mesh with `f` faces.
    keep: `(f,)` boolean mask of the faces to keep.

  Returns:
    A new mesh.
  """
  faces = np.asarray(mesh.faces)[np.asarray(keep, bool)]
  used, inverse = np.unique(faces, return_inverse=True)
  return mesh_lib.like(mesh, np.asarray(mesh.vertices)[used],
                       inverse.reshape(-1, 3))


def filter_components(mesh, *, min_faces: int = 1000,
                      min_fraction: float = 0.5):
  """Removes small components, the official uncertain-region filter.

  A component is dropped if it has fewer than `min_faces` triangles or
  fewer than `min_fraction` times the largest one's. If that would drop
  everything, only the second criterion applies, which always keeps the
  largest component.

  Args:
    mesh: triangle mesh (empty meshes pass through).
    min_faces: absolute size floor in triangles.
    min_fraction: relative size floor, in `[0, 1]`.

  Returns:
    The mesh of the kept components.
  """
  if not isinstance(min_faces, int | np.integer) or min_faces < 0:
    raise ValueError(f"min_faces must be a non-negative integer, got "
                     f"{min_faces!r}")
  if not 0.0 <= min_fraction <= 1.0:
    raise ValueError(f"min_fraction must be in [0, 1], got {min_fraction}")
  labels = face_components(mesh)
  if labels.size == 0:
    return mesh
  sizes = np.bincount(labels)
  relative = sizes < min_fraction * sizes.max()
  drop = relative | (sizes < min_faces)
  if drop.all():
    drop = relative
  return select_faces(mesh, ~drop[labels])


def keep_largest(mesh):
  """The component with the most triangles (first one on ties).

  Args:
    mesh: triangle mesh (empty meshes pass through).

  Returns:
    The mesh of that component.
  """
  labels = face_components(mesh)
  if labels.size == 0:
    return mesh
  return select_faces(mesh, labels == np.argmax(np.bincount(labels)))
