"""jaxsc.completion.carving: the uncertain region minus the seen-free space,
in completion and in threshold sweeps."""

import completion_helpers
import numpy as np
import pytest

import jaxsc
from jaxsc.completion import carving
from jaxsc.geometry import cameras
from jaxsc.meshing.grid import VoxelGrid


@pytest.fixture(scope="module")
def model(tmp_path_factory):
  path = tmp_path_factory.mktemp("model") / "tiny.npz"
  completion_helpers.write_random_model(
    path, completion_helpers.tiny_config(3), metadata={"num_points": 256})
  return jaxsc.load_model(path)


def test_carve_field_lowers_only_seen_free_region_voxels():
  res, padding = 16, 1.5
  grid = VoxelGrid(res, padding)
  centres = grid.points(np.arange(res ** 3)).reshape(res, res, res, 3)
  # A camera 2 units along -z sees a disc of points at z = 0.
  rng = np.random.default_rng(0)
  disc = rng.uniform(-0.5, 0.5, (3000, 2))
  points = np.c_[disc, np.zeros(3000)]
  center, scale = np.array([0.0, 0.0, 2.0]), 1.0  # camera at (0, 0, -2)
  level = 0.0
  uncertain = np.full((res, res, res), 1.0, np.float32)  # all uncertain
  image = carving.camera_view(points, np.ones(3000, bool), center, scale)
  carved, count = carving.carve_field(uncertain, level, image, padding)
  removed = carved < level
  assert count == removed.sum() > 0
  z = centres[..., 2]
  # Where the ray from the camera meets the disc's plane.
  hit = centres[..., :2] * 2.0 / (z + 2.0)[..., None]
  inside = (np.abs(hit) < 0.35).all(axis=-1)
  # In front of the disc and well inside its image: carved; behind: kept.
  assert removed[inside & (z < -0.2)].all()
  assert not removed[z > 0.0].any()
  assert not removed[np.abs(centres[..., 0]) > 0.7].any()  # beside it
  np.testing.assert_array_equal(carved[~removed], uncertain[~removed])


def test_completion_carves_what_the_camera_saw_through(model):
  _, view = completion_helpers.mug_view()
  kwargs = dict(points=view.points_cam, camera_to_world=view.camera_to_world,
                resolution=32, uncertain_threshold=0.05, threshold=0.9)
  plain = model.complete(carve=False, **kwargs)
  carved = model.complete(carve=True, **kwargs)
  before, after = plain.labels == 2, carved.labels == 2
  assert before.sum() > after.sum() > 0
  assert not (after & ~before).any()
  np.testing.assert_array_equal(plain.labels == 1, carved.labels == 1)
  # What went lies in front of what the camera measured (the output frame
  # is the camera's).
  assert carved.frame == "camera"
  gone = np.argwhere(before & ~after).astype(np.float64)
  camera_points = cameras.apply_transform(carved.index_to_output, gone)
  distance = np.linalg.norm(camera_points, axis=1)
  seen = np.linalg.norm(view.points_cam, axis=1)
  assert np.median(distance) < np.median(seen)
  assert carved.timings["carving"] >= 0.0
