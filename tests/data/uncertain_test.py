"""Tests of jaxsc.data.uncertain: ground-truth uncertain regions."""

import dataclasses

import numpy as np
import pytest

from jaxsc.data import poses, queries, uncertain, views
from jaxsc.geometry import cameras
from jaxsc.render import raycast
from jaxsc.shapes import meshes, mugs
from jaxsc.shapes.occupancy import OccupancyOracle

_QUERIES = queries.QueryConfig(num_uniform=40_000, num_surface=4_000)
_FEW = queries.QueryConfig(num_uniform=8_000, num_surface=1_000)
_HIDDEN = dict(handle_azimuth=np.pi, elevation=np.deg2rad(20.0),
               distance=0.6, size=0.1)
_SIDE = dict(_HIDDEN, handle_azimuth=np.deg2rad(90.0))


class _Labelled:
  """A procedural mug with queries, their occupancy and a labeller."""

  def __init__(self, shape, config=_QUERIES):
    self.shape = shape
    self.points, self.kinds = queries.sample_queries(
      shape.mesh, np.random.default_rng(0), config)
    oracle = OccupancyOracle(shape.mesh)
    self.occupancy = oracle.contains(self.points)
    self.renderer = raycast.Renderer(shape.mesh)
    self.labeller = uncertain.RegionLabeller(
      shape, self.points, self.kinds == queries.QueryKind.UNIFORM, oracle,
      self.renderer)
    self.handle = (OccupancyOracle(shape.handle_mesh).contains(self.points)
                   if shape.handle_mesh is not None else None)

  def view(self, **kwargs):
    return views.synthesize_view_at(self.shape, renderer=self.renderer,
                                    **kwargs)


@pytest.fixture(scope="module")
def mug():
  return _Labelled(mugs.make_mug(1))


@pytest.fixture(scope="module")
def hidden(mug):
  return mug.labeller.region(mug.view(**_HIDDEN))


def test_hidden_handle_lies_in_the_uncertain_region(mug, hidden):
  assert hidden.status == "ok"
  assert hidden.consistent.sum() >= 4
  labels = uncertain.labels_of(mug.occupancy, hidden.uncertain)
  handle = mug.handle & (mug.kinds == queries.QueryKind.UNIFORM)
  assert handle.sum() > 40
  assert (labels[handle] == uncertain.UNCERTAIN).mean() > 0.9


def test_region_lies_at_the_handle_height(mug, hidden):
  z = mug.points[hidden.uncertain, 2]
  handle_z = mug.points[mug.handle, 2]
  slack = 0.06  # the body-distance shell and one query spacing
  assert z.min() > handle_z.min() - slack
  assert z.max() < handle_z.max() + slack


def _azimuth_from_far_side(mug, view, points):
  """Azimuth about the body axis, 0 = straight behind the body."""
  eye = cameras.apply_transform(
    np.linalg.inv(view.object_to_world) @ view.camera_to_world,
    np.zeros(3))
  rel = points[:, :2] - mug.shape.axis_point[:2]
  far = -(eye[:2] - mug.shape.axis_point[:2])
  angle = np.arctan2(rel[:, 1], rel[:, 0]) - np.arctan2(far[1], far[0])
  return np.angle(np.exp(1j * angle))


def test_region_spans_an_arc_on_the_hidden_side(mug, hidden):
  view = mug.view(**_HIDDEN)
  azimuth = np.rad2deg(_azimuth_from_far_side(
    mug, view, mug.points[hidden.uncertain]))
  assert np.abs(azimuth).max() < 90.0
  assert azimuth.max() - azimuth.min() > 40.0
  # Every consistent pose puts the handle somewhere in the region.
  assert hidden.consistent.sum() * 5.0 < 180.0


def test_region_stays_outside_the_body(mug, hidden):
  body = mug.occupancy & ~mug.handle
  assert not (hidden.uncertain & body).any()
  distance = mug.labeller.orbit.distance_to_body(
    mug.points[hidden.uncertain], np.zeros((0, 3)))
  assert distance.min() > uncertain.UncertainConfig().shell


def test_region_avoids_space_the_camera_saw_free(mug, hidden):
  view = mug.view(**_HIDDEN)
  points = cameras.apply_transform(
    view.world_to_camera @ view.object_to_world,
    mug.points[hidden.uncertain])
  assert not uncertain.seen_free(points, view.depth, view.intrinsics,
                                 0.0).any()


def test_view_showing_the_handle_has_no_region(mug):
  region = mug.labeller.region(mug.view(**_SIDE))
  assert region.status == "handle_visible"
  assert not region.uncertain.any()


def test_mug_without_handle_has_no_region():
  shape = mugs.make_mug(0)
  assert shape.handle_mesh is None
  labelled = _Labelled(shape, _FEW)
  region = labelled.labeller.region(labelled.view(**_HIDDEN))
  assert region.status == "empty"
  assert region.consistent.all()
  assert not region.uncertain.any()


def test_same_seed_gives_the_same_labels():
  regions = []
  for _ in range(2):
    labelled = _Labelled(mugs.make_mug(1), _FEW)
    view = views.synthesize_view(labelled.shape, np.random.default_rng(3),
                                 views.ViewConfig(azimuth_deg=(170, 190),
                                                 elevation_deg=(10, 30)),
                                 labelled.renderer)
    regions.append(labelled.labeller.region(view))
  assert regions[0].status == "ok"
  np.testing.assert_array_equal(regions[0].uncertain, regions[1].uncertain)
  np.testing.assert_array_equal(regions[0].consistent,
                                regions[1].consistent)


def _shows_handle(mug, view, angle, handle_renderer):
  """Ground truth: does the object turned by `angle` show its handle?"""
  pose = view.object_to_world @ mug.shape.rotation(angle)
  depth = mug.renderer.render(view.intrinsics, view.world_to_camera,
                              pose).depth
  turned = dataclasses.replace(view, object_to_world=pose, depth=depth)
  return uncertain.handle_visible(mug.shape, turned, handle_renderer)


def test_depth_test_is_more_discriminating_than_chamfer(mug):
  config = uncertain.UncertainConfig()
  handle_renderer = raycast.Renderer(mug.shape.handle_mesh)
  accepted = {"depth": [], "chamfer": []}
  truth = []
  for azimuth, elevation in ((180.0, 20.0), (160.0, 35.0)):
    view = mug.view(**dict(_HIDDEN, handle_azimuth=np.deg2rad(azimuth),
                           elevation=np.deg2rad(elevation)))
    camera = poses.pose_camera(mug.shape, view, config.pose_pixels)
    depth = poses.render_poses(mug.renderer, mug.shape, view, camera,
                               config.angles)
    size = poses.object_size(mug.shape, view.object_to_world)
    accepted["depth"].append(poses.depth_consistency(
      depth[0], depth, size, config.depth_tolerance, config.max_unexplained))
    accepted["chamfer"].append(poses.chamfer_consistency(
      depth[0], depth, camera, size, config.chamfer_tolerance,
      config.extent_guard))
    truth.append([_shows_handle(mug, view, a, handle_renderer)
                  for a in config.angles])
  shows = np.concatenate(truth)
  by_depth = np.concatenate(accepted["depth"])
  by_chamfer = np.concatenate(accepted["chamfer"])
  # Every pose the depth test accepts, the official test accepts too ...
  assert not (by_depth & ~by_chamfer).any()
  # ... it keeps (nearly) every truly indistinguishable pose ...
  assert by_depth[~shows].mean() >= 0.95
  # ... and rejects most poses that show the handle, which Chamfer-L1
  # <= 0.01 largely lets through.
  assert by_depth[shows].mean() < 0.1
  assert by_chamfer[shows].mean() > 3 * by_depth[shows].mean()


def test_user_mesh_labels_agree_with_procedural_ones(mug, tmp_path):
  for seed in (1, 3):
    mugs.make_mug(seed).mesh.export(tmp_path / f"mug_{seed}.obj")
  loaded, refused = meshes.load_mesh_dir(tmp_path)
  assert not refused and len(loaded) == 2
  user_shape = loaded[0]
  user = uncertain.RegionLabeller(
    user_shape, mug.points, mug.kinds == queries.QueryKind.UNIFORM)
  for azimuth, elevation in ((180.0, 20.0), (200.0, 30.0)):
    kwargs = dict(_HIDDEN, handle_azimuth=np.deg2rad(azimuth),
                  elevation=np.deg2rad(elevation))
    want = mug.labeller.region(mug.view(**kwargs))
    got = user.region(views.synthesize_view_at(user_shape, **kwargs))
    assert want.status == got.status == "ok"
    iou = ((want.uncertain & got.uncertain).sum()
           / (want.uncertain | got.uncertain).sum())
    assert iou > 0.9, (azimuth, iou)
  # Without a handle mesh, pose consistency alone refuses the side view.
  side = user.region(views.synthesize_view_at(user_shape, **_SIDE))
  assert side.status == "too_few_poses"
  assert not side.uncertain.any()


def test_seen_free_marks_rays_through_empty_space():
  intrinsics = cameras.Intrinsics(fx=10.0, fy=10.0, cx=4.5, cy=4.5,
                                  width=10, height=10)
  depth = np.zeros((10, 10), np.float32)
  depth[:, :5] = 1.0  # a wall at z = 1 over the left half
  points = np.array([
    [-0.1, 0.0, 0.5],   # in front of the wall: free
    [-0.2, 0.0, 1.5],   # behind the wall: unseen
    [0.3, 0.0, 1.5],    # over background pixels: free
    [5.0, 0.0, 1.0],    # outside the image: unseen
    [0.0, 0.0, -1.0],   # behind the camera: unseen
    [-0.2, 0.0, 0.995],  # within the margin of the wall: unseen
  ])
  np.testing.assert_array_equal(
    uncertain.seen_free(points, depth, intrinsics, margin=0.01),
    [True, False, True, False, False, False])


def test_labels_put_uncertain_over_occupied():
  occupancy = np.array([False, True, False, True])
  region = np.array([False, False, True, True])
  np.testing.assert_array_equal(uncertain.labels_of(occupancy, region),
                                [0, 1, 2, 2])


def test_config_refuses_a_step_that_does_not_divide_a_turn():
  with pytest.raises(ValueError, match="step_deg"):
    uncertain.UncertainConfig(step_deg=7.0)
  assert len(uncertain.UncertainConfig(step_deg=10.0).angles) == 36
  with pytest.raises(ValueError, match="test"):
    uncertain.UncertainConfig(test="icp")
