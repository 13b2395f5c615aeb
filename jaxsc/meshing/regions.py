"""Meshes of the predicted regions, with the official post-processing.

The occupied mesh keeps its largest component (a completed object is one
piece; stray blobs are artefacts). The uncertain mesh drops components
under 1000 triangles or under half the largest, as the official
`vis_inference.py::process_mesh` does for the binary, dropout and VAE
methods; the official trinary branch skips that filter
(`filter_small=False`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from jaxsc.meshing import components, marching

if TYPE_CHECKING:
  import trimesh


def extract_occupied(values, level: float = 0.0, *, padding: float = 1.5,
                     affine=None, largest_only: bool = True
                     ) -> trimesh.Trimesh:
  """The occupied-region mesh of a logit grid.

  Args:
    values: `(r, r, r)` occupancy logits at the voxel centres (binary
      logits, a trinary class-vs-rest logit, or `logit(mean p)`).
    level: iso-level, `logit(tau)`.
    padding: the grid's cube side is `1 + padding`.
    affine: optional `(4, 4)` map from the grid's frame to the caller's.
    largest_only: keep only the largest component.

  Returns:
    The closed mesh in the caller's frame.
  """
  mesh = marching.extract_mesh(values, level, padding=padding)
  if largest_only:
    mesh = components.keep_largest(mesh)
  return mesh if affine is None else marching.transform_mesh(mesh, affine)


def extract_uncertain(values, level: float, *, padding: float = 1.5,
                      affine=None, filter_small: bool = True,
                      min_faces: int = 1000, min_fraction: float = 0.5
                      ) -> trimesh.Trimesh:
  """The uncertain-region mesh of a field, small components removed.

  Args:
    values: `(r, r, r)` field whose `{>= level}` set is the uncertain
      region: `rules.masked_field(...)` of a rule, or the trinary
      uncertain class-vs-rest logit.
    level: iso-level, `logit(tau_u)`.
    padding: the grid's cube side is `1 + padding`.
    affine: optional `(4, 4)` map from the grid's frame to the caller's.
    filter_small: apply `components.filter_components`.
    min_faces: the filter's absolute floor in triangles.
    min_fraction: the filter's floor relative to the largest component.

  Returns:
    The mesh in the caller's frame (possibly empty).
  """
  mesh = marching.extract_mesh(values, level, padding=padding)
  if filter_small:
    mesh = components.filter_components(mesh, min_faces=min_faces,
                                        min_fraction=min_fraction)
  return mesh if affine is None else marching.transform_mesh(mesh, affine)
