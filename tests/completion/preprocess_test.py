"""Tests of jaxsc.completion.preprocess: cleanup of real clouds vs. truth."""

import numpy as np
import pytest

from jaxsc.completion import preprocess
from jaxsc.geometry import cameras
from jaxsc.io.errors import InputError


def _blob(rng, centre, count, radius=0.03):
  return centre + rng.uniform(-radius, radius, (count, 3))


def test_drop_nonfinite():
  points = np.array([[0, 0, 1], [np.nan, 0, 1], [0, np.inf, 1], [1, 1, 1.0]])
  kept, dropped = preprocess.drop_nonfinite(points)
  assert dropped == 2
  np.testing.assert_array_equal(kept, points[[0, 3]])


def test_clean_warns_about_nan_and_refuses_too_few():
  rng = np.random.default_rng(0)
  points = _blob(rng, (0, 0, 0.6), 200, 0.05)
  points[:20] = np.nan
  out = preprocess.clean(points, preprocess.Cleanup(), source="v.ply")
  assert len(out.points) == 180 and out.counts["finite"] == 180
  assert any("dropped 20 of 200" in w for w in out.warnings)
  points[:190] = np.inf
  with pytest.raises(InputError, match="only 10 finite points"):
    preprocess.clean(points, preprocess.Cleanup(), source="v.ply")
  with pytest.raises(InputError, match="empty"):
    preprocess.clean(np.zeros((0, 3)), preprocess.Cleanup(), source="v.ply")


def test_fit_plane_recovers_a_noisy_table_despite_a_larger_wall():
  rng = np.random.default_rng(1)
  table = np.c_[rng.uniform(-1, 1, (3000, 2)), rng.normal(-0.5, 0.002, 3000)]
  wall = np.c_[rng.normal(2.0, 0.002, 5000), rng.uniform(-1, 1, (5000, 2))]
  points = np.concatenate([table, wall])
  free = preprocess.fit_plane(points, 0.006, 500, rng)
  np.testing.assert_allclose(np.abs(free[:3]), (1, 0, 0), atol=1e-2)
  up = preprocess.fit_plane(points, 0.006, 500, rng, up=np.array([0, 0, 1.0]),
                            max_tilt_deg=20)
  np.testing.assert_allclose(np.abs(up[:3]), (0, 0, 1), atol=1e-2)
  assert abs(abs(up[3]) - 0.5) < 2e-3


def test_plane_removal_keeps_the_mug_and_drops_the_table(table_view):
  view = table_view
  cleanup = preprocess.Cleanup(remove_plane=True)
  out = preprocess.clean(view.points_cam, cleanup, source="v",
                         camera_to_gravity=view.camera_to_gravity,
                         gravity_known=True)
  points = view.points_cam.astype(np.float64)
  kept = {tuple(p) for p in out.points}
  table = [tuple(p) for p in points[view.table_mask]]
  mug = [tuple(p) for p in points[~view.table_mask]]
  assert sum(p in kept for p in table) <= 0.01 * len(table)
  # Points within 2 x 6 mm of the table go too: the mug's foot.
  assert sum(p in kept for p in mug) >= 0.8 * len(mug)
  # The plane is z = 0 of the world, in gravity coordinates.
  world_to_gravity = view.camera_to_gravity @ view.world_to_camera
  on_plane = cameras.apply_transform(world_to_gravity, np.zeros(3))
  assert abs(out.plane[:3] @ on_plane + out.plane[3]) < 2e-3


def test_largest_cluster_and_outliers():
  rng = np.random.default_rng(2)
  big, small = _blob(rng, (0, 0, 0.5), 800), _blob(rng, (0.3, 0, 0.5), 300)
  points = np.concatenate([big, small])
  keep = preprocess.largest_cluster(points, 0.01)
  np.testing.assert_array_equal(keep, np.arange(1100) < 800)
  labels = preprocess.cluster_labels(points, 0.01)
  assert len(np.unique(labels)) == 2
  far = np.array([[1.0, 1.0, 1.0], [-1.0, 0.5, 0.2]])
  inliers = preprocess.statistical_inliers(np.concatenate([big, far]), 20,
                                           3.0)
  assert inliers[:800].mean() > 0.97 and not inliers[800:].any()


def test_crop_box_in_a_given_frame():
  rng = np.random.default_rng(5)
  near, far = _blob(rng, (0, 0, 1), 100), _blob(rng, (0.5, 0, 1), 60)
  shift = np.eye(4)
  shift[:3, 3] = (-0.5, 0.0, 0.0)
  cleanup = preprocess.Cleanup(crop=((-0.1, -0.1, 0.9), (0.1, 0.1, 1.1)))
  out = preprocess.clean(np.concatenate([near, far]), cleanup, source="v",
                         crop_transform=shift)
  np.testing.assert_array_equal(out.points, far)
  assert out.counts == {"input": 160, "finite": 160, "crop": 60}


@pytest.mark.parametrize("scale,units,problem", [
  (1000.0, "m", "pass --units mm"),
  (100.0, "m", "pass --units cm"),
  (0.001, "m", "far too small"),
])
def test_scale_check_suggests_the_unit_flag(scale, units, problem):
  rng = np.random.default_rng(3)
  points = _blob(rng, (0, 0, 0.5), 300, 0.05) * scale
  with pytest.raises(InputError, match=problem):
    preprocess.check_scale(points, units, "v.ply")


def test_scale_check_accepts_mugs_and_warns_on_scenes():
  rng = np.random.default_rng(4)
  assert preprocess.check_scale(_blob(rng, (0, 0, 0.5), 300, 0.05), "m",
                                "v") == []
  (warning,) = preprocess.check_scale(_blob(rng, (0, 0, 0.5), 300, 1.0),
                                      "m", "v")
  assert "unusual for a mug" in warning


@pytest.mark.parametrize("kwargs", [dict(plane_distance=0.0),
                                    dict(min_points=0),
                                    dict(crop=((0, 0, 0), (0, 1, 1)))])
def test_bad_cleanup_options(kwargs):
  with pytest.raises(ValueError, match="Cleanup"):
    preprocess.Cleanup(**kwargs)


@pytest.mark.parametrize("remove_plane", [False, True])
def test_an_upside_down_gravity_is_flagged_by_the_table(table_view,
                                                        remove_plane):
  view = table_view
  cleanup = preprocess.Cleanup(remove_plane=remove_plane)

  def warnings(camera_to_gravity, points=view.points_cam):
    return preprocess.clean(points, cleanup, source="v",
                            camera_to_gravity=camera_to_gravity,
                            gravity_known=True).warnings

  assert preprocess.FLIPPED_GRAVITY not in warnings(view.camera_to_gravity)
  # Gravity negated: the frame turns half way about its x axis.
  flipped = np.diag([1.0, -1.0, -1.0, 1.0]) @ view.camera_to_gravity
  assert preprocess.FLIPPED_GRAVITY in warnings(flipped)
  # The mug cropped from its table: nothing tells up from down.
  mug = view.points_cam[~view.table_mask]
  if not remove_plane:
    assert preprocess.FLIPPED_GRAVITY not in warnings(flipped, mug)
