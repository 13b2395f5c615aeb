"""Tests of the occupancy oracle against closed forms and ray tests."""

import numpy as np
import pytest
import trimesh

from jaxsc.shapes import mugs, occupancy
from jaxsc.shapes.shape import axis_rotation

RNG = np.random.default_rng(0)


def _points(count, half):
  return RNG.uniform(-half, half, size=(count, 3))


def test_box_matches_its_formula_everywhere():
  extents = np.array([0.9, 0.5, 0.3])
  box = trimesh.creation.box(extents)
  oracle = occupancy.OccupancyOracle(box, resolution=64)
  points = _points(50_000, 0.6)
  # Some points hug the faces: a box's formula is exact up to its surface.
  face = RNG.integers(0, 3, 5_000)
  hug = _points(5_000, 0.5) * extents
  hug[np.arange(5_000), face] = (0.5 * extents[face]
                                 * RNG.choice([-1, 1], 5_000)
                                 + RNG.choice([-1e-6, 1e-6], 5_000))
  # A regular lattice puts rays through the edges of the face diagonals.
  lattice = np.stack(np.meshgrid(*[np.arange(-0.6, 0.61, 0.0125)] * 3,
                                 indexing="ij"), -1).reshape(-1, 3)
  on_face = np.any(np.isclose(np.abs(lattice), 0.5 * extents), axis=1)
  points = np.concatenate([points, hug, lattice[~on_face]])
  expected = np.all(np.abs(points) < 0.5 * extents, axis=1)
  np.testing.assert_array_equal(oracle.contains(points), expected)


def test_sphere_matches_its_formula_away_from_the_surface():
  radius = 0.4
  sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)
  oracle = occupancy.OccupancyOracle(sphere, resolution=96)
  points = _points(60_000, 0.5)
  distance = np.linalg.norm(points, axis=1)
  # The icosphere is inscribed: its faces lie at most this far inside.
  sag = radius - np.min(np.linalg.norm(sphere.triangles_center, axis=1))
  away = np.abs(distance - radius) > 2 * sag
  assert away.sum() > 30_000
  np.testing.assert_array_equal(oracle.contains(points)[away],
                                distance[away] < radius)


def test_torus_matches_its_formula_away_from_the_surface():
  major, minor = 0.3, 0.1
  torus = trimesh.creation.torus(major, minor, major_sections=128,
                                 minor_sections=64)
  oracle = occupancy.OccupancyOracle(torus, resolution=128)
  points = _points(60_000, 0.45)
  ring = np.hypot(np.linalg.norm(points[:, :2], axis=1) - major,
                  points[:, 2])
  sag = minor * (1 - np.cos(np.pi / 64)) + major * (1 - np.cos(np.pi / 128))
  away = np.abs(ring - minor) > 3 * sag
  assert away.sum() > 30_000
  inside = oracle.contains(points)
  np.testing.assert_array_equal(inside[away], ring[away] < minor)
  # The hole of the torus is free.
  assert not oracle.contains(np.zeros((1, 3)))[0]


def test_mug_matches_trimesh_ray_test_including_near_the_surface():
  mug = mugs.make_mug(3).mesh
  oracle = occupancy.OccupancyOracle(mug)
  samples, face = trimesh.sample.sample_surface(mug, 10_000, seed=1)
  offset = RNG.choice([-1, 1], size=(10_000, 1)) * RNG.uniform(
      1e-4, 5e-3, size=(10_000, 1))
  near = samples + offset * mug.face_normals[face]
  points = np.concatenate([_points(30_000, 0.55), near])
  np.testing.assert_array_equal(oracle.contains(points),
                                mug.contains(points))
  # Offsets along the outward normal leave the solid, and back enter it
  # (thin walls are thicker than 1e-2, the largest offset doubled).
  np.testing.assert_array_equal(oracle.contains(near), offset[:, 0] < 0)


def test_cells_are_consistent_with_their_centres():
  mug = mugs.make_mug(8).mesh
  oracle = occupancy.OccupancyOracle(mug, resolution=64)
  decided = np.argwhere(oracle.cells != occupancy.NEAR_SURFACE)
  pick = decided[RNG.choice(len(decided), 5_000, replace=False)]
  centres = oracle.grid.origin + (pick + RNG.uniform(0, 1, pick.shape)) * (
      oracle.grid.size)
  state = oracle.cells[pick[:, 0], pick[:, 1], pick[:, 2]]
  np.testing.assert_array_equal(mug.contains(centres),
                                state == occupancy.INSIDE)


def test_contains_rotated_agrees_with_rotating_the_mesh():
  shape = mugs.make_mug(4)
  oracle = occupancy.OccupancyOracle(shape.mesh)
  angles = np.array([0.0, 0.4, np.pi / 2, 2.5, -1.0])
  points = _points(20_000, 0.6)
  got = oracle.contains_rotated(points, angles, shape.axis_point,
                                shape.axis_dir)
  assert got.shape == (5, 20_000)
  for row, angle in zip(got, angles, strict=True):
    turned = shape.mesh.copy()
    turned.apply_transform(shape.rotation(angle))
    np.testing.assert_array_equal(row, turned.contains(points))
  np.testing.assert_array_equal(got[0], oracle.contains(points))
  assert (got[1] != got[0]).mean() > 0.01


def test_rotation_about_a_tilted_axis():
  box = trimesh.creation.box([0.6, 0.2, 0.2])
  oracle = occupancy.OccupancyOracle(box, resolution=48)
  axis_point, axis_dir = np.array([0.1, 0.0, 0.05]), np.array([1.0, 1, 1])
  points = _points(5_000, 0.6)
  got = oracle.contains_rotated(points, np.array([1.1]), axis_point,
                                axis_dir)[0]
  back = axis_rotation(axis_point, axis_dir, -1.1)
  local = points @ back[:3, :3].T + back[:3, 3]
  expected = np.all(np.abs(local) < [0.3, 0.1, 0.1], axis=1)
  np.testing.assert_array_equal(got, expected)


def test_bad_input_is_refused():
  with pytest.raises(ValueError, match="watertight"):
    occupancy.OccupancyOracle(trimesh.Trimesh(
        np.eye(3), np.array([[0, 1, 2]])))
  oracle = occupancy.OccupancyOracle(trimesh.creation.box(), resolution=8)
  assert oracle.contains(np.zeros((0, 3))).shape == (0,)
  assert oracle.contains_rotated(np.zeros((0, 3)), np.zeros(2), np.zeros(3),
                                 np.ones(3)).shape == (2, 0)
  with pytest.raises(ValueError, match="points"):
    oracle.contains(np.zeros((4, 2)))
  with pytest.raises(ValueError, match="NaN"):
    oracle.contains(np.full((1, 3), np.nan))
  with pytest.raises(ValueError, match="angles"):
    oracle.contains_rotated(np.zeros((1, 3)), np.zeros((2, 2)),
                            np.zeros(3), np.ones(3))
