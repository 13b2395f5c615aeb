"""Regular voxel grids over a mesh: surface cells and ray-parity fill.

Two facts about a triangle mesh are cheap to get on a grid and are shared by
the occupancy oracle and the mesh repair: which cells the surface may cross
(conservatively, from samples at most one cell apart), and, for the other
cells, whether they are inside (one vertical ray per grid column, parity of
the hits below each cell).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

# Columns are cast off the cell centres by these fractions of a cell so that
# axis-aligned meshes (boxes, ShapeNet's flat faces) are not hit exactly on
# their edges and vertices, where a ray may count a crossing twice or never.
_JITTER = (0.0731, -0.0419)
# Sample spacing as a fraction of the cell: below 1 so float error in the
# floor cannot push a sample two cells away from the surface it stands for.
_SPACING = 0.9
_CHUNK = 1 << 21
_MAX_HITS = 1000


@dataclasses.dataclass(frozen=True)
class VoxelGrid:
  """Cubic cells: cell `(i, j, k)` spans `origin + [i, i + 1) * size`.

  Attributes:
    origin: `(3,)` float64 corner of cell (0, 0, 0).
    size: edge length of a cell.
    shape: `(nx, ny, nz)` number of cells per axis.
  """

  origin: np.ndarray
  size: float
  shape: tuple[int, int, int]

  @classmethod
  def around(cls, bounds: np.ndarray, resolution: int,
             pad: int = 1) -> VoxelGrid:
    """A grid of `resolution` cells along the longest side of `bounds`.

    Args:
      bounds: `(2, 3)` min and max corner to cover.
      resolution: cells along the longest side, before padding.
      pad: empty cells added on each side.

    Returns:
      The grid.
    """
    bounds = np.asarray(bounds, dtype=np.float64)
    extent = bounds[1] - bounds[0]
    if resolution < 2 or not np.all(np.isfinite(extent)) or extent.max() <= 0:
      raise ValueError(
          f"need resolution >= 2 and finite non-degenerate bounds, got "
          f"resolution={resolution}, bounds={bounds.tolist()}")
    size = float(extent.max()) / resolution
    counts = np.maximum(np.ceil(extent / size - 1e-9).astype(int), 1)
    shape = tuple(int(c) + 2 * pad for c in counts)
    origin = bounds[0] - pad * size - 0.5 * (counts * size - extent)
    return cls(origin=origin, size=size, shape=shape)

  def cell_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cell indices of points.

    Args:
      points: `(m, 3)` float.

    Returns:
      `(m, 3)` int64 indices (clipped into the grid) and `(m,)` bool, True
      where the point lies inside the grid.
    """
    index = np.floor((points - self.origin) / self.size)
    shape = np.asarray(self.shape)
    inside = np.all((index >= 0) & (index < shape), axis=1)
    index = np.clip(index, 0, shape - 1).astype(np.int64)
    return index, inside


def surface_cells(mesh: trimesh.Trimesh, grid: VoxelGrid,
                  dilated: bool = True) -> np.ndarray:
  """Cells the surface of `mesh` may cross: a conservative superset.

  Samples cover every triangle with spacing under one cell, so every
  surface point lies within a cell of a sample, hence in the sample's cell
  or one of its 26 neighbours, which are all marked. (A finer spacing with
  fewer neighbours thins the band a third but costs four times the build.)

  Args:
    mesh: any triangle mesh (need not be watertight).
    grid: the grid.
    dilated: False gives only the cells holding a sample: not
      conservative, but every such cell is within a cell of the surface.

  Returns:
    `grid.shape` bool.
  """
  marked = np.zeros(grid.shape, dtype=bool)
  triangles = mesh.triangles
  spacing = grid.size * _SPACING
  per_triangle = _samples_per_triangle(triangles, spacing)
  start = 0
  while start < len(triangles):
    counts = np.cumsum(per_triangle[start:])
    stop = start + max(1, int(np.searchsorted(counts, _CHUNK)))
    points = _triangle_samples(triangles[start:stop], spacing)
    index, inside = grid.cell_of(points)
    index = index[inside]
    marked[index[:, 0], index[:, 1], index[:, 2]] = True
    start = stop
  return dilate(marked) if dilated else marked


def dilate(mask: np.ndarray) -> np.ndarray:
  """Grows a 3-d mask by one cell into all 26 neighbours.

  Args:
    mask: `(nx, ny, nz)` bool.

  Returns:
    `(nx, ny, nz)` bool.
  """
  out = mask.copy()
  for axis in range(3):
    grown = out.copy()
    lead = [slice(None)] * 3
    lag = [slice(None)] * 3
    lead[axis], lag[axis] = slice(1, None), slice(None, -1)
    grown[tuple(lead)] |= out[tuple(lag)]
    grown[tuple(lag)] |= out[tuple(lead)]
    out = grown
  return out


def _ordered(triangles: np.ndarray) -> tuple[np.ndarray, ...]:
  """Base vertex opposite the longest edge and its two edges.

  The angle opposite the longest edge is at least 60 degrees, so a lattice
  along the other two edges has well-shaped cells even for slivers.
  """
  lengths = np.linalg.norm(
      np.roll(triangles, -1, axis=1) - np.roll(triangles, 1, axis=1), axis=2)
  base = np.argmax(lengths, axis=1)
  rows = np.arange(len(triangles))
  a = triangles[rows, base]
  e1 = triangles[rows, (base + 1) % 3] - a
  e2 = triangles[rows, (base + 2) % 3] - a
  return a, e1, e2


def _lattice_counts(triangles, spacing):
  """Lattice steps along both edges of each triangle."""
  _, e1, e2 = _ordered(triangles)
  n1 = np.maximum(np.ceil(np.linalg.norm(e1, axis=1) / spacing), 1)
  n2 = np.maximum(np.ceil(np.linalg.norm(e2, axis=1) / spacing), 1)
  return n1.astype(np.int64), n2.astype(np.int64)


def _samples_per_triangle(triangles, spacing):
  n1, n2 = _lattice_counts(triangles, spacing)
  return (n1 + 1) * (n2 + 1)


def _triangle_samples(triangles: np.ndarray, spacing: float) -> np.ndarray:
  """Lattice points covering each triangle with spacing <= `spacing`.

  Keeps every corner of every lattice cell that meets the triangle, so any
  point of the triangle is within `spacing` of a kept point.

  Args:
    triangles: `(f, 3, 3)` vertices.
    spacing: largest lattice step along each edge.

  Returns:
    `(p, 3)` float64 points.
  """
  a, e1, e2 = _ordered(triangles)
  n1, n2 = _lattice_counts(triangles, spacing)
  counts = (n1 + 1) * (n2 + 1)
  tri = np.repeat(np.arange(len(triangles)), counts)
  local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts,
                                              counts)
  i = local // (n2[tri] + 1)
  j = local % (n2[tri] + 1)
  keep = (np.maximum(i - 1, 0) / n1[tri] + np.maximum(j - 1, 0) / n2[tri]
          < 1.0)
  tri, u, v = tri[keep], i[keep] / n1[tri[keep]], j[keep] / n2[tri[keep]]
  return a[tri] + u[:, None] * e1[tri] + v[:, None] * e2[tri]


def parity_fill(mesh: trimesh.Trimesh, grid: VoxelGrid,
                axis: int = 2) -> tuple[np.ndarray, np.ndarray]:
  """Inside/outside of every cell by ray parity along one grid axis.

  One ray per column of cells along `axis`, cast through the column's
  (slightly jittered) centre line.

  Args:
    mesh: a mesh; the answer means something where it is closed.
    grid: the grid.
    axis: 0, 1 or 2, the direction of the rays.

  Returns:
    `grid.shape` bool, True where the column point of the cell has an odd
    number of crossings below it; `grid.shape` bool, True in columns whose
    ray crossed the surface an odd number of times in all (a grazing hit or
    an open surface: their labels are not to be trusted).
  """
  lateral = [a for a in range(3) if a != axis]
  na, nb, n = (grid.shape[lateral[0]], grid.shape[lateral[1]],
               grid.shape[axis])
  ga, gb = np.meshgrid(
      grid.origin[lateral[0]] + (np.arange(na) + 0.5 + _JITTER[0])
      * grid.size,
      grid.origin[lateral[1]] + (np.arange(nb) + 0.5 + _JITTER[1])
      * grid.size, indexing="ij")
  origins = np.empty((na * nb, 3))
  origins[:, lateral[0]] = ga.ravel()
  origins[:, lateral[1]] = gb.ravel()
  origins[:, axis] = grid.origin[axis] - grid.size
  directions = np.zeros_like(origins)
  directions[:, axis] = 1.0
  _, ray, hits = mesh.ray.intersects_id(
      origins, directions, multiple_hits=True, max_hits=_MAX_HITS,
      return_locations=True)
  crossings = np.bincount(ray, minlength=na * nb)
  broken = np.broadcast_to((crossings % 2 == 1).reshape(na, nb, 1),
                           (na, nb, n))
  # A crossing at height t flips every cell whose centre lies above it.
  first_above = np.ceil((hits[:, axis] - grid.origin[axis]) / grid.size
                        - 0.5)
  first_above = np.clip(first_above, 0, n).astype(np.int64)
  flips = np.zeros((na * nb, n + 1), dtype=np.uint8)
  np.add.at(flips, (ray, first_above), 1)
  # uint8 overflow wraps modulo 256, which keeps the parity.
  inside = (np.cumsum(flips[:, :n], axis=1, dtype=np.uint8) % 2).astype(bool)
  order = np.argsort(lateral + [axis])
  return (np.transpose(inside.reshape(na, nb, n), order),
          np.transpose(broken, order))
