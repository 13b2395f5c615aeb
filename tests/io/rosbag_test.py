"""Tests of jaxsc.io.rosbag: ROS 1 and ROS 2 bags written by rosbags itself,
read back as captures and checked against what was written."""

import json
import os
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, os.path.dirname(os.path.dirname(__file__)))

import completion_helpers  # noqa: E402
from bag_helpers import (  # noqa: E402
  SECOND,
  T0,
  BagWriter,
)

from jaxsc.geometry import cameras  # noqa: E402
from jaxsc.io import lens, rosbag  # noqa: E402
from jaxsc.io.errors import InputError  # noqa: E402


def _bag_path(tmp_path, kind, name="capture"):
  return tmp_path / (f"{name}.bag" if kind == "ros1" else name)


def _pose(rotvec, translation):
  pose = np.eye(4)
  pose[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
  pose[:3, 3] = translation
  return pose


def _cloud(seed=0, count=24):
  return np.random.default_rng(seed).uniform(-0.2, 0.2, (count, 3)) + (
    0, 0, 0.6)


WORLD_BASE = _pose((0, 0, np.pi / 2), (1.0, 2.0, 0.0))
BASE_CAM = (_pose((-2.0, 0.1, 0.0), (0.1, 0.0, 1.0)),
            _pose((-2.2, 0.0, 0.3), (0.2, 0.1, 1.1)))


def _tf_bag(tmp_path, kind, code="<f4"):
  """Two clouds (0.3 s and 0.8 s) with NaN points in an organised 2-row
  layout; static world -> base, dynamic base -> optical at 0 s and 1 s."""
  path = _bag_path(tmp_path, kind)
  writer = BagWriter(path, kind)
  writer.tf(T0, "world", "base", WORLD_BASE, static=True)
  for i, pose in enumerate(BASE_CAM):
    # ROS 1 tf frames may carry a leading "/".
    writer.tf(T0 + i * SECOND, "base", "/cam_optical" if i else
              "cam_optical", pose)
  clouds = []
  for i, seconds in enumerate((0.3, 0.8)):
    points = _cloud(i)
    points[[3, 10]] = np.nan
    writer.cloud("/camera/depth/points", T0 + int(seconds * SECOND),
                 "cam_optical", points, height=2, code=code)
    clouds.append(points[np.isfinite(points).all(axis=1)])
  writer.close()
  return path, clouds


@pytest.mark.parametrize("kind,code", [("ros1", "<f4"), ("sqlite3", "<f8"),
                                       ("mcap", "<f4")])
def test_cloud_with_tf(tmp_path, kind, code):
  path, clouds = _tf_bag(tmp_path, kind, code)
  with rosbag.Bag(path, "/camera/depth/points") as bag:
    views = bag.views()
    assert [v.name for v in views] == ["capture_0000", "capture_0001"]
    for view, points, pose in zip(views, clouds, BASE_CAM, strict=True):
      loaded = view.load()
      np.testing.assert_allclose(loaded.points, points,
                                 atol=1e-6 if code == "<f4" else 1e-12)
      np.testing.assert_allclose(loaded.camera_to_world, WORLD_BASE @ pose,
                                 atol=1e-9)
      assert loaded.kind == "cloud" and loaded.frame_source == "tf"
      assert loaded.source == f"{path}:/camera/depth/points/{view.name}"
      assert any("'world', the root of its TF tree" in w
                 for w in loaded.warnings)


def test_world_frame_units_and_flags(tmp_path):
  path, clouds = _tf_bag(tmp_path, "ros1")
  with rosbag.Bag(path, "/camera/depth/points", world_frame="base") as bag:
    view = bag.views()[0]
    in_mm = view.load(units="mm")
    np.testing.assert_allclose(in_mm.points, clouds[0], atol=1e-6)
    expected = BASE_CAM[0].copy()
    np.testing.assert_allclose(in_mm.camera_to_world, expected, atol=1e-9)
    assert not any("root" in w for w in in_mm.warnings)
    # A pose or gravity given by the caller wins over TF.
    upright = view.load(gravity=[0, 1, 0])
    assert upright.frame_source == "gravity"
    assert upright.camera_to_world is None
  with pytest.raises(InputError, match="no frame 'map'"):
    with rosbag.Bag(path, "/camera/depth/points", world_frame="map") as bag:
      bag.views()[0].load()


@pytest.mark.parametrize("kind", ["ros1", "sqlite3"])
def test_depth_image_with_camera_info(tmp_path, kind):
  path = _bag_path(tmp_path, kind)
  writer = BagWriter(path, kind)
  K = np.array([[40.0, 0, 5.5], [0, 42.0, 3.5], [0, 0, 1]])  # noqa: N806
  rng = np.random.default_rng(3)
  mm = rng.integers(400, 900, (8, 12)).astype(np.uint16)
  mm[0, :4] = 0  # no measurement
  metres = (mm / 1000).astype(np.float32)
  metres[2, 5] = np.nan
  writer.camera_info("/camera/depth/camera_info", T0, "optical", 12, 8, K)
  writer.image("/camera/depth/image_raw", T0, "optical", mm, "16UC1")
  coefficients = (0.05, -0.01, 0.001, 0.0005, 0.0)
  writer.camera_info("/other/info", T0, "optical", 12, 8, K, coefficients)
  writer.image("/camera/depth/image_raw", T0 + SECOND, "optical", metres,
               "32FC1")
  writer.close()
  with rosbag.Bag(path, "/camera/depth/image_raw") as bag:
    first, second = (view.load() for view in bag.views())
  v, u = np.nonzero(mm)
  z = mm[v, u] / 1000
  expected = np.stack([(u - K[0, 2]) / K[0, 0] * z,
                       (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
  np.testing.assert_allclose(first.points, expected, atol=1e-6)
  assert first.kind == "depth" and first.distortion is None
  assert first.intrinsics == cameras.Intrinsics(40.0, 42.0, 5.5, 3.5, 12, 8)
  assert first.frame_source == "assumed upright"  # the bag has no TF
  keep = np.isfinite(metres) & (metres > 0)
  assert len(second.points) == keep.sum() == keep.size - 5
  # Another CameraInfo topic, with distortion, read as camera_info files are.
  with rosbag.Bag(path, "/camera/depth/image_raw",
                  camera_info_topic="/other/info") as bag:
    distorted = bag.views()[0].load()
  assert distorted.distortion.model == "plumb_bob"
  np.testing.assert_allclose(distorted.distortion.coefficients[:5],
                             coefficients)
  reference, _ = lens.backproject(
    np.where(mm > 0, mm / 1000, 0), first.intrinsics, distorted.distortion)
  np.testing.assert_allclose(distorted.points, reference, atol=1e-6)
  assert np.abs(distorted.points - first.points).max() > 1e-4


def test_depth_without_camera_info(tmp_path):
  path = _bag_path(tmp_path, "sqlite3")
  writer = BagWriter(path, "sqlite3")
  writer.image("/d/image", T0, "optical", np.full((4, 6), 500, np.uint16),
               "16UC1")
  writer.image("/d/colour", T0, "optical", np.zeros((4, 6), np.uint16),
               "rgb8")
  writer.close()
  with rosbag.Bag(path, "/d/image") as bag:
    with pytest.raises(InputError, match="no sensor_msgs/msg/CameraInfo "
                       "messages on /d/camera_info.*--intrinsics"):
      bag.views()[0].load()
    given = bag.views()[0].load(intrinsics=[5, 5, 2.5, 1.5])
    np.testing.assert_allclose(given.points[:, 2], 0.5)
  with rosbag.Bag(path, "/d/colour") as bag:
    with pytest.raises(InputError, match="encoding 'rgb8' is no depth"):
      bag.views()[0].load(intrinsics=[5, 5, 2.5, 1.5])


def test_selection_every_start_end(tmp_path):
  path = _bag_path(tmp_path, "sqlite3", "walk")
  writer = BagWriter(path, "sqlite3")
  for i in range(12):
    writer.cloud("/pts", T0 + i * SECOND // 10, "cam", _cloud() + (i, 0, 0),
                 row_pad=0)
  writer.close()
  with rosbag.Bag(path, "/pts") as bag:
    assert [v.index for v in bag.views(every=5)] == [0, 5, 10]
    assert [v.index for v in bag.views(start=0.25, end=0.6)] == [3, 4, 5, 6]
    picked = bag.views(every=2, start=0.25, end=0.95)
    assert [v.name for v in picked] == ["walk_0003", "walk_0005",
                                        "walk_0007", "walk_0009"]
    # In order and out of order, each view is its own message.
    for view in picked[1:] + picked[:1] + picked[:1]:
      np.testing.assert_allclose(view.load().points,
                                 _cloud() + (view.index, 0, 0), atol=1e-6)


def test_errors_name_the_bag(tmp_path):
  path = _bag_path(tmp_path, "ros1")
  writer = BagWriter(path, "ros1")
  writer.cloud("/be", T0, "cam", _cloud(), big_endian=True)
  writer.tf(T0, "world", "cam", np.eye(4))
  writer.close()
  with pytest.raises(InputError) as missing:
    rosbag.Bag(path, "/camera/depth/points")
  assert missing.value.source == str(path)
  assert ("no topic '/camera/depth/points'; its topics: /be "
          "(sensor_msgs/msg/PointCloud2); /tf (tf2_msgs/msg/TFMessage)"
          ) in str(missing.value)
  with pytest.raises(InputError, match="a bag needs a topic"):
    rosbag.Bag(path, None)
  with pytest.raises(InputError, match="topic /tf is tf2_msgs/msg/TFMessage"
                     "; jaxsc completes") as wrong:
    rosbag.Bag(path, "/tf")
  assert wrong.value.source == str(path)
  with rosbag.Bag(path, "/be") as bag:
    with pytest.raises(InputError, match="big-endian") as big:
      bag.views()[0].load()
  assert big.value.source.startswith(f"{path}:/be/")
  with pytest.raises(InputError, match="cannot read the bag"):
    (tmp_path / "broken.bag").write_bytes(b"#ROSBAG V2.0\nnot a bag")
    rosbag.Bag(tmp_path / "broken.bag", "/x")


def test_without_rosbags(tmp_path, monkeypatch):
  (tmp_path / "capture.bag").write_bytes(b"")
  monkeypatch.setitem(sys.modules, "rosbags", None)
  with pytest.raises(InputError, match=r"pip install 'jaxsc\[ros\]'") as err:
    rosbag.Bag(tmp_path / "capture.bag", "/points")
  assert err.value.source == str(tmp_path / "capture.bag")


def test_is_bag(tmp_path):
  (tmp_path / "ros2").mkdir()
  assert not rosbag.is_bag(tmp_path / "ros2")
  (tmp_path / "ros2" / "metadata.yaml").write_text("")
  assert rosbag.is_bag(tmp_path / "ros2")
  assert rosbag.is_bag(tmp_path / "a.bag") and rosbag.is_bag("b.mcap")
  assert not rosbag.is_bag(tmp_path / "a.ply")


def test_cli_completes_a_bag(tmp_path, trinary_model_path):
  from jaxsc.cli import complete

  view = completion_helpers.mug_view()[1]
  path = _bag_path(tmp_path, "ros1", "mug")
  writer = BagWriter(path, "ros1")
  writer.tf(T0, "world", "optical", view.camera_to_world, static=True)
  for i in range(3):
    writer.cloud("/camera/depth/points", T0 + i * SECOND, "optical",
                 view.points_cam)
  writer.close()
  out = tmp_path / "out"
  status = completion_helpers.run_command(
    complete.run, "jaxsc complete", path, "--topic=/camera/depth/points",
    "--every=2", "--model", trinary_model_path, "--resolution=16",
    "--nomultires", "--batch_size=2",
    "--formats=ply", "--nopreview", "--quiet", "-o", out)
  assert status == 0
  assert sorted(p.name for p in out.iterdir() if p.is_dir()) == [
    "mug_0000", "mug_0002"]
  summary = json.loads((out / "mug_0002" / "result.json").read_text())
  assert summary["input"] == f"{path}:/camera/depth/points/mug_0002"
  assert summary["frame"]["orientation_from"] == "tf"
  assert summary["points"]["input"] == len(view.points_cam)
  status = completion_helpers.run_command(
    complete.run, "jaxsc complete", path, "--topic=/nope", "--quiet",
    "-o", out)
  assert status == 2
