"""Exact inside/outside tests for a watertight mesh, fast enough to label.

Labelling needs occupancy of 100k points under up to ~37 rotated poses per
view. `trimesh.Trimesh.contains` (embree) manages ~0.6 M points/s here, so
the oracle precomputes a voxel grid once: cells the surface cannot cross are
answered by lookup. A point in the thin band of cells around the surface
casts a short ray up its column to the first decided cell and counts the
crossings on the way: its answer is that cell's, flipped once per crossing.
The ray stops after a cell or two, where a full parity ray would cross the
whole mesh, and is cast in one direction instead of trimesh's two.
"""

from __future__ import annotations

import embreex.mesh_construction
import embreex.rtcore_scene
import numpy as np
import trimesh

from jaxsc.shapes import voxels
from jaxsc.shapes.shape import axis_rotation

OUTSIDE, INSIDE, NEAR_SURFACE = 0, 1, 2

# Straight up: the ray stays in its column, and runs parallel to vertical
# faces instead of grazing them. A ray through a shared edge or vertex
# reports one of its triangles once, which counts the crossing right.
_UP = np.array([0.0, 0.0, 1.0])
# Step past a hit, relative to the mesh size: more than float32 round-off
# at unit scale, less than any wall the oracle must resolve.
_STEP = 1e-6
_MAX_CROSSINGS = 64


class OccupancyOracle:
  """Occupancy of a watertight mesh at arbitrary points.

  Exact away from the surface: cells the surface cannot cross are looked
  up, the rest is decided by Embree rays, in float32, so points within
  ~1e-6 of the mesh size from the surface are a matter of round-off.

  Attributes:
    mesh: the mesh asked about.
    grid: the `voxels.VoxelGrid` over its bounds.
    cells: `grid.shape` uint8, OUTSIDE, INSIDE or NEAR_SURFACE per cell.
  """

  def __init__(self, mesh: trimesh.Trimesh, resolution: int = 256):
    """Precomputes the cell grid.

    Args:
      mesh: a watertight triangle mesh, any frame and scale.
      resolution: cells along the longest side of the mesh's bounds.

    Raises:
      ValueError: if `mesh` is empty or not watertight.
    """
    if len(mesh.faces) == 0:
      raise ValueError("mesh has no faces")
    if not mesh.is_watertight:
      raise ValueError("mesh is not watertight: inside/outside undefined")
    self.mesh = mesh
    # Two empty layers: the surface's cells reach at most one cell past the
    # bounds, so the outer layer is free and far points can be clipped
    # onto it instead of being tested against the grid's box.
    self.grid = voxels.VoxelGrid.around(mesh.bounds, resolution, pad=2)
    inside, broken = voxels.parity_fill(mesh, self.grid)
    cells = inside.astype(np.uint8)
    cells[voxels.surface_cells(mesh, self.grid) | broken] = NEAR_SURFACE
    self.cells = cells
    self._flat = cells.ravel()
    self._strides = np.array([cells.shape[1] * cells.shape[2],
                              cells.shape[2], 1])
    self._next_decided = _next_decided_up(cells).ravel()
    self._rays = _SegmentCaster(mesh)

  def contains(self, points: np.ndarray) -> np.ndarray:
    """Whether each point is inside the mesh.

    Args:
      points: `(m, 3)` float, in the mesh's frame.

    Returns:
      `(m,)` bool.
    """
    points = _as_points(points, "points")
    state = self._flat[self._cell_index(points)]
    out = state == INSIDE
    near = np.flatnonzero(state == NEAR_SURFACE)
    if near.size:
      out[near] = self._contains_near(points[near])
    return out

  def _contains_near(self, points: np.ndarray) -> np.ndarray:
    """Exact test of points in surface cells by short rays up the column."""
    index = self._cell_index(points)
    top = self._next_decided[index]
    z = self.grid.origin[2] + (top + 0.5) * self.grid.size
    length = (z - points[:, 2]) / _UP[2]
    ends = points + length[:, None] * _UP
    end_inside = self._flat[self._cell_index(ends)].astype(np.int64)
    # Walking from the point to the end, entering adds one to the
    # occupancy and leaving takes one away.
    net = self._rays.net_exits(points, length)
    out = end_inside + net
    # Anything but 0 or 1 means a grazing hit at an edge, and a column may
    # have no decided cell above: both rare, both left to trimesh's two-way
    # ray test.
    fallback = (out < 0) | (out > 1) | (top >= self.cells.shape[2])
    out = out == 1
    if fallback.any():
      out[fallback] = self.mesh.ray.contains_points(points[fallback])
    return out

  def _cell_index(self, points: np.ndarray) -> np.ndarray:
    """`(m,)` flat index of each point's cell, far points on the border."""
    scaled = (points - self.grid.origin) * (1.0 / self.grid.size)
    np.clip(scaled, 0.0, np.asarray(self.cells.shape) - 1.0, out=scaled)
    index = scaled.astype(np.int64)
    # Elementwise, not `@`: a BLAS call per query batch stalls when the
    # cores are shared.
    return (index[:, 0] * self._strides[0] + index[:, 1] * self._strides[1]
            + index[:, 2])

  def contains_rotated(self, points: np.ndarray, angles: np.ndarray,
                       axis_point: np.ndarray,
                       axis_dir: np.ndarray) -> np.ndarray:
    """Occupancy of the mesh turned by each angle about an axis.

    The mesh is never moved: each pose's query points are turned back by
    the inverse rotation instead, so nothing is rebuilt per angle.

    Args:
      points: `(m, 3)` float query points.
      angles: `(k,)` radians, right-handed about `axis_dir`.
      axis_point: `(3,)` a point on the rotation axis.
      axis_dir: `(3,)` the axis direction.

    Returns:
      `(k, m)` bool; row i is the occupancy of the mesh rotated by
      `angles[i]`.
    """
    points = _as_points(points, "points")
    angles = np.asarray(angles, dtype=np.float64)
    if angles.ndim != 1:
      raise ValueError(f"angles must be (k,), got shape {angles.shape}")
    out = np.empty((len(angles), len(points)), dtype=bool)
    for i, angle in enumerate(angles):
      inverse = axis_rotation(axis_point, axis_dir, -angle)
      out[i] = self.contains(_transformed(points, inverse))
    return out


def _transformed(points: np.ndarray, transform: np.ndarray) -> np.ndarray:
  """`(m, 3)` points moved by a `(4, 4)` rigid transform, without BLAS."""
  rot, shift = transform[:3, :3], transform[:3, 3]
  return (points[:, :1] * rot[:, 0] + points[:, 1:2] * rot[:, 1]
          + points[:, 2:] * rot[:, 2] + shift)


def _next_decided_up(cells: np.ndarray) -> np.ndarray:
  """Per cell, the z index of the first cell at or above it that is not a
  surface cell (`cells.shape[2]` if none): `cells.shape` int32."""
  nz = cells.shape[2]
  index = np.where(cells != NEAR_SURFACE, np.arange(nz, dtype=np.int32), nz)
  return np.minimum.accumulate(index[..., ::-1], axis=-1)[..., ::-1]


class _SegmentCaster:
  """Surface crossings on segments `p + t * _UP`, `0 <= t < length`, by
  Embree (float32, so the mesh is centred and scaled to unit size)."""

  def __init__(self, mesh: trimesh.Trimesh):
    self._center = 0.5 * (mesh.bounds[0] + mesh.bounds[1])
    self._scale = 1.0 / float(np.max(mesh.extents))
    self._scene = embreex.rtcore_scene.EmbreeScene()
    embreex.mesh_construction.TriangleMesh(
        scene=self._scene,
        vertices=((mesh.vertices - self._center) * self._scale).astype(
            np.float32),
        indices=np.asarray(mesh.faces, dtype=np.int32))
    outward = 1.0 if mesh.volume > 0 else -1.0
    self._leaves = outward * (mesh.face_normals @ _UP) > 0

  def net_exits(self, points: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Crossings out of the solid minus crossings into it, per segment.

    Args:
      points: `(n, 3)` segment starts, in the mesh's frame.
      length: `(n,)` segment lengths.

    Returns:
      `(n,)` int64; segments with more than `_MAX_CROSSINGS` hits get a
      value no valid walk gives (so callers distrust them).
    """
    origin = ((points - self._center) * self._scale).astype(np.float32)
    remaining = (length * self._scale).astype(np.float32)
    net = np.zeros(len(points), dtype=np.int64)
    last = np.full(len(points), -1, dtype=np.int32)
    live = np.arange(len(points))
    up = _UP.astype(np.float32)
    for _ in range(_MAX_CROSSINGS):
      hit = self._scene.run(
          origin[live], np.ascontiguousarray(np.broadcast_to(up, (
              live.size, 3))), dists=remaining[live].copy(), output=1)
      hit_mask = hit["primID"] >= 0
      live, tfar, prim = (live[hit_mask], hit["tfar"][hit_mask],
                          hit["primID"][hit_mask])
      if live.size == 0:
        return net
      # A ray re-reporting the triangle it just left is not a crossing.
      new = prim != last[live]
      net[live] += new * np.where(self._leaves[prim], 1, -1)
      last[live] = prim
      advance = tfar + np.float32(_STEP)
      origin[live] += advance[:, None] * up
      remaining[live] -= advance
      live = live[remaining[live] > 0]
    net[live] = 2 * _MAX_CROSSINGS
    return net


def _as_points(points, name: str) -> np.ndarray:
  """`points` as `(m, 3)` float64, or a ValueError naming the argument."""
  points = np.asarray(points, dtype=np.float64)
  if points.ndim != 2 or points.shape[1] != 3:
    raise ValueError(f"{name} must be (m, 3), got shape {points.shape}")
  if not np.all(np.isfinite(points)):
    raise ValueError(f"{name} holds NaN or infinite coordinates")
  return points
