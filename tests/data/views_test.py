"""Tests of jaxsc.data.views: placement, cameras, hidden handles."""

import numpy as np
import pytest

from jaxsc.data import views
from jaxsc.geometry import cameras
from jaxsc.render import raycast
from jaxsc.shapes import mugs

_INTR = cameras.KINECT.scaled(0.5)
_HANDLED_SEEDS = (1, 2, 4, 5, 9)  # round, round, d, d, square handles


@pytest.fixture(scope="module")
def mug():
  shape = mugs.make_mug(2)
  return shape, raycast.Renderer(shape.mesh)


def _canonical(view, points_cam):
  """Camera-frame points -> the canonical object frame."""
  transform = np.linalg.inv(view.object_to_world) @ view.camera_to_world
  return cameras.apply_transform(transform, points_cam.astype(np.float64))


def test_points_lie_on_the_posed_mesh(mug):
  shape, renderer = mug
  view = views.synthesize_view(shape, np.random.default_rng(0),
                               renderer=renderer)
  assert len(view.points_cam) > 100
  points = _canonical(view, view.points_cam)
  eye = _canonical(view, np.zeros((1, 3)))[0]
  rays = points - eye
  rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
  # Just before each point the ray is outside the solid, just after inside.
  step = 2e-3
  assert not shape.mesh.contains(points - step * rays).any()
  assert shape.mesh.contains(points + step * rays).mean() > 0.98
  np.testing.assert_array_equal(
    view.depth[view.pixels[:, 1], view.pixels[:, 0]], view.points_cam[:, 2])


def test_object_stands_on_the_table_with_its_axis_at_the_origin(mug):
  shape, _ = mug
  pose = views.object_pose(shape.mesh, shape.axis_point, size=0.12,
                           stretch=1.1, yaw=0.7)
  vertices = cameras.apply_transform(pose, shape.mesh.vertices)
  assert vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
  np.testing.assert_allclose(
    cameras.apply_transform(pose, shape.axis_point)[:2], 0.0, atol=1e-12)
  extent = np.ptp(shape.mesh.vertices, axis=0)
  assert np.ptp(vertices[:, 2]) == pytest.approx(0.12 * 1.1 * extent[2])
  np.testing.assert_allclose(pose[:3, :3] @ (1, 0, 0),
                             0.12 * np.array([np.cos(0.7), np.sin(0.7), 0]))


def test_view_at_places_the_camera_as_asked(mug):
  shape, renderer = mug
  el, ha, dist = np.deg2rad(35.0), 2.0, 0.55
  view = views.synthesize_view_at(shape, ha, el, dist, size=0.1, yaw=0.4,
                                  roll=0.1, intrinsics=_INTR,
                                  renderer=renderer)
  centre = cameras.apply_transform(view.object_to_world,
                                   shape.mesh.bounds.mean(axis=0))
  offset = cameras.camera_center(view.world_to_camera) - centre
  assert np.linalg.norm(offset) == pytest.approx(dist)
  assert np.arcsin(offset[2] / dist) == pytest.approx(el)
  handle_dir = view.object_to_world[:3, :3] @ (1.0, 0.0, 0.0)
  relative = np.arctan2(offset[1], offset[0]) - np.arctan2(handle_dir[1],
                                                           handle_dir[0])
  assert np.mod(relative, 2 * np.pi) == pytest.approx(ha)
  assert view.handle_azimuth == pytest.approx(ha)
  # Roll: the camera's x axis leaves the horizontal by sin(roll) cos(el).
  right_z = view.camera_to_world[2, 0]
  assert -right_z / np.cos(el) == pytest.approx(np.sin(0.1))


@pytest.mark.parametrize("seed", _HANDLED_SEEDS)
def test_view_opposite_the_handle_hides_it(seed):
  shape = mugs.make_mug(seed)
  renderer = raycast.Renderer(shape.mesh)

  def handle_points(handle_azimuth):
    view = views.synthesize_view_at(shape, handle_azimuth, np.deg2rad(10.0),
                                    0.6, size=0.1, intrinsics=_INTR,
                                    renderer=renderer)
    points = _canonical(view, view.points_cam)
    eye = _canonical(view, np.zeros((1, 3)))[0]
    rays = points - eye
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    # A point is on the handle iff one step on along its ray is inside it.
    return shape.handle_mesh.contains(points + 1e-3 * rays).sum(), view

  hidden, view = handle_points(np.pi)
  assert hidden == 0 and len(view.points_cam) > 500
  seen, _ = handle_points(0.0)
  assert seen > 20
  # The hidden handle lies beyond the body axis along gravity-frame +x.
  to_gravity = view.camera_to_gravity @ view.world_to_camera \
    @ view.object_to_world
  handle = cameras.apply_transform(to_gravity,
                                   shape.handle_mesh.vertices.mean(axis=0))
  axis = cameras.apply_transform(to_gravity, shape.axis_point)
  assert handle[0] > axis[0] + 0.01
  assert handle[1] == pytest.approx(axis[1], abs=0.01)


def test_random_views_respect_the_config(mug):
  shape, renderer = mug
  config = views.ViewConfig(intrinsics=_INTR)
  rng = np.random.default_rng(5)
  for _ in range(8):
    view = views.synthesize_view(shape, rng, config, renderer=renderer)
    scale = np.linalg.norm(view.object_to_world[:3, :2], axis=0)
    stretch = view.object_to_world[2, 2] / scale[0]
    assert 0.05 <= scale[0] <= 0.15 and 0.8 <= stretch <= 1.2
    assert 10.0 <= np.degrees(view.elevation) <= 80.0
    centre = cameras.apply_transform(view.object_to_world,
                                     shape.mesh.bounds.mean(axis=0))
    dist = np.linalg.norm(cameras.camera_center(view.world_to_camera)
                          - centre)
    assert 0.4 - 1e-9 <= dist <= 1.0 + 1e-9
    assert len(view.points_cam) > 50 and not view.table_mask.any()
    # The whole object is in the image: nothing touches the border.
    border = np.concatenate([view.depth[[0, -1]].ravel(),
                             view.depth[:, [0, -1]].ravel()])
    assert not border.any()
    normals = view.normals_cam
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0,
                               atol=1e-5)
    assert (np.einsum("ij,ij->i", normals, view.points_cam) < 0).all()


def test_same_seed_same_view(mug):
  shape, renderer = mug
  a = views.synthesize_view(shape, np.random.default_rng(9),
                            renderer=renderer)
  b = views.synthesize_view(shape, np.random.default_rng(9))
  np.testing.assert_array_equal(a.points_cam, b.points_cam)
  np.testing.assert_array_equal(a.world_to_camera, b.world_to_camera)


def test_table_points_lie_on_the_table_plane(mug):
  shape, renderer = mug
  view = views.synthesize_view_at(shape, 1.0, np.deg2rad(40.0), 0.6,
                                  intrinsics=_INTR, with_table=True,
                                  renderer=renderer)
  world = cameras.apply_transform(view.camera_to_world,
                                  view.points_cam.astype(np.float64))
  assert view.table_mask.sum() > 1000 and (~view.table_mask).sum() > 100
  np.testing.assert_allclose(world[view.table_mask, 2], 0.0, atol=1e-5)
  assert (world[~view.table_mask, 2] > 1e-4).all()


def test_mug_without_handle_and_bad_config():
  shape = mugs.make_mug(0)
  assert shape.handle_angle is None
  view = views.synthesize_view_at(shape, 0.0, 0.5, 0.5, intrinsics=_INTR)
  assert len(view.points_cam) > 100
  with pytest.raises(ValueError, match="elevation"):
    views.ViewConfig(elevation_deg=(10.0, 90.0))
  with pytest.raises(ValueError, match="distance"):
    views.ViewConfig(distance=(1.0, 0.5))
  with pytest.raises(ValueError, match="elevation"):
    views.synthesize_view_at(shape, 0.0, 1.6, 0.5)
  with pytest.raises(ValueError, match="another mesh"):
    views.synthesize_view_at(shape, 0.0, 0.5, 0.5, renderer=raycast.Renderer(
      mugs.make_mug(1).mesh))
