"""Marching cubes on a voxel-centre grid of logits, in the grid's frame.

The region meshed is `{values >= level}`, e.g. occupancy logits at
`logit(tau)`. The grid is padded by one voxel of a very negative value so
regions touching the cube's faces still give closed (watertight) meshes, as
the official generator does (pad -1e6). Vertices come out in the grid's
frame (`VoxelGrid.index_to_points`: the net frame for model grids), then
pass through an optional 4x4 affine to the caller's frame. Faces are wound
so normals point out of the region (positive signed volume).

`extract` returns a `mesh.Mesh` (no trimesh import: the completion path);
`extract_mesh` the same as a `trimesh.Trimesh`.
"""

from __future__ import annotations

import numpy as np
import skimage.measure

from jaxsc.meshing import mesh as mesh_lib
from jaxsc.meshing.grid import VoxelGrid

# Far below any logit a float32 network emits, and exactly representable.
PAD_VALUE = -1e6


def _check_values(values, level: float) -> np.ndarray:
  values = np.asarray(values, np.float32)
  if values.ndim != 3 or len(set(values.shape)) != 1:
    raise ValueError(f"values: expected a cubic (r, r, r) grid, got shape "
                     f"{values.shape}")
  if values.shape[0] < 2:
    raise ValueError(f"values: need at least 2 voxels per axis, got "
                     f"{values.shape}")
  if not np.isfinite(values).all():
    raise ValueError("values: contains NaN or infinite entries")
  if not np.isfinite(level) or level <= PAD_VALUE:
    raise ValueError(f"level must be finite and above {PAD_VALUE}, got "
                     f"{level}")
  return values


def transform_mesh(mesh, affine):
  """Applies a 4x4 affine to a mesh's vertices, keeping normals outward.

  Args:
    mesh: a `mesh.Mesh` or a trimesh; the result is of the same kind.
    affine: `(4, 4)` matrix acting on column vectors `[x, y, z, 1]`.

  Returns:
    A new mesh; faces are flipped if the affine mirrors (negative det).
  """
  affine = np.asarray(affine, np.float64)
  if affine.shape != (4, 4) or not np.isfinite(affine).all():
    raise ValueError(f"affine: expected a finite (4, 4) matrix, got shape "
                     f"{affine.shape}")
  linear = affine[:3, :3]
  det = np.linalg.det(linear)
  if abs(det) < 1e-12:
    raise ValueError("affine: the linear part is singular")
  vertices = np.asarray(mesh.vertices) @ linear.T + affine[:3, 3]
  faces = np.asarray(mesh.faces)
  return mesh_lib.like(mesh, vertices, faces[:, ::-1] if det < 0 else faces)


def _crop_to_region(values: np.ndarray, inside: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
  """The region's bounding box plus one voxel, and its `(3,)` origin.

  `inside` is `values >= level`, not all False. Every cell with a corner
  at or above the level lies inside the box, and the voxels outside are
  below it like the padding, so marching cubes on the crop gives the full
  grid's triangles, in the same order (vertices to float32 rounding). A
  completed mug's occupied region at 128^3 is meshed in a quarter of the
  time (13 against 51 ms here).
  """
  lo, hi = [], []
  for axis in range(3):
    hit = np.flatnonzero(inside.any(axis=tuple(a for a in range(3)
                                               if a != axis)))
    lo.append(max(int(hit[0]) - 1, 0))
    hi.append(min(int(hit[-1]) + 2, values.shape[axis]))
  crop = values[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
  return crop, np.asarray(lo, np.float64)


def extract(values, level: float = 0.0, *, padding: float = 1.5,
            affine=None) -> mesh_lib.Mesh:
  """Meshes the region `{values >= level}` of a voxel-centre grid.

  Args:
    values: `(r, r, r)` field (logits) at the centres of
      `VoxelGrid(r, padding)`, indexed `[x, y, z]`.
    level: iso-level, e.g. `logit(tau)`; 0 is `tau = 0.5`.
    padding: the grid's cube side is `1 + padding`.
    affine: optional `(4, 4)` map from the grid's frame to the caller's.

  Returns:
    A closed triangle mesh (empty if no value reaches `level`), vertices
    `(v, 3)` float64, faces `(f, 3)` int64.
  """
  values = _check_values(values, level)
  grid = VoxelGrid(values.shape[0], padding)
  inside = values >= level
  if not inside.any():
    mesh = mesh_lib.Mesh.empty()
  else:
    crop, origin = _crop_to_region(values, inside)
    padded = np.pad(crop, 1, constant_values=PAD_VALUE)
    # "ascent": values increase into the region, so skimage winds faces
    # with normals pointing down the gradient, out of the region.
    vertices, faces, _, _ = skimage.measure.marching_cubes(
      padded, level, gradient_direction="ascent")
    mesh = mesh_lib.Mesh(grid.index_to_points(vertices + (origin - 1.0)),
                         faces.astype(np.int64))
  if affine is not None:
    mesh = transform_mesh(mesh, affine)
  return mesh


def extract_mesh(values, level: float = 0.0, *, padding: float = 1.5,
                 affine=None):
  """`extract` as a `trimesh.Trimesh` (the same arguments and arrays)."""
  return extract(values, level, padding=padding, affine=affine).to_trimesh()
