"""Batched collision checks of the whole open hand, many grasps at once.

The hand is its three boxes in the grasp frame (gripper.py), at the
opening `gripper.opening(width)` of each grasp. Three kinds of obstacle:

  points    `point_collisions`: any point inside a box, tested exactly in
            each grasp's frame (observed points, region voxel centres);
  grids     `grid_collisions`: a `RegionGrid` of voxels marked with one
            bit per region (occupied, uncertain, an object, a handle ...);
            every box is filled with a fixed lattice of points (at most
            `spacing` apart, faces and corners included), moved by every
            pose, and each point reads the bits of the voxel it falls in;
  functions `function_collisions`: the same lattice handed to any
            `points -> inside` test (an exact mesh oracle, an occupancy
            model), for ground truth;

plus `table_collisions`, exact for a horizontal plane `z = height`.

The lattice covers each box's faces at `spacing` and its inside at
`interior * spacing` (`BoxLattice.of`): it finds every region that crosses
a face and is thicker than the spacing, and every region wholly inside a
box and thicker than the interior spacing; thinner slivers can pass
between its points. `RegionGrid.dilated(radius)` makes the test
conservative instead: with `radius >= sqrt(3) / 2 (interior * spacing +
voxel size)`, every voxel centre inside a box is found, at the price of
treating the hand as inflated by up to `radius`.

Each query is one jitted function of a fixed chunk of grasps; the host
pads the last chunk (`meshing.chunks.map_chunks`), so any number of grasps
compiles once per chunk size and lattice.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
import scipy.ndimage
import trimesh

from jaxsc.grasping.gripper import PALM, Gripper
from jaxsc.meshing import chunks
from jaxsc.shapes import occupancy

DEFAULT_SPACING = 0.005
DEFAULT_CHUNK = 256
LABEL_REGIONS = {"occupied": (1,), "uncertain": (2,)}


@dataclasses.dataclass(frozen=True, eq=False)
class BoxLattice:
  """Points filling the hand's boxes, before the opening is applied.

  A point's grasp-frame position at opening `o` is `base + side * o / 2`
  along x: fingers move with the opening, the palm does not.

  Attributes:
    base: `(p, 3)` float32 points at opening 0.
    side: `(p,)` float32 -1 (finger -x), +1 (finger +x) or 0 (palm).
    spacing: the largest gap between neighbouring points.
  """

  base: np.ndarray
  side: np.ndarray
  spacing: float

  @classmethod
  def of(cls, gripper: Gripper, spacing: float = DEFAULT_SPACING,
         interior: float = 2.0) -> BoxLattice:
    """Covers each box's faces at `spacing`, its inside at `interior` times.

    A region that enters a box crosses one of its faces, where the points
    are densest, unless it lies wholly inside; the sparser interior points
    catch those (the palm is large enough to swallow a mug's handle).

    Args:
      gripper: the hand.
      spacing: the largest gap between neighbouring points on the faces.
      interior: the interior's spacing relative to `spacing`.
    """
    if not spacing > 0 or not interior >= 1:
      raise ValueError(f"need spacing > 0 and interior >= 1, got {spacing} "
                       f"and {interior}")
    centres, half = gripper.boxes(0.0)
    base, side = [], []
    for box, (centre, size) in enumerate(zip(centres, half, strict=True)):
      points = np.concatenate([_shell(size, spacing),
                               _inside(size, spacing * interior)])
      base.append(points + centre[None])
      side.append(np.full(len(points), 0.0 if box == PALM else
                          (-1.0 if box == 0 else 1.0)))
    return cls(np.concatenate(base).astype(np.float32),
               np.concatenate(side).astype(np.float32), float(spacing))

  def __len__(self) -> int:
    return len(self.side)


@dataclasses.dataclass(frozen=True, eq=False)
class RegionGrid:
  """Voxels marked with up to 8 regions, one bit each.

  Attributes:
    bits: `(r0, r1, r2)` uint8, bit `k` set where the voxel belongs to
      region `names[k]`.
    index_to_frame: `(4, 4)` float64 maps voxel indices `(i, j, k, 1)` to
      the voxel's centre in the grasps' frame.
    names: the regions, in bit order.
  """

  bits: np.ndarray
  index_to_frame: np.ndarray
  names: tuple[str, ...]

  @classmethod
  def from_labels(cls, labels: np.ndarray, index_to_frame: np.ndarray,
                  regions: Mapping[str, tuple[int, ...]] = LABEL_REGIONS
                  ) -> RegionGrid:
    """A label grid's regions, e.g. a completion's occupied and uncertain.

    Args:
      labels: `(r0, r1, r2)` integer labels (0 free, 1 occupied, 2
        uncertain).
      index_to_frame: `(4, 4)` voxel index -> frame (a completion's
        `completion.lookup.index_to_output`).
      regions: region name -> the label values it holds.
    """
    labels = np.asarray(labels)
    if labels.ndim != 3:
      raise ValueError(f"labels must be (r0, r1, r2), got {labels.shape}")
    if not 1 <= len(regions) <= 8:
      raise ValueError(f"need 1 to 8 regions, got {len(regions)}")
    bits = np.zeros(labels.shape, np.uint8)
    for k, values in enumerate(regions.values()):
      bits |= (np.isin(labels, values).astype(np.uint8) << k)
    return cls(bits, _checked_transform(index_to_frame), tuple(regions))

  @classmethod
  def from_meshes(cls, meshes: Mapping[str, trimesh.Trimesh],
                  voxel_size: float, oracle_resolution: int = 128
                  ) -> RegionGrid:
    """The occupancy of watertight meshes, sampled at voxel centres.

    Args:
      meshes: region name -> watertight mesh, all in the grasps' frame.
      voxel_size: voxel side, in the frame's units.
      oracle_resolution: cells of each mesh's exact occupancy oracle.
    """
    if not voxel_size > 0:
      raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    bounds = np.array([m.bounds for m in meshes.values()])
    # One voxel of free margin keeps every surface inside the grid.
    lo = bounds[:, 0].min(0) - voxel_size
    shape = np.ceil((bounds[:, 1].max(0) + voxel_size - lo) / voxel_size)
    shape = tuple(int(s) + 1 for s in shape)
    transform = np.diag([voxel_size] * 3 + [1.0])
    transform[:3, 3] = lo
    centres = (np.stack(np.meshgrid(*[np.arange(s) for s in shape],
                                    indexing="ij"), -1).reshape(-1, 3)
               * voxel_size + lo[None])
    bits = np.zeros(len(centres), np.uint8)
    for k, mesh in enumerate(meshes.values()):
      inside = occupancy.OccupancyOracle(mesh, oracle_resolution).contains(
        centres)
      bits |= inside.astype(np.uint8) << k
    return cls(bits.reshape(shape), transform, tuple(meshes))

  @property
  def voxel_size(self) -> float:
    """The longest voxel side in frame units."""
    return float(np.linalg.norm(self.index_to_frame[:3, :3], axis=0).max())

  def cropped(self, multiple: int = 32) -> RegionGrid:
    """The same regions on a small box of voxels that holds them all.

    Voxels off the grid read as free, so cropping the free border changes
    no answer, and the smaller table stays in cache. Each side is rounded
    up to a multiple of `multiple` voxels (at most the grid's), so that
    the grids of different views share a few shapes, hence compilations.
    """
    full = np.array(self.bits.shape)
    # Per axis, the slices holding any marked voxel (three reductions,
    # cheaper than listing the voxels).
    used = [np.flatnonzero(self.bits.any(axis=tuple({0, 1, 2} - {a})))
            for a in range(3)]
    if not len(used[0]):
      lo, hi = np.zeros(3, int), np.ones(3, int)
    else:
      lo = np.array([u[0] for u in used])
      hi = np.array([u[-1] for u in used]) + 1
    size = np.minimum(-(-(hi - lo) // multiple) * multiple, full)
    lo = np.minimum(lo, full - size)
    hi = lo + size
    shift = np.eye(4)
    shift[:3, 3] = lo
    return RegionGrid(self.bits[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]].copy(),
                      self.index_to_frame @ shift, self.names)

  def dilated(self, radius: float) -> RegionGrid:
    """Every region grown by `radius` (frame units), region by region."""
    steps = np.linalg.norm(self.index_to_frame[:3, :3], axis=0)
    out = np.zeros_like(self.bits)
    for k in range(len(self.names)):
      mask = (self.bits >> k) & 1
      # Distance from each voxel centre to the nearest centre in the region.
      distance = scipy.ndimage.distance_transform_edt(mask == 0,
                                                      sampling=steps)
      out |= (distance <= radius).astype(np.uint8) << k
    return RegionGrid(out, self.index_to_frame, self.names)


def _axes(size: np.ndarray, spacing: float) -> list[np.ndarray]:
  """Per axis, `ceil(2 size / spacing) + 1` coordinates from -size to size."""
  return [np.linspace(-s, s, int(np.ceil(2 * s / spacing - 1e-9)) + 1)
          for s in size]


def _shell(size: np.ndarray, spacing: float) -> np.ndarray:
  """`(k, 3)` lattice points on the faces of the box `[-size, size]`."""
  axes = _axes(size, spacing)
  index = np.stack(np.meshgrid(*[np.arange(len(a)) for a in axes],
                               indexing="ij"), -1).reshape(-1, 3)
  last = np.array([len(a) - 1 for a in axes])
  face = ((index == 0) | (index == last[None])).any(axis=1)
  return np.stack([a[i] for a, i in zip(axes, index[face].T, strict=True)],
                  -1)


def _inside(size: np.ndarray, spacing: float) -> np.ndarray:
  """`(k, 3)` lattice points strictly inside the box `[-size, size]`."""
  axes = [a[1:-1] for a in _axes(size, spacing)]
  return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def grid_collisions(gripper: Gripper, poses, widths, grid: RegionGrid, *,
                    spacing: float = DEFAULT_SPACING,
                    chunk_size: int = DEFAULT_CHUNK) -> dict[str, np.ndarray]:
  """Whether each grasp's open hand enters each region of a voxel grid.

  Args:
    gripper: the hand.
    poses: `(g, 4, 4)` grasp-to-frame transforms.
    widths: `(g,)` contact widths (the hand is open at `opening(widths)`).
    grid: the regions, in the poses' frame.
    spacing: lattice spacing in the boxes; at most the voxel size to read
      every voxel a box covers.
    chunk_size: grasps per jitted call.

  Returns:
    region name -> `(g,)` bool, True where a lattice point of the hand
    falls in a voxel of that region.
  """
  lattice = BoxLattice.of(gripper, spacing)
  grid = grid.cropped()
  frame_to_index = np.linalg.inv(grid.index_to_frame).astype(np.float32)
  bits = jnp.asarray(grid.bits)
  fn = functools.partial(_grid_bits, lattice.base, lattice.side, bits,
                         frame_to_index)
  found = _map_grasps(fn, gripper, poses, widths, chunk_size)
  return {name: ((found >> k) & 1).astype(bool)
          for k, name in enumerate(grid.names)}


def point_collisions(gripper: Gripper, poses, widths, points, *,
                     chunk_size: int = DEFAULT_CHUNK) -> np.ndarray:
  """Whether any point lies inside each grasp's open hand (exact).

  Args:
    gripper: the hand.
    poses: `(g, 4, 4)` grasp-to-frame transforms.
    widths: `(g,)` contact widths.
    points: `(n, 3)` obstacle points in the poses' frame, `n >= 0`.
    chunk_size: grasps per jitted call.

  Returns:
    `(g,)` bool.
  """
  points = np.asarray(points, np.float32).reshape(-1, 3)
  if len(points) == 0:
    return np.zeros(len(np.asarray(widths)), bool)
  fn = functools.partial(_point_hits, jnp.asarray(points), gripper)
  return _map_grasps(fn, gripper, poses, widths, chunk_size)


def function_collisions(contains: Callable[[np.ndarray], np.ndarray],
                        gripper: Gripper, poses, widths, *,
                        spacing: float = DEFAULT_SPACING,
                        chunk_size: int = 64) -> np.ndarray:
  """Whether any lattice point of each open hand is inside a solid.

  Args:
    contains: `(m, 3) -> (m,)` bool occupancy test in the poses' frame,
      e.g. `shapes.occupancy.OccupancyOracle(mesh).contains` (exact) or a
      thresholded occupancy model.
    gripper: the hand.
    poses: `(g, 4, 4)` grasp-to-frame transforms.
    widths: `(g,)` contact widths.
    spacing: lattice spacing in the boxes.
    chunk_size: grasps whose lattice points go to one `contains` call.

  Returns:
    `(g,)` bool.
  """
  lattice = BoxLattice.of(gripper, spacing)
  fn = functools.partial(_lattice_points, lattice.base, lattice.side)

  def one(poses, openings):
    points = np.asarray(fn(poses, openings))
    inside = np.asarray(contains(points.reshape(-1, 3)), bool)
    return inside.reshape(points.shape[:2]).any(axis=1)

  return _map_grasps(one, gripper, poses, widths, chunk_size)


def table_collisions(gripper: Gripper, poses, widths,
                     height: float = 0.0) -> np.ndarray:
  """Whether any box corner of each open hand lies below `z = height`.

  Exact for boxes: a box crosses a plane iff one of its corners does.

  Args:
    gripper: the hand.
    poses: `(g, 4, 4)` grasp-to-frame transforms, z up in that frame.
    widths: `(g,)` contact widths.
    height: the table's z.

  Returns:
    `(g,)` bool.
  """
  poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
  centres, half = gripper.boxes(gripper.opening(np.asarray(widths)))
  signs = np.stack(np.meshgrid(*[[-1.0, 1.0]] * 3, indexing="ij"),
                   -1).reshape(8, 3)
  corners = centres[:, :, None] + half[None, :, None] * signs[None, None]
  z = (np.einsum("gj,gbcj->gbc", poses[:, 2, :3], corners)
       + poses[:, 2, 3][:, None, None])
  return (z < height).any(axis=(1, 2))


def _map_grasps(fn: Callable, gripper: Gripper, poses, widths,
                chunk_size: int) -> np.ndarray:
  """`fn(poses, openings)` over fixed chunks of grasps, gathered."""
  poses = np.asarray(poses, np.float32).reshape(-1, 4, 4)
  openings = gripper.opening(np.asarray(widths, np.float32).reshape(-1))
  if len(poses) != len(openings):
    raise ValueError(f"got {len(poses)} poses but {len(openings)} widths")
  if len(poses) == 0:
    return np.zeros(0, bool)
  total = len(poses)

  def make_chunk(start: int):
    # Repeating the last grasp pads the final chunk to the compiled size.
    index = np.minimum(np.arange(start, start + chunk_size), total - 1)
    return poses[index], openings[index]

  return chunks.map_chunks(lambda chunk: fn(*chunk), make_chunk, total,
                           chunk_size, 0)


def _moved(base, side, poses, openings):
  """The three `(g, p)` coordinates of every open hand's lattice points."""
  # Written out per coordinate instead of as a (3 x 3) matmul: every term
  # is elementwise, so XLA fuses the whole map (and the grid lookup after
  # it) into one loop over points.
  x = base[None, :, 0] + 0.5 * openings[:, None] * side[None, :]
  y, z = base[None, :, 1], base[None, :, 2]
  return tuple(poses[:, i, 0, None] * x + poses[:, i, 1, None] * y
               + poses[:, i, 2, None] * z + poses[:, i, 3, None]
               for i in range(3))


@jax.jit
def _lattice_points(base, side, poses, openings):
  """`(g, p, 3)` lattice points of every open hand in the frame."""
  return jnp.stack(_moved(base, side, poses, openings), axis=-1)


@jax.jit
def _grid_bits(base, side, bits, frame_to_index, poses, openings):
  """`(g,)` uint8 OR of the region bits under every lattice point."""
  # Composing the poses with the grid's inverse first moves each lattice
  # point straight into index space with one affine map.
  to_index = jnp.einsum("ij,gjk->gik", frame_to_index, poses)
  index = [jnp.round(c).astype(jnp.int32)
           for c in _moved(base, side, to_index, openings)]
  r0, r1, r2 = bits.shape
  inside = ((index[0] >= 0) & (index[0] < r0) & (index[1] >= 0)
            & (index[1] < r1) & (index[2] >= 0) & (index[2] < r2))
  # Points off the grid read the zero appended past its last voxel.
  flat = jnp.where(inside, (index[0] * r1 + index[1]) * r2 + index[2],
                   r0 * r1 * r2)
  table = jnp.concatenate([bits.reshape(-1), jnp.zeros(1, jnp.uint8)])
  found = jnp.take(table, flat, mode="clip")
  return jax.lax.reduce(found, jnp.uint8(0), jax.lax.bitwise_or, (1,))


@functools.partial(jax.jit, static_argnums=(1,))
def _point_hits(points, gripper, poses, openings):
  """`(g,)` bool: any point inside any box of each open hand."""
  rotation, origin = poses[:, :3, :3], poses[:, :3, 3]
  # Grasp-frame coordinates R^T (p - t), written out per coordinate so that
  # XLA fuses the map and the box tests into one loop over points.
  shift = jnp.einsum("gji,gj->gi", rotation, origin)
  x, y, z = (sum(rotation[:, j, i, None] * points[None, :, j]
                 for j in range(3)) - shift[:, i, None] for i in range(3))
  length = gripper.finger_length
  px, py, pz = (0.5 * s for s in gripper.palm_size)
  inner = 0.5 * openings[:, None]
  fingers = ((jnp.abs(x) >= inner)
             & (jnp.abs(x) <= inner + gripper.finger_thickness)
             & (jnp.abs(y) <= 0.5 * gripper.finger_breadth)
             & (z >= -length) & (z <= 0.0))
  palm = ((jnp.abs(x) <= px) & (jnp.abs(y) <= py)
          & (z >= -length - 2.0 * pz) & (z <= -length))
  return jnp.any(fingers | palm, axis=1)


def _checked_transform(transform) -> np.ndarray:
  transform = np.asarray(transform, np.float64)
  if transform.shape != (4, 4) or not np.isfinite(transform).all():
    raise ValueError(f"index_to_frame must be a finite (4, 4), got "
                     f"{transform.shape}")
  return transform
