"""jaxsc.geometry.visibility: space a camera saw as free, from its points."""

import numpy as np
import pytest
import trimesh

from jaxsc.geometry import cameras, visibility

CAMERA = np.array([0.0, 0.0, -3.0])  # looks along +z at a unit ball


def _front_of_ball(count=4000, seed=0):
  """What a depth camera at CAMERA measures of the unit ball: rays spread
  evenly over its image (random pixels), each to its first hit."""
  rng = np.random.default_rng(seed)
  edge = np.tan(np.arcsin(1.0 / 3.0))  # the silhouette's tangent radius
  tangent = rng.uniform(-edge, edge, (count * 2, 2))
  tangent = tangent[np.linalg.norm(tangent, axis=1) < edge * 0.98][:count]
  d = np.c_[tangent, np.ones(len(tangent))]
  d /= np.linalg.norm(d, axis=1, keepdims=True)
  b = d @ CAMERA
  t = -b - np.sqrt(b ** 2 - (CAMERA @ CAMERA - 1.0))
  return CAMERA + t[:, None] * d


def test_in_front_is_free_behind_beside_and_near_the_surface_are_not():
  image = visibility.range_image(_front_of_ball(), CAMERA)
  queries = np.array([
    [0.0, 0.0, -2.0],    # between the camera and the ball
    [0.3, 0.2, -1.6],    # also in front, off the axis
    [0.0, 0.0, 0.5],     # inside the ball, behind its seen surface
    [0.0, 0.0, 2.0],     # behind the ball
    [2.0, 0.0, 0.0],     # beside the silhouette: no point there
    [0.0, 0.0, -1.02],   # within the margin of the surface
    [0.0, 0.0, -4.0],    # behind the camera
  ])
  free = visibility.seen_free(image, queries, margin=0.05)
  np.testing.assert_array_equal(free, [True, True, False, False, False,
                                       False, False])


def test_the_seen_shell_lies_just_behind_the_surface():
  image = visibility.range_image(_front_of_ball(), CAMERA)
  queries = np.array([
    [0.0, 0.0, -0.98],   # just inside the seen surface (z = -1 there)
    [0.0, 0.0, -1.005],  # just in front of it, within the margin
    [0.0, 0.0, -1.2],    # in front of it, beyond the margin
    [0.0, 0.0, -0.5],    # deeper inside than the shell
    [2.0, 0.0, 0.0],     # beside the silhouette: no point there
  ])
  shell = visibility.seen_solid(image, queries, thickness=0.1, margin=0.01)
  np.testing.assert_array_equal(shell, [True, True, False, False, False])
  # A shell that starts behind the surface leaves the surface out.
  behind = visibility.seen_solid(image, queries, 0.1, margin=-0.05)
  np.testing.assert_array_equal(behind, [False] * 5)


def test_the_frame_does_not_matter():
  points = _front_of_ball()
  rng = np.random.default_rng(1)
  # Along the measured rays, short of and past the surface.
  fraction = rng.uniform(0.3, 1.3, (3000, 1))
  queries = CAMERA + (points[:3000] - CAMERA) * fraction
  free = visibility.seen_free(visibility.range_image(points, CAMERA),
                              queries, 0.05)
  assert 0.4 < free.mean() < 0.8
  # Clear cases: well short of the surface and inside the silhouette, or
  # past the surface.
  inner = np.linalg.norm(points[:3000, :2], axis=1) < 0.6
  short, past = (fraction[:, 0] < 0.9) & inner, fraction[:, 0] > 1.0
  rotation = trimesh.transformations.random_rotation_matrix(
    np.random.default_rng(2).random(3))
  rotation[:3, 3] = [0.3, -2.0, 5.0]
  moved = visibility.range_image(cameras.apply_transform(rotation, points),
                                 cameras.apply_transform(rotation, CAMERA))
  free_moved = visibility.seen_free(
    moved, cameras.apply_transform(rotation, queries), 0.05)
  for result in (free, free_moved):
    assert result[short].all() and not result[past].any()
  # Bins turn with the frame: queries near the silhouette or the margin
  # may differ.
  assert np.mean(free != free_moved) < 0.08


def test_a_hidden_handle_is_never_seen_free():
  from completion_helpers import mug_view

  shape, view = mug_view()  # handle hidden behind the body
  object_to_camera = view.world_to_camera @ view.object_to_world
  handle = cameras.apply_transform(
    object_to_camera, trimesh.sample.volume_mesh(shape.handle_mesh, 4000))
  body = cameras.apply_transform(
    object_to_camera, trimesh.sample.volume_mesh(shape.mesh, 4000))
  image = visibility.range_image(view.points_cam, np.zeros(3))
  margin = 0.004  # metres: a few times the 1 mm sensor noise
  assert not visibility.seen_free(image, handle, margin).any()
  assert visibility.seen_free(image, body, margin).mean() < 0.01
  # The air in front of the mug is free, but near its silhouette.
  front = view.points_cam * 0.9
  assert visibility.seen_free(image, front, margin).mean() > 0.8


def test_bad_clouds():
  with pytest.raises(ValueError, match="at least one point"):
    visibility.range_image(np.zeros((0, 3)), CAMERA)
  with pytest.raises(ValueError, match="camera's centre"):
    visibility.range_image(np.array([CAMERA]), CAMERA)
  with pytest.raises(ValueError, match="80 degrees"):
    visibility.range_image(np.array([[0.0, 0, 1], [0, 0, -1.0]]),
                           np.zeros(3))
