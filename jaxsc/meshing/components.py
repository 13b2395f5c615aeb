"""Connected components of triangle meshes: floaters out, main parts kept.

Components are clusters of triangles connected through shared edges, as
Open3D's `cluster_connected_triangles` (used by the official
`vis_inference.py::process_mesh`) defines them; vertices must be merged, as
marching cubes returns them.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import trimesh


def face_components(mesh: trimesh.Trimesh) -> np.ndarray:
  """Labels each triangle with its edge-connected component.

  Args:
    mesh: triangle mesh with `f` faces.

  Returns:
    `(f,)` int component ids in `[0, k)`.
  """
  num_faces = len(mesh.faces)
  if num_faces == 0:
    return np.zeros(0, np.int64)
  pairs = np.asarray(mesh.face_adjacency, np.int64).reshape(-1, 2)
  graph = scipy.sparse.coo_matrix(
    (np.ones(len(pairs), bool), (pairs[:, 0], pairs[:, 1])),
    shape=(num_faces, num_faces))
  _, labels = scipy.sparse.csgraph.connected_components(graph,
                                                        directed=False)
  return labels.astype(np.int64)


def select_faces(mesh: trimesh.Trimesh, keep) -> trimesh.Trimesh:
  """The sub-mesh of the kept faces, without unreferenced vertices.

  Args:
    mesh: triangle mesh with `f` faces.
    keep: `(f,)` boolean mask of the faces to keep.

  Returns:
    A new mesh.
  """
  faces = np.asarray(mesh.faces)[np.asarray(keep, bool)]
  used, inverse = np.unique(faces, return_inverse=True)
  return trimesh.Trimesh(np.asarray(mesh.vertices)[used],
                         inverse.reshape(-1, 3), process=False)


def filter_components(mesh: trimesh.Trimesh, *, min_faces: int = 1000,
                      min_fraction: float = 0.5) -> trimesh.Trimesh:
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


def keep_largest(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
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
