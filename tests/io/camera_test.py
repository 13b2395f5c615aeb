"""Tests of jaxsc.io.camera: intrinsics, poses, gravity and sidecars."""

import json

import numpy as np
import pytest

from jaxsc.geometry import cameras
from jaxsc.io import camera
from jaxsc.io.errors import InputError

_K = [[500.0, 0.0, 319.5], [0.0, 510.0, 239.5], [0.0, 0.0, 1.0]]


def _expected(width=640, height=480):
  return cameras.Intrinsics(500.0, 510.0, 319.5, 239.5, width, height)


@pytest.mark.parametrize("spec", [
  ["500", "510", "319.5", "239.5"],
  (500, 510, 319.5, 239.5),
  np.array(_K),
  [str(v) for row in _K for v in row],
  {"fx": 500, "fy": 510, "cx": 319.5, "cy": 239.5},
  {"intrinsics": {"K": _K, "width": 640, "height": 480}},
  cameras.Intrinsics(500.0, 510.0, 319.5, 239.5, 640, 480),
])
def test_intrinsics_forms_agree(spec):
  assert camera.parse_intrinsics(spec, 640, 480) == _expected()


@pytest.mark.parametrize("suffix,text", [
  (".json", json.dumps({"fx": 500, "fy": 510, "cx": 319.5, "cy": 239.5})),
  (".txt", "500 510 319.5 239.5\n"),
  (".txt", "500, 0, 319.5\n0, 510, 239.5\n0, 0, 1\n"),
])
def test_intrinsics_files(tmp_path, suffix, text):
  path = tmp_path / f"k{suffix}"
  path.write_text(text)
  assert camera.parse_intrinsics([str(path)], 640, 480) == _expected()


@pytest.mark.parametrize("spec,problem", [
  (["1", "2", "3"], "expected 4 numbers"),
  (["0", "1", "2", "3"], "focal lengths"),
  (["a", "b", "c", "d"], "expected numbers"),
  (["missing.json"], "no such file"),
  ({"fx": 1, "fy": 1}, "lack"),
  ({"fx": 1, "fy": 1, "cx": 1, "cy": 1, "width": 320, "height": 240},
   "320x240 image but the depth image is 640x480"),
  ([1, 0.5, 0, 0, 1, 0, 0, 0, 1], "zero skew"),
])
def test_bad_intrinsics(spec, problem):
  with pytest.raises(InputError, match=problem):
    camera.parse_intrinsics(spec, 640, 480)


def _pose():
  return cameras.invert_rigid(cameras.look_at((0.5, 0.2, 0.4), (0, 0, 0)))


def test_pose_forms_agree(tmp_path):
  pose = _pose()
  np.testing.assert_allclose(camera.parse_pose(pose.ravel().tolist()), pose)
  np.testing.assert_allclose(
    camera.parse_pose([str(v) for v in pose[:3].ravel()]), pose)
  (tmp_path / "p.json").write_text(json.dumps(
    {"camera_to_world": pose.tolist()}))
  np.testing.assert_allclose(camera.parse_pose(str(tmp_path / "p.json")),
                             pose)
  np.save(tmp_path / "p.npy", pose)
  np.testing.assert_allclose(camera.parse_pose([str(tmp_path / "p.npy")]),
                             pose)


@pytest.mark.parametrize("values,problem", [
  (np.eye(4)[:2].ravel(), "expected 16 numbers"),
  (np.diag([2.0, 1.0, 1.0, 1.0]).ravel(), "not rigid"),
  (np.diag([-1.0, 1.0, 1.0, 1.0]).ravel(), "not rigid"),
  ([np.nan] * 16, "NaN"),
])
def test_bad_poses(values, problem):
  with pytest.raises(InputError, match=problem):
    camera.parse_pose(values)


def test_gravity_is_normalised_and_checked():
  np.testing.assert_allclose(camera.parse_gravity(["0", "9.81", "0"]),
                             (0, 1, 0))
  with pytest.raises(InputError, match="zero length"):
    camera.parse_gravity([0, 0, 0])
  with pytest.raises(InputError, match="expected 3"):
    camera.parse_gravity([0, 1])


def test_sidecar_beside_an_input(tmp_path):
  pose = _pose()
  (tmp_path / "view_007.json").write_text(json.dumps({
    "intrinsics": {"fx": 500, "fy": 510, "cx": 319.5, "cy": 239.5,
                   "width": 640, "height": 480},
    "camera_to_world": pose.tolist(), "mask": "masks/view_007.png"}))
  side = camera.read_sidecar(tmp_path / "view_007.ply")
  np.testing.assert_allclose(side.camera_to_world, pose)
  assert camera.parse_intrinsics(side.intrinsics, 640, 480) == _expected()
  assert side.mask == tmp_path / "masks" / "view_007.png"
  assert camera.read_sidecar(tmp_path / "view_008.ply") is None


def test_corrupt_sidecar_names_itself(tmp_path):
  (tmp_path / "v.json").write_text("{not json")
  with pytest.raises(InputError, match="corrupt JSON") as err:
    camera.read_sidecar(tmp_path / "v.ply")
  assert str(err.value).startswith(str(tmp_path / "v.json"))


def test_tf_pose_matches_scipy_and_normalises_rounding():
  from scipy.spatial.transform import Rotation

  pose = _pose()
  quat = Rotation.from_matrix(pose[:3, :3]).as_quat()  # x y z w, as TF
  tf = [*pose[:3, 3], *quat]
  np.testing.assert_allclose(camera.pose_from_tf(tf), pose, atol=1e-12)
  # A printed pose (4 digits) is off 1 by ~1e-4: normalised, rigid.
  rounded = camera.pose_from_tf([f"{v:.4f}" for v in tf])
  camera.check_rigid(rounded, "rounded")
  np.testing.assert_allclose(rounded, pose, atol=1e-3)
  # The identity quaternion is scalar last.
  np.testing.assert_allclose(camera.pose_from_tf([1, 2, 3, 0, 0, 0, 1]),
                             [[1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 3],
                              [0, 0, 0, 1]])


@pytest.mark.parametrize("values,problem", [
  ([0, 0, 0, 0, 0, 0, 1.01], "norm 1.01, not 1"),
  ([0, 0, 0, 0.5, 0.5, 0.5, 0.4], "norm 0.9539"),
  ([0, 0, 0, 0, 0, 0, 0], "norm 0, not 1"),
  ([0, 0, 0, 1], "expected 7 numbers"),
  ([0, 0, 0, 0, 0, 0, "w"], "expected numbers"),
])
def test_bad_tf_poses(values, problem):
  with pytest.raises(InputError, match=problem) as err:
    camera.pose_from_tf(values)
  assert str(err.value).startswith("--pose: ")


def test_accelerometer_reads_up_so_gravity_is_its_negation():
  # An upright camera's accelerometer reads -y (image up) at rest.
  np.testing.assert_allclose(
    camera.gravity_from_accelerometer(["0", "-9.79", "0.1"]),
    -np.array([0, -9.79, 0.1]) / np.hypot(9.79, 0.1))
  for reading, norm in (([0, -1.0, 0], "1 m/s"), ([0, 0, 11.5], "11.5")):
    with pytest.raises(InputError, match=f"magnitude {norm}") as err:
      camera.gravity_from_accelerometer(reading)
    assert str(err.value).startswith("--accelerometer: ")
  with pytest.raises(InputError, match="expected 3"):
    camera.gravity_from_accelerometer([9.81])
