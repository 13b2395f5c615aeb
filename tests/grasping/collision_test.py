"""Tests of the batched collision checks against every kind of obstacle."""

import numpy as np
import trimesh
from absl.testing import absltest

from jaxsc.completion import lookup
from jaxsc.grasping import collision
from jaxsc.grasping import gripper as gripper_lib
from jaxsc.meshing.grid import VoxelGrid
from jaxsc.shapes import occupancy

HAND = gripper_lib.Gripper()
HALF = 0.02  # the solid: the cube [-2, 2]^3 cm


def _top_down(centre, width):
  """A grasp closing along x around `centre`, approaching from above."""
  return gripper_lib.grasp_poses(np.array([centre]), np.array([[1.0, 0, 0]]),
                                 np.array([[0, 0, -1.0]]),
                                 HAND.contact_depth)[0]


def _cases():
  """(poses, widths, expected collision) of four grasps on the cube."""
  poses = np.stack([
    _top_down([0, 0, 0], 0.04),       # fingers around the cube: free
    _top_down([0, 0, 0], 0.005),      # fingers through the cube
    _top_down([0, 0, -0.06], 0.04),   # the palm comes down into it
    _top_down([0.1, 0, 0], 0.005),    # beside it: free
  ])
  widths = np.array([0.04, 0.005, 0.04, 0.005])
  return poses, widths, np.array([False, True, True, False])


def _cube_labels(resolution=40, padding=1.5, label=1):
  """A label grid over [-0.05, 0.05]^3 holding the cube, and its transform."""
  grid = VoxelGrid(resolution, padding)
  axis = grid.axis() * 0.04  # grid cube side 2.5 * 0.04 = 0.1
  inside = np.abs(axis) <= HALF
  labels = np.zeros((resolution,) * 3, np.uint8)
  labels[np.ix_(inside, inside, inside)] = label
  bounds = np.array([[-1.25] * 3, [1.25] * 3])
  scale = np.diag([0.04, 0.04, 0.04, 1.0])
  return labels, lookup.index_to_output(bounds, resolution, scale)


def _random_grasps(count, seed, spread=0.06):
  rng = np.random.default_rng(seed)
  axes = rng.normal(size=(count, 3))
  axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
  approach = np.cross(axes, rng.normal(size=(count, 3)))
  approach /= np.linalg.norm(approach, axis=-1, keepdims=True)
  centres = rng.uniform(-spread, spread, (count, 3))
  poses = gripper_lib.grasp_poses(centres, axes, approach, 0.02)
  return poses, rng.uniform(0.0, 0.08, count)


def _lattice_reference(lattice, poses, widths):
  """`(g, p, 3)` lattice points moved by each pose, in plain numpy."""
  local = np.broadcast_to(lattice.base, (len(poses), *lattice.base.shape))
  local = local.astype(np.float64).copy()
  local[..., 0] += 0.5 * HAND.opening(widths)[:, None] * lattice.side[None]
  return (np.einsum("gij,gpj->gpi", poses[:, :3, :3], local)
          + poses[:, None, :3, 3])


class BoxLatticeTest(absltest.TestCase):

  def test_covers_every_face_and_the_inside_of_each_box(self):
    lattice = collision.BoxLattice.of(HAND, 0.005)
    centres, half = HAND.boxes(0.0)
    for box in range(3):
      points = lattice.base[lattice.side == [-1, 1, 0][box]]
      np.testing.assert_allclose(points.min(0), centres[box] - half[box],
                                 atol=1e-7)
      np.testing.assert_allclose(points.max(0), centres[box] + half[box],
                                 atol=1e-7)
      # Neighbours on the faces are at most one spacing apart.
      for axis in range(3):
        steps = np.diff(np.unique(np.round(points[:, axis], 6)))
        self.assertLessEqual(steps.max(), 0.005 + 1e-6)


class ObstacleTest(absltest.TestCase):

  cube = trimesh.creation.box((2 * HALF,) * 3)

  def test_points(self):
    poses, widths, expected = _cases()
    rng = np.random.default_rng(0)
    points = np.concatenate([self.cube.sample(4000),
                             rng.uniform(-HALF, HALF, (4000, 3))])
    np.testing.assert_array_equal(
      collision.point_collisions(HAND, poses, widths, points, chunk_size=4),
      expected)

  def test_points_between_the_fingers_are_no_collision(self):
    poses, widths, _ = _cases()
    free = collision.point_collisions(HAND, poses[:1], widths[:1],
                                      np.zeros((1, 3)), chunk_size=4)
    np.testing.assert_array_equal(free, [False])

  def test_label_grid(self):
    poses, widths, expected = _cases()
    labels, transform = _cube_labels()
    grid = collision.RegionGrid.from_labels(labels, transform)
    hits = collision.grid_collisions(HAND, poses, widths, grid,
                                     spacing=0.0025, chunk_size=4)
    np.testing.assert_array_equal(hits["occupied"], expected)
    np.testing.assert_array_equal(hits["uncertain"], False)

  def test_mesh_occupancy_grid_and_exact_oracle(self):
    poses, widths, expected = _cases()
    grid = collision.RegionGrid.from_meshes({"cube": self.cube}, 0.0025,
                                            oracle_resolution=32)
    np.testing.assert_array_equal(
      collision.grid_collisions(HAND, poses, widths, grid,
                                chunk_size=4)["cube"], expected)
    oracle = occupancy.OccupancyOracle(self.cube, 32)
    np.testing.assert_array_equal(
      collision.function_collisions(oracle.contains, HAND, poses, widths,
                                    chunk_size=4), expected)

  def test_table(self):
    poses, widths, _ = _cases()
    np.testing.assert_array_equal(
      collision.table_collisions(HAND, poses, widths, height=-0.03),
      [False, False, True, False])


class ReferenceTest(absltest.TestCase):

  def test_points_match_a_numpy_box_test(self):
    poses, widths = _random_grasps(300, 1)
    points = np.random.default_rng(2).uniform(-0.05, 0.05, (500, 3))
    centres, half = HAND.boxes(HAND.opening(widths))
    local = np.einsum("gji,gnj->gni", poses[:, :3, :3],
                      points[None] - poses[:, None, :3, 3])
    inside = np.all(np.abs(local[:, :, None] - centres[:, None])
                    <= half[None, None], axis=-1)
    np.testing.assert_array_equal(
      collision.point_collisions(HAND, poses, widths, points, chunk_size=64),
      inside.any(axis=(1, 2)))

  def test_filtering_removes_exactly_the_grasps_that_enter_a_region(self):
    labels, transform = _cube_labels(label=1)
    # An uncertain slab beside the cube, where a hidden handle would be.
    labels[30:34, 16:24, 12:28] = 2
    grid = collision.RegionGrid.from_labels(labels, transform)
    poses, widths = _random_grasps(200, 3)
    hits = collision.grid_collisions(HAND, poses, widths, grid,
                                     spacing=0.004, chunk_size=64)
    lattice = collision.BoxLattice.of(HAND, 0.004)
    points = _lattice_reference(lattice, poses, widths)
    index = np.round(np.einsum("ij,gpj->gpi",
                               np.linalg.inv(transform)[:3, :3], points)
                     + np.linalg.inv(transform)[:3, 3]).astype(int)
    on = np.all((index >= 0) & (index < 40), axis=-1)
    read = labels[tuple(np.clip(index, 0, 39).transpose(2, 0, 1))]
    read = np.where(on, read, 0)
    enters = (read == 2).any(axis=1)
    self.assertTrue(0 < enters.sum() < len(enters))
    np.testing.assert_array_equal(hits["uncertain"], enters)
    np.testing.assert_array_equal(hits["occupied"], (read == 1).any(axis=1))
    kept = np.flatnonzero(~hits["uncertain"])
    self.assertFalse(enters[kept].any())
    self.assertLen(kept, len(enters) - enters.sum())

  def test_dilated_grid_finds_every_voxel_centre_in_the_hand(self):
    labels, transform = _cube_labels(resolution=32)
    grid = collision.RegionGrid.from_labels(labels, transform)
    spacing = 0.006
    radius = np.sqrt(3) / 2 * (2 * spacing + grid.voxel_size)
    poses, widths = _random_grasps(200, 4)
    hits = collision.grid_collisions(HAND, poses, widths,
                                     grid.dilated(radius), spacing=spacing,
                                     chunk_size=64)
    centres = np.stack(np.nonzero(labels == 1), -1) @ transform[:3, :3].T
    centres += transform[:3, 3]
    exact = collision.point_collisions(HAND, poses, widths, centres,
                                       chunk_size=64)
    self.assertTrue(exact.any())
    self.assertFalse((exact & ~hits["occupied"]).any())

  def test_compiles_once_for_any_number_of_grasps(self):
    labels, transform = _cube_labels()
    grid = collision.RegionGrid.from_labels(labels, transform)
    collision.grid_collisions(HAND, *_random_grasps(5, 0), grid,
                              chunk_size=32)
    before = collision._grid_bits._cache_size()
    for count in (1, 31, 33, 70):
      collision.grid_collisions(HAND, *_random_grasps(count, count), grid,
                                chunk_size=32)
    self.assertEqual(collision._grid_bits._cache_size(), before)


class RegionGridTest(absltest.TestCase):

  def test_cropping_keeps_every_voxel_where_it_was(self):
    labels, transform = _cube_labels(resolution=40)
    grid = collision.RegionGrid.from_labels(labels, transform)

    def centres(g):
      index = np.stack(np.nonzero(g.bits), -1)
      return index @ g.index_to_frame[:3, :3].T + g.index_to_frame[:3, 3]

    # The cube fills 16 voxels per axis; sides round up to the multiple.
    for multiple, side in ((8, 16), (12, 24)):
      small = grid.cropped(multiple=multiple)
      self.assertEqual(small.bits.shape, (side,) * 3)
      np.testing.assert_allclose(centres(small), centres(grid))
    self.assertEqual(grid.cropped(multiple=64).bits.shape, (40, 40, 40))


if __name__ == "__main__":
  absltest.main()
