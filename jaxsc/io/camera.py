"""A capture's camera: intrinsics, pose or gravity, and sidecar JSON files.

Intrinsics come as 4 numbers `fx fy cx cy`, 9 numbers (a row-major 3x3 K),
or a file: JSON (`{"fx", "fy", "cx", "cy"[, "width", "height"]}` or
`{"K": [[...]]}`, also nested under "intrinsics"), Open3D, ROS
`camera_info` and pyrealsense2 layouts in JSON or YAML (`io.calibration`),
`.npy` or text with 4 or 9 numbers. The image size is always the depth
image's. `parse_camera` also returns the lens distortion a file states
(`io.lens`); `parse_intrinsics` refuses a distorted lens rather than drop
its coefficients.

A camera pose is `camera_to_world` (the camera's pose in a z-up world, as
CONVENTIONS.md names it): 16 numbers (4x4), 12 numbers (the top 3x4 rows),
a file (JSON list or `{"camera_to_world": ...}`, `.npy`, text), or a TF
translation and quaternion `x y z qx qy qz qw` (`pose_from_tf`). Gravity is
a 3-vector pointing **down** in camera coordinates; an accelerometer at
rest reads the opposite, +g pointing up (`gravity_from_accelerometer`).

A sidecar is `<stem>.json` beside an input file (`view_007.json` beside
`view_007.ply`), with optional keys `intrinsics` (the JSON form above),
`camera_to_world` (4x4 list) and `mask` (an image path, relative to the
sidecar), for batches of captures.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import reprlib
from collections.abc import Mapping, Sequence

import numpy as np

from jaxsc.geometry import cameras
from jaxsc.io import calibration, lens
from jaxsc.io.errors import InputError

# A rotation whose columns are orthonormal to this tolerance is rigid; the
# slack admits poses printed with 4-5 significant digits. A quaternion's
# norm gets the same slack before it is normalised.
_RIGID_TOLERANCE = 1e-3
# Standard gravity, and how far an accelerometer at rest may read from it
# (sensor bias and scale error, small motions), m/s^2.
STANDARD_GRAVITY = 9.81
ACCELEROMETER_TOLERANCE = 1.5


def _flat(spec, source: str) -> np.ndarray:
  """`spec` as a flat object array (ragged nesting is no list of numbers)."""
  try:
    return np.ravel(np.asarray(spec, dtype=object))
  except ValueError:
    raise InputError(source, f"expected numbers, got {reprlib.repr(spec)}"
                     ) from None


def _numbers(values, source: str) -> np.ndarray:
  """Floats from a sequence of numbers or numeric strings."""
  return calibration.numbers(values, source)


def _is_path(spec) -> bool:
  return isinstance(spec, str | os.PathLike) or (
    isinstance(spec, Sequence) and len(spec) == 1
    and isinstance(spec[0], str) and not _is_number(spec[0]))


def _is_number(text: str) -> bool:
  try:
    float(text)
  except ValueError:
    return False
  return True


def _load_file(path, source: str):
  """A JSON object, or the numbers of an NPY or text file."""
  path = pathlib.Path(path)
  if not path.is_file():
    raise InputError(source, f"no such file {os.fspath(path)!r}")
  if path.suffix.lower() == ".json":
    try:
      return json.loads(path.read_text())
    # ValueError: also a number of over 4300 digits; RecursionError: deep
    # nesting ("[[[[...").
    except (ValueError, RecursionError) as err:
      raise InputError(path, f"corrupt JSON ({err})") from None
  if path.suffix.lower() in calibration.YAML_SUFFIXES:
    return calibration.load_yaml(path)
  if path.suffix.lower() == ".npy":
    from jaxsc.io import clouds

    return clouds.read_array(path)[0]
  try:
    return np.asarray(path.read_text().replace(",", " ").split())
  except UnicodeDecodeError:
    raise InputError(path, "not a text file of numbers") from None


# ---------------------------------------------------------------- intrinsics


def parse_intrinsics(spec, width: int, height: int,
                     source: str = "--intrinsics") -> cameras.Intrinsics:
  """Pinhole intrinsics from any accepted form, for an image of the size.

  Args:
    spec: see `parse_camera`.
    width, height: the depth image's size in pixels.
    source: the name of the spec in errors.

  Returns:
    The intrinsics, of size `width` x `height`.

  Raises:
    InputError: also if the spec states a lens distortion (read it with
      `parse_camera`, which returns it, rather than drop it).
  """
  intrinsics, distortion = parse_camera(spec, width, height, source)
  if distortion is not None:
    raise InputError(source, f"the camera has lens distortion "
                     f"({distortion.model}); parse_camera returns it")
  return intrinsics


def parse_camera(spec, width: int, height: int,
                 source: str = "--intrinsics"
                 ) -> tuple[cameras.Intrinsics, lens.Distortion | None]:
  """Intrinsics and lens distortion from any accepted form.

  Args:
    spec: an `Intrinsics`; 4 or 9 numbers (or numeric strings); a `(3, 3)`
      array; a mapping (any layout `calibration.read_mapping` reads); or a
      file path (JSON, YAML, NPY or text).
    width, height: the depth image's size in pixels.
    source: the name of the spec in errors.

  Returns:
    intrinsics: the pinhole part, of size `width` x `height`.
    distortion: the lens distortion, or None (none stated, or all zero).
  """
  if isinstance(spec, cameras.Intrinsics):
    return _resized(spec.fx, spec.fy, spec.cx, spec.cy, width, height,
                    source, (spec.width, spec.height)), None
  if isinstance(spec, Mapping):
    return _from_mapping(spec, width, height, source)
  if _is_path(spec):
    path = spec if isinstance(spec, str | os.PathLike) else spec[0]
    loaded = _load_file(path, source)
    if isinstance(loaded, Mapping):
      return _from_mapping(loaded, width, height, os.fspath(path))
    if loaded is None or isinstance(loaded, str | bytes):
      raise InputError(path, "holds no intrinsics (expected numbers or an "
                       "object with fx, fy, cx, cy or K)")
    return parse_camera(_flat(loaded, os.fspath(path)), width, height,
                        os.fspath(path))
  values = _numbers(_flat(spec, source), source)
  if values.size == 4:
    return _resized(*values, width, height, source, None), None
  if values.size == 9:
    K = values.reshape(3, 3)  # noqa: N806 - the textbook name
    calibration.check_K(K, source)
    return _resized(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height,
                    source, None), None
  raise InputError(source, f"expected 4 numbers (fx fy cx cy), 9 (a 3x3 K) "
                   f"or a file, got {values.size} numbers")


def _from_mapping(spec: Mapping, width, height, source):
  calib = calibration.read_mapping(spec, source)
  return _resized(calib.fx, calib.fy, calib.cx, calib.cy, width, height,
                  source, calib.size), calib.distortion


def _resized(fx, fy, cx, cy, width, height, source, size
             ) -> cameras.Intrinsics:
  if size is not None and tuple(size) != (width, height):
    raise InputError(source, f"intrinsics are for a {size[0]}x{size[1]} "
                     f"image but the depth image is {width}x{height}")
  if not (fx > 0 and fy > 0):
    raise InputError(source, f"focal lengths must be > 0, got fx={fx}, "
                     f"fy={fy}")
  if width < 1 or height < 1:
    raise InputError(source, f"the depth image is empty ({width}x{height})")
  return cameras.Intrinsics(fx=float(fx), fy=float(fy), cx=float(cx),
                            cy=float(cy), width=int(width),
                            height=int(height))


# ---------------------------------------------------------------- poses


def parse_pose(spec, source: str = "--extrinsic") -> np.ndarray:
  """A rigid `camera_to_world` from any accepted form.

  Args:
    spec: 16 or 12 numbers (or numeric strings), a `(4, 4)` or `(3, 4)`
      array, a file path, or a mapping with "camera_to_world".
    source: the name of the spec in errors.

  Returns:
    `(4, 4)` float64 rigid transform; its translation in the input's units.
  """
  if not isinstance(spec, Mapping) and _is_path(spec):
    path = spec if isinstance(spec, str | os.PathLike) else spec[0]
    return _pose_values(_load_file(path, source), os.fspath(path))
  return _pose_values(spec, source)


def _pose_values(spec, source: str) -> np.ndarray:
  """A pose from numbers or `{"camera_to_world": numbers}`, never a path:
  a file naming another file (or itself) is not a pose."""
  if isinstance(spec, Mapping):
    if "camera_to_world" not in spec:
      raise InputError(source, "JSON has no 'camera_to_world' key")
    spec = spec["camera_to_world"]
  values = _numbers(_flat(spec, source), source)
  if values.size not in (12, 16):
    raise InputError(source, f"expected 16 numbers (4x4), 12 (3x4) or a "
                     f"file, got {values.size} numbers")
  pose = np.eye(4)
  pose[:values.size // 4] = values.reshape(-1, 4)
  check_rigid(pose, source)
  return pose


def check_rigid(pose: np.ndarray, source: str) -> None:
  """Raises InputError unless `pose` is a proper rigid `(4, 4)` transform."""
  pose = np.asarray(pose, np.float64)
  if pose.shape != (4, 4) or not np.isfinite(pose).all():
    raise InputError(source, f"a pose must be a finite 4x4 matrix, got "
                     f"shape {pose.shape}")
  rot = pose[:3, :3]
  if (np.abs(rot.T @ rot - np.eye(3)).max() > _RIGID_TOLERANCE
      or np.linalg.det(rot) < 0 or not np.allclose(pose[3], (0, 0, 0, 1))):
    raise InputError(source, "the pose is not rigid: its rotation must be "
                     "orthonormal with det +1 and its last row 0 0 0 1")


def parse_gravity(spec, source: str = "--gravity") -> np.ndarray:
  """A down-pointing gravity 3-vector in camera coordinates.

  Args:
    spec: 3 numbers or numeric strings.
    source: the name of the spec in errors.

  Returns:
    `(3,)` float64 unit vector.
  """
  values = _numbers(_flat(spec, source), source)
  if values.size != 3:
    raise InputError(source, f"expected 3 numbers (gravity in camera "
                     f"coordinates), got {values.size}")
  norm = np.linalg.norm(values)
  if norm < 1e-9:
    raise InputError(source, "gravity has zero length")
  return values / norm


def pose_from_tf(spec, source: str = "--pose") -> np.ndarray:
  """A `camera_to_world` from a TF translation and quaternion.

  TF's order, as `tf2_echo world camera_depth_optical_frame` prints the
  camera's pose in the world: translation `x y z`, then the quaternion
  `qx qy qz qw` (scalar last). The camera frame must be the optical frame
  (OpenCV axes), not ROS's x-forward `camera_link`.

  Args:
    spec: 7 numbers (or numeric strings).
    source: the name of the spec in errors.

  Returns:
    `(4, 4)` float64 rigid transform; its translation in the input's units.

  Raises:
    InputError: for a count other than 7, or a quaternion whose norm is
      off 1 by more than 1e-3 (smaller deviations, rounding in a printed
      pose, are normalised away).
  """
  values = _numbers(_flat(spec, source), source)
  if values.size != 7:
    raise InputError(source, f"expected 7 numbers x y z qx qy qz qw (TF "
                     f"order, quaternion scalar last), got {values.size}")
  norm = float(np.linalg.norm(values[3:]))
  if abs(norm - 1.0) > _RIGID_TOLERANCE:
    raise InputError(source, f"the quaternion qx qy qz qw = "
                     f"{' '.join(f'{v:g}' for v in values[3:])} has norm "
                     f"{norm:.6g}, not 1: not a rotation (is the order x y z "
                     f"w, scalar last?)")
  x, y, z, w = values[3:] / norm
  pose = np.eye(4)
  pose[:3, :3] = [
    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
  pose[:3, 3] = values[:3]
  return pose


def gravity_from_accelerometer(spec, source: str = "--accelerometer"
                               ) -> np.ndarray:
  """Gravity from an accelerometer reading at rest, in camera coordinates.

  An accelerometer at rest measures the support force: +g pointing **up**.
  Gravity is the opposite vector.

  Args:
    spec: 3 numbers (or numeric strings), m/s^2, in the camera's optical
      frame (rotate an IMU's own axes into it first).
    source: the name of the spec in errors.

  Returns:
    `(3,)` float64 unit gravity (pointing down) in camera coordinates.

  Raises:
    InputError: unless the reading's magnitude is 9.81 +- 1.5 m/s^2 (a
      moving sensor, or a reading in g or another unit).
  """
  values = _numbers(_flat(spec, source), source)
  if values.size != 3:
    raise InputError(source, f"expected 3 numbers ax ay az (m/s^2, camera "
                     f"coordinates), got {values.size}")
  norm = float(np.linalg.norm(values))
  if abs(norm - STANDARD_GRAVITY) > ACCELEROMETER_TOLERANCE:
    raise InputError(source, f"the reading has magnitude {norm:.4g} m/s^2; "
                     f"at rest it must be {STANDARD_GRAVITY} +- "
                     f"{ACCELEROMETER_TOLERANCE} (is it in m/s^2, and was "
                     f"the sensor still?)")
  return -values / norm


# ---------------------------------------------------------------- sidecars


@dataclasses.dataclass(frozen=True)
class Sidecar:
  """What a `<stem>.json` beside an input says about its capture.

  Attributes:
    path: the JSON file.
    intrinsics: the intrinsics mapping, or None.
    camera_to_world: `(4, 4)` rigid pose, or None.
    mask: path of a mask image, or None.
  """

  path: pathlib.Path
  intrinsics: Mapping | None = None
  camera_to_world: np.ndarray | None = None
  mask: pathlib.Path | None = None


def sidecar_path(input_path: str | os.PathLike) -> pathlib.Path:
  """`<stem>.json` beside an input."""
  path = pathlib.Path(input_path)
  return path.with_name(path.stem + ".json")


def read_sidecar(input_path: str | os.PathLike) -> Sidecar | None:
  """The sidecar of an input, or None if it has none.

  Args:
    input_path: the input file.

  Returns:
    The parsed sidecar.

  Raises:
    InputError: naming the sidecar, if it is corrupt.
  """
  path = sidecar_path(input_path)
  if not path.is_file():
    return None
  data = _load_file(path, os.fspath(path))
  if not isinstance(data, Mapping):
    raise InputError(path, "a sidecar must be a JSON object")
  intrinsics = data.get("intrinsics")
  if intrinsics is not None and not isinstance(intrinsics, Mapping):
    raise InputError(path, "'intrinsics' must be an object with fx, fy, "
                     "cx, cy, width, height")
  pose = data.get("camera_to_world")
  if pose is not None:
    pose = _pose_values(pose, os.fspath(path))
  mask = data.get("mask")
  if mask is not None:
    if not isinstance(mask, str):
      raise InputError(path, "'mask' must be a path string")
    mask = path.parent / mask
  return Sidecar(path=path, intrinsics=intrinsics, camera_to_world=pose,
                 mask=mask)
