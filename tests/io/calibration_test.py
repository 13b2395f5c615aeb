"""Tests of jaxsc.io.calibration: intrinsics files as cameras and ROS write
them, read through `camera.parse_camera` / `parse_intrinsics`."""

import json

import numpy as np
import pytest

from jaxsc.geometry import cameras
from jaxsc.io import camera, lens
from jaxsc.io.errors import InputError

FX, FY, CX, CY, W, H = 615.5, 616.25, 321.75, 238.5, 640, 480
PLUMB_BOB = [0.11, -0.25, 0.001, -0.0005, 0.09]
EXPECTED = cameras.Intrinsics(FX, FY, CX, CY, W, H)

ROS1_YAML = f"""\
image_width: {W}
image_height: {H}
camera_name: depth_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [{FX}, 0, {CX}, 0, {FY}, {CY}, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: {PLUMB_BOB}
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [{FX}, 0, {CX}, 0, 0, {FY}, {CY}, 0, 0, 0, 1, 0]
"""

# `ros2 topic echo /camera/depth/camera_info --once`, as printed.
ROS2_ECHO = f"""\
header:
  stamp:
    sec: 1700000000
    nanosec: 5000
  frame_id: camera_depth_optical_frame
height: {H}
width: {W}
distortion_model: rational_polynomial
d:
- 0.2
- -0.1
- 0.0005
- 0.001
- 0.01
- 0.3
- -0.05
- 0.02
k:
- {FX}
- 0.0
- {CX}
- 0.0
- {FY}
- {CY}
- 0.0
- 0.0
- 1.0
r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
p: [{FX}, 0.0, {CX}, 0.0, 0.0, {FY}, {CY}, 0.0, 0.0, 0.0, 1.0, 0.0]
binning_x: 0
binning_y: 0
roi:
  x_offset: 0
  y_offset: 0
  height: 0
  width: 0
  do_rectify: false
---
"""

# `rostopic echo -n 1 /camera/depth/camera_info` (ROS 1: upper-case K, D).
ROS1_ECHO = f"""\
header:
  seq: 12
  frame_id: "camera_depth_optical_frame"
height: {H}
width: {W}
distortion_model: "plumb_bob"
D: [0.0, 0.0, 0.0, 0.0, 0.0]
K: [{FX}, 0.0, {CX}, 0.0, {FY}, {CY}, 0.0, 0.0, 1.0]
R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
P: [{FX}, 0.0, {CX}, 0.0, 0.0, {FY}, {CY}, 0.0, 0.0, 0.0, 1.0, 0.0]
---
"""


def _write(tmp_path, name, content):
  path = tmp_path / name
  path.write_text(content if isinstance(content, str)
                  else json.dumps(content))
  return path


def test_open3d_intrinsic_json_is_column_major(tmp_path):
  # As open3d.io.write_pinhole_camera_intrinsic writes it.
  path = _write(tmp_path, "o3d.json", {
    "width": W, "height": H,
    "intrinsic_matrix": [FX, 0.0, 0.0, 0.0, FY, 0.0, CX, CY, 1.0]})
  assert camera.parse_camera(str(path), W, H) == (EXPECTED, None)
  # A PinholeCameraParameters file nests it under "intrinsic".
  nested = _write(tmp_path, "params.json", {
    "class_name": "PinholeCameraParameters",
    "extrinsic": np.eye(4).ravel().tolist(),
    "intrinsic": json.loads(path.read_text())})
  assert camera.parse_intrinsics(str(nested), W, H) == EXPECTED
  # The same numbers row-major are no Open3D matrix.
  row_major = _write(tmp_path, "rows.json", {
    "width": W, "height": H,
    "intrinsic_matrix": [FX, 0.0, CX, 0.0, FY, CY, 0.0, 0.0, 1.0]})
  with pytest.raises(InputError, match="column-major") as err:
    camera.parse_intrinsics(str(row_major), W, H)
  assert str(err.value).startswith(str(row_major))


def test_ros1_camera_info_yaml_with_plumb_bob(tmp_path):
  path = _write(tmp_path, "camera_info.yaml", ROS1_YAML)
  intrinsics, distortion = camera.parse_camera(str(path), W, H)
  assert intrinsics == EXPECTED
  assert distortion.model == "plumb_bob" and not distortion.inverse
  np.testing.assert_array_equal(distortion.coefficients,
                                PLUMB_BOB + [0.0, 0.0, 0.0])
  # The pinhole-only reader refuses rather than drop the coefficients.
  with pytest.raises(InputError, match="lens distortion"):
    camera.parse_intrinsics(str(path), W, H)


def test_ros2_message_dump_with_rational_polynomial(tmp_path):
  path = _write(tmp_path, "info.yml", ROS2_ECHO)
  intrinsics, distortion = camera.parse_camera([str(path)], W, H)
  assert intrinsics == EXPECTED
  assert distortion.model == "rational_polynomial"
  np.testing.assert_allclose(distortion.coefficients,
                             [0.2, -0.1, 0.0005, 0.001, 0.01, 0.3, -0.05,
                              0.02])


def test_ros1_message_dump_upper_case_and_zero_distortion(tmp_path):
  path = _write(tmp_path, "info.yaml", ROS1_ECHO)
  # All-zero coefficients are no distortion.
  assert camera.parse_camera(str(path), W, H) == (EXPECTED, None)
  assert camera.parse_intrinsics(str(path), W, H) == EXPECTED


@pytest.mark.parametrize("model,coeffs,inverse", [
  ("distortion.brown_conrady", [0.05, -0.02, 0.001, 0.0, 0.004], False),
  ("distortion.inverse_brown_conrady", [-0.05, 0.02, 0.0, 0.001, 0.0], True),
])
def test_realsense_json(tmp_path, model, coeffs, inverse):
  # str(rs.intrinsics.model) is "distortion.<name>".
  path = _write(tmp_path, "rs.json", {
    "width": W, "height": H, "ppx": CX, "ppy": CY, "fx": FX, "fy": FY,
    "model": model, "coeffs": coeffs})
  intrinsics, distortion = camera.parse_camera(str(path), W, H)
  assert intrinsics == EXPECTED and distortion.inverse == inverse
  np.testing.assert_allclose(distortion.coefficients[:5], coeffs)


def test_realsense_zero_coefficients_of_any_model_are_no_distortion(
    tmp_path):
  # D4xx depth streams report a model with zero coefficients.
  path = _write(tmp_path, "rs.json", {
    "width": W, "height": H, "ppx": CX, "ppy": CY, "fx": FX, "fy": FY,
    "model": "distortion.kannala_brandt4", "coeffs": [0, 0, 0, 0, 0]})
  assert camera.parse_camera(str(path), W, H) == (EXPECTED, None)


@pytest.mark.parametrize("name,content,model", [
  ("fisheye.yaml", ROS1_YAML.replace("plumb_bob", "equidistant").replace(
    f"data: {PLUMB_BOB}", "data: [0.1, 0.01, 0.001, 0.0001]"),
   "equidistant"),
  ("rs.json", {"width": W, "height": H, "ppx": CX, "ppy": CY, "fx": FX,
               "fy": FY, "model": "distortion.modified_brown_conrady",
               "coeffs": [0.1, 0, 0, 0, 0]}, "modified_brown_conrady"),
  ("odd.json", {"fx": FX, "fy": FY, "cx": CX, "cy": CY,
                "distortion_model": "polynomial9", "D": [0.1, 0, 0, 0]},
   "polynomial9"),
])
def test_unsupported_distortion_is_refused_naming_file_and_model(
    tmp_path, name, content, model):
  path = _write(tmp_path, name, content)
  with pytest.raises(InputError, match=model) as err:
    camera.parse_camera(str(path), W, H)
  assert str(err.value).startswith(str(path))
  assert "not supported" in str(err.value)


@pytest.mark.parametrize("content,problem", [
  ("image_width: 640\nimage_height: 480\ndistortion_model: plumb_bob\n",
   "lack"),
  (ROS1_YAML.replace(f"data: [{FX}, 0, {CX}, 0, {FY}, {CY}, 0, 0, 1]",
                     f"data: [{FX}, 0, {CX}, 0, {FY}, {CY}]"),
   r"camera_matrix must have 9 numbers .*got 6"),
  ("K: [615, 0, 320, 0, 615, 240]\nwidth: 640\nheight: 480\n",
   r"K must have 9 numbers .*got 6"),
  ("k: [615, 0, 320, 0, fx, 240, 0, 0, 1]\n", "expected numbers"),
  (ROS1_YAML.replace("data: [0.11", "data: [oops"), "expected numbers"),
  (ROS1_YAML.replace("image_height: 480", "image_height: 360"),
   "640x360 image but the depth image is 640x480"),
  (ROS1_YAML.replace("rows: 3\n  cols: 3\n  data: [6", "rows: 2\n  cols: 3"
                     "\n  data: [6"), "must be 3x3"),
  ("camera_matrix: {rows: 3, cols: 3}\n", "no 'data'"),
  ("k: [615, 0, 320, 0, 615, 240, 0, 0, 1]\nd: [0.1, 0, 0]\n",
   "at least 4"),
  ("k: [615, 0, 320, 0, 615, 240, 0, 0, 1]\ndistortion_model: [1]\n",
   "model must be a name"),
  ("camera_matrix: [1, 2\n", "corrupt YAML"),
  ("a: &x [1, 2]\nk: *x\n", "aliases"),
  ("", "holds no intrinsics"),
  ("just words\n", "holds no intrinsics"),
  ("!!python/object/apply:os.system ['true']\n", "corrupt YAML"),
])
def test_bad_yaml_files_give_one_clear_error(tmp_path, content, problem):
  path = _write(tmp_path, "camera_info.yaml", content)
  with pytest.raises(InputError, match=problem) as err:
    camera.parse_camera(str(path), W, H)
  text = str(err.value)
  assert text.startswith(str(path)) and "\n" not in text


def test_jaxsc_mapping_may_state_distortion():
  spec = {"fx": FX, "fy": FY, "cx": CX, "cy": CY,
          "distortion_model": "plumb_bob", "distortion": PLUMB_BOB}
  intrinsics, distortion = camera.parse_camera(spec, W, H)
  assert intrinsics == EXPECTED
  assert distortion == lens.make_distortion("plumb_bob", PLUMB_BOB)
  # A file of numbers has no distortion.
  assert camera.parse_camera([FX, FY, CX, CY], W, H) == (EXPECTED, None)

