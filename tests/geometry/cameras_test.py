"""Tests of jaxsc.geometry.cameras against closed forms."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsc.geometry import cameras


def _random_rigid(rng):
  q = rng.normal(size=4)
  q /= np.linalg.norm(q)
  w, x, y, z = q
  rot = np.array([
    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
  out = np.eye(4)
  out[:3, :3] = rot
  out[:3, 3] = rng.normal(size=3)
  return out


def test_kinect_matrix_and_from_k_round_trip():
  k = cameras.KINECT.K
  np.testing.assert_allclose(k, [[582.6989, 0, 320.7906],
                                 [0, 582.6989, 245.2647], [0, 0, 1]])
  again = cameras.Intrinsics.from_K(k, 640, 480)
  assert again == cameras.KINECT
  assert cameras.KINECT.shape == (480, 640)


def test_from_k_rejects_skew():
  k = cameras.KINECT.K
  k[0, 1] = 1.0
  with pytest.raises(ValueError, match="skew"):
    cameras.Intrinsics.from_K(k, 640, 480)


def test_intrinsics_reject_bad_focal_length():
  with pytest.raises(ValueError, match="focal"):
    cameras.Intrinsics(fx=0.0, fy=1.0, cx=0, cy=0, width=4, height=4)


def test_scaled_maps_pixel_centres_and_keeps_field_of_view():
  rng = np.random.default_rng(0)
  points = rng.uniform((-0.3, -0.2, 0.5), (0.3, 0.2, 2.0), size=(50, 3))
  full = cameras.KINECT
  quarter = full.scaled(0.25)
  assert quarter.shape == (120, 160)
  uv_full, _ = cameras.project(points, full)
  uv_quarter, _ = cameras.project(points, quarter)
  # The continuous image coordinate u + 0.5 scales with the image.
  np.testing.assert_allclose(uv_quarter + 0.5, (uv_full + 0.5) * 0.25,
                             rtol=1e-9, atol=1e-9)


def test_invert_rigid_matches_matrix_inverse():
  transform = _random_rigid(np.random.default_rng(1))
  np.testing.assert_allclose(cameras.invert_rigid(transform),
                             np.linalg.inv(transform), atol=1e-12)


def test_apply_transform_matches_homogeneous_product():
  rng = np.random.default_rng(2)
  transform = _random_rigid(rng)
  points = rng.normal(size=(7, 3))
  homog = np.concatenate([points, np.ones((7, 1))], axis=1) @ transform.T
  np.testing.assert_allclose(cameras.apply_transform(transform, points),
                             homog[:, :3], atol=1e-12)


def test_look_at_centres_target_and_keeps_up_upwards():
  eye, target = np.array([0.6, -0.3, 0.4]), np.array([0.0, 0.05, 0.02])
  world_to_camera = cameras.look_at(eye, target)
  rot = world_to_camera[:3, :3]
  np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
  assert np.linalg.det(rot) == pytest.approx(1.0)
  np.testing.assert_allclose(cameras.camera_center(world_to_camera), eye,
                             atol=1e-12)
  pts = cameras.apply_transform(world_to_camera,
                                np.stack([target, target + (0, 0, 0.05)]))
  uv, z = cameras.project(pts, cameras.KINECT)
  np.testing.assert_allclose(uv[0], (320.7906, 245.2647), atol=1e-9)
  assert z[0] == pytest.approx(np.linalg.norm(target - eye))
  # A point above the target appears higher (smaller row), same column.
  assert uv[1, 1] < uv[0, 1]
  assert uv[1, 0] == pytest.approx(uv[0, 0], abs=1e-9)


def test_look_at_roll_turns_the_image():
  eye, target = np.array([1.0, 0.0, 0.0]), np.zeros(3)
  above = np.array([[0.0, 0.0, 0.1]])
  roll = np.deg2rad(30.0)
  straight = cameras.apply_transform(cameras.look_at(eye, target), above)
  rolled = cameras.apply_transform(cameras.look_at(eye, target, roll=roll),
                                   above)
  # Straight: the point is straight up in the image, (0, -0.1).
  np.testing.assert_allclose(straight[0, :2], (0.0, -0.1), atol=1e-12)
  # Camera turned clockwise: the scene turns counter-clockwise on screen
  # (towards -x for a point at the top).
  np.testing.assert_allclose(
    rolled[0, :2], (-0.1 * np.sin(roll), -0.1 * np.cos(roll)), atol=1e-12)


def test_look_at_rejects_vertical_axis_parallel_to_up():
  with pytest.raises(ValueError, match="parallel"):
    cameras.look_at((0, 0, 1), (0, 0, 0))


def test_backproject_then_splat_round_trips_depth():
  rng = np.random.default_rng(3)
  intr = cameras.KINECT.scaled(0.125)
  depth = rng.uniform(0.3, 2.0, size=intr.shape).astype(np.float32)
  depth[rng.uniform(size=intr.shape) < 0.3] = 0.0
  points, pixels = cameras.backproject(depth, intr)
  assert len(points) == np.count_nonzero(depth)
  np.testing.assert_array_equal(points[:, 2], depth[pixels[:, 1],
                                                    pixels[:, 0]])
  uv, _ = cameras.project(points.astype(np.float64), intr)
  np.testing.assert_allclose(uv, pixels, atol=1e-4)
  np.testing.assert_allclose(cameras.depth_from_points(points, intr), depth,
                             rtol=1e-6)


def test_backproject_follows_pixel_ray_convention():
  intr = cameras.Intrinsics(fx=100.0, fy=50.0, cx=2.0, cy=1.0, width=4,
                            height=3)
  depth = np.zeros((3, 4), np.float32)
  depth[2, 3] = 2.0
  points, pixels = cameras.backproject(depth, intr)
  np.testing.assert_array_equal(pixels, [[3, 2]])
  np.testing.assert_allclose(points, [[(3 - 2) / 100 * 2, (2 - 1) / 50 * 2,
                                       2.0]], rtol=1e-6)


def test_backproject_mask_and_shape_errors():
  intr = cameras.KINECT.scaled(0.05)
  depth = np.ones(intr.shape, np.float32)
  mask = np.zeros(intr.shape, bool)
  mask[0, :5] = True
  points, pixels = cameras.backproject(depth, intr, mask=mask)
  np.testing.assert_array_equal(pixels[:, 1], 0)
  assert len(points) == 5
  with pytest.raises(ValueError, match="intrinsics"):
    cameras.backproject(np.ones((3, 3)), intr)


def test_depth_from_points_keeps_nearest_and_drops_outside():
  intr = cameras.Intrinsics(fx=10.0, fy=10.0, cx=1.0, cy=1.0, width=3,
                            height=3)
  points = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.0, 0.0, 3.0],
                     [5.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
  depth = cameras.depth_from_points(points, intr)
  expected = np.zeros((3, 3), np.float32)
  expected[1, 1] = 1.0
  np.testing.assert_array_equal(depth, expected)


def test_project_marks_points_behind_camera_and_runs_in_jax():
  points = np.array([[0.1, 0.2, 1.0], [0.1, 0.2, -1.0]])
  uv, z = cameras.project(points, cameras.KINECT)
  assert np.isfinite(uv[0]).all() and np.isnan(uv[1]).all()
  uv_j, _ = cameras.project(jnp.asarray(points), cameras.KINECT, xnp=jnp)
  np.testing.assert_allclose(np.asarray(uv_j)[0], uv[0], rtol=1e-5)
  assert np.isnan(np.asarray(uv_j)[1]).all()
