"""Tests of jaxsc.geometry.frames: gravity-aligned and net frames."""

import types

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from jaxsc.data import views
from jaxsc.geometry import cameras, frames


def _gravity_from_world_pose(world_to_camera):
  return world_to_camera[:3, :3] @ np.array([0.0, 0.0, -9.81])


def _camera_to_world(eye, target, roll=0.0, up=(0.0, 0.0, 1.0)):
  return cameras.invert_rigid(cameras.look_at(eye, target, up=up, roll=roll))


def test_upright_camera_maps_forward_to_x_and_image_up_to_z():
  rot = frames.camera_to_gravity_from_gravity()[:3, :3]
  np.testing.assert_allclose(rot @ (0, 0, 1), (1, 0, 0), atol=1e-12)
  np.testing.assert_allclose(rot @ (0, -1, 0), (0, 0, 1), atol=1e-12)
  np.testing.assert_allclose(rot @ (-1, 0, 0), (0, 1, 0), atol=1e-12)


@pytest.mark.parametrize("elevation_deg", [5.0, 30.0, 60.0, 85.0])
@pytest.mark.parametrize("roll_deg", [-15.0, 0.0, 20.0])
def test_gravity_frame_is_world_up_and_optical_azimuth(elevation_deg,
                                                       roll_deg):
  el, az = np.deg2rad(elevation_deg), np.deg2rad(40.0)
  eye = 0.7 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                        np.sin(el)])
  camera_to_world = _camera_to_world(eye, np.zeros(3),
                                     roll=np.deg2rad(roll_deg))
  transform = frames.camera_to_gravity_from_extrinsic(camera_to_world)
  rot = transform[:3, :3]
  np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
  assert np.linalg.det(rot) == pytest.approx(1.0)
  np.testing.assert_allclose(transform[:3, 3], 0.0)
  world_to_gravity = transform @ cameras.invert_rigid(camera_to_world)
  # Gravity frame = world frame turned about z only, z preserved.
  np.testing.assert_allclose(world_to_gravity[:3, :3] @ (0, 0, 1), (0, 0, 1),
                             atol=1e-12)
  # The optical axis lies in the gravity frame's x-z plane, pointing +x.
  axis = rot @ (0, 0, 1)
  assert axis[1] == pytest.approx(0.0, abs=1e-12)
  assert axis[0] == pytest.approx(np.cos(el), abs=1e-12)
  from_gravity = frames.camera_to_gravity_from_gravity(
    _gravity_from_world_pose(cameras.invert_rigid(camera_to_world)))
  np.testing.assert_allclose(from_gravity, transform, atol=1e-12)


def test_vertical_optical_axis_takes_azimuth_from_image_up():
  # Looking straight down with the image's top towards world +y.
  camera_to_world = _camera_to_world((0.0, 0.0, 1.0), (0.0, 0.0, 0.0),
                                     up=(0.0, 1.0, 0.0))
  rot = frames.camera_to_gravity_from_extrinsic(camera_to_world)[:3, :3]
  world_to_gravity = rot @ camera_to_world[:3, :3].T
  np.testing.assert_allclose(world_to_gravity @ (0, 1, 0), (1, 0, 0),
                             atol=1e-12)
  # Continuous with a camera pitched slightly off vertical towards +y.
  tilted = _camera_to_world((0.0, -1e-2, 1.0), (0.0, 0.0, 0.0),
                            up=(0.0, 1.0, 0.0))
  rot_t = frames.camera_to_gravity_from_extrinsic(tilted)[:3, :3]
  np.testing.assert_allclose(rot_t @ tilted[:3, :3].T, world_to_gravity,
                             atol=1e-12)


def test_gravity_rejects_zero_vector():
  with pytest.raises(ValueError, match="zero"):
    frames.camera_to_gravity_from_gravity((0.0, 0.0, 0.0))
  with pytest.raises(ValueError, match="camera_to_world"):
    frames.camera_to_gravity_from_extrinsic(np.eye(3))


def _plane_normal(points):
  centred = points - points.mean(axis=0)
  normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
  return normal * np.sign(normal[2])


@pytest.mark.parametrize("elevation_deg, roll_deg",
                         [(12.0, -10.0), (35.0, 8.0), (60.0, 0.0),
                          (78.0, -6.0)])
def test_rendered_table_is_horizontal_in_gravity_frame(elevation_deg,
                                                       roll_deg):
  shape = types.SimpleNamespace(
    mesh=trimesh.creation.cylinder(radius=0.4, height=1.0, sections=32),
    axis_point=np.zeros(3), handle_angle=0.0)
  view = views.synthesize_view_at(
    shape, handle_azimuth=1.0, elevation=np.deg2rad(elevation_deg),
    distance=0.6, roll=np.deg2rad(roll_deg), size=0.1,
    intrinsics=cameras.KINECT.scaled(0.25), with_table=True)
  table_cam = view.points_cam[view.table_mask].astype(np.float64)
  assert len(table_cam) > 1000
  gravity = _gravity_from_world_pose(view.world_to_camera)
  for transform in (
      frames.camera_to_gravity_from_extrinsic(view.camera_to_world),
      frames.camera_to_gravity_from_gravity(gravity)):
    table = cameras.apply_transform(transform, table_cam)
    angle = np.degrees(np.arccos(min(1.0, _plane_normal(table)[2])))
    assert angle < 0.5
    # The table is below the camera by its height above the table.
    height = view.camera_to_world[2, 3]
    np.testing.assert_allclose(table[:, 2], -height, atol=1e-4)


def test_net_normalisation_is_bbox_centre_and_max_extent():
  points = np.array([[0.0, 0.0, 0.0], [2.0, 1.0, 0.5], [1.0, -1.0, 0.25]])
  center, scale = frames.net_normalisation(points)
  np.testing.assert_allclose(center, (1.0, 0.0, 0.25))
  assert scale == pytest.approx(2.0)
  net = frames.to_net(points, center, scale)
  np.testing.assert_allclose(net.max(axis=0) + net.min(axis=0), 0.0,
                             atol=1e-12)
  assert np.ptp(net, axis=0).max() == pytest.approx(1.0)
  np.testing.assert_allclose(frames.from_net(net, center, scale), points)


def test_net_normalisation_ignores_padding_numpy_and_jax():
  rng = np.random.default_rng(0)
  real = rng.normal(size=(20, 3))
  padded = np.concatenate([real, np.full((5, 3), 100.0)])
  mask = np.arange(25) < 20
  center, scale = frames.net_normalisation(padded, mask)
  ref_c, ref_s = frames.net_normalisation(real)
  np.testing.assert_allclose(center, ref_c)
  assert scale == pytest.approx(ref_s)
  center_j, scale_j = frames.net_normalisation(
    jnp.asarray(padded), jnp.asarray(mask), xnp=jnp)
  np.testing.assert_allclose(np.asarray(center_j), ref_c, rtol=1e-5)
  assert float(scale_j) == pytest.approx(ref_s, rel=1e-5)


def test_net_normalisation_errors():
  with pytest.raises(ValueError, match="no point"):
    frames.net_normalisation(np.zeros((3, 3)), np.zeros(3, bool))
  with pytest.raises(ValueError, match="zero extent"):
    frames.net_normalisation(np.ones((3, 3)))


def test_resample_subsets_or_pads_with_a_mask():
  rng = np.random.default_rng(0)
  points = rng.normal(size=(10, 3))
  fewer, mask = frames.resample(points, 4, rng)
  assert mask.all() and len(np.unique(fewer, axis=0)) == 4
  more, mask = frames.resample(points, 16, rng)
  assert mask.sum() == 10
  assert sorted(map(tuple, more[mask].astype(np.float64))) == sorted(
    map(tuple, points.astype(np.float32).astype(np.float64)))
  with pytest.raises(ValueError, match="no point"):
    frames.resample(np.zeros((0, 3)), 4, rng)
