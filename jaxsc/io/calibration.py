"""Intrinsics files as cameras and robot software write them.

`camera.parse_intrinsics` hands every mapping (a JSON or YAML object, or a
sidecar's "intrinsics") to `read_mapping`, which recognises:

- jaxsc's own: `fx fy cx cy` or `K` (3x3 or 9 numbers, row-major), with
  optional `width height`;
- Open3D `PinholeCameraIntrinsic` JSON: `width`, `height` and
  `intrinsic_matrix`, 9 numbers in **column-major** order (also nested
  under "intrinsic", as in a `PinholeCameraParameters` file);
- ROS 1 / ROS 2 `camera_info` YAML from `camera_calibration`:
  `image_width`, `image_height`, `camera_matrix: {rows, cols, data}`,
  `distortion_model`, `distortion_coefficients: {rows, cols, data}`;
- a ROS `sensor_msgs/CameraInfo` message dump (`rostopic echo`,
  `ros2 topic echo`): `width`, `height`, `k` / `K`, `d` / `D`,
  `distortion_model`;
- pyrealsense2 `rs.intrinsics` as JSON: `fx fy ppx ppy width height`,
  optional `coeffs` and `model` (e.g. "distortion.brown_conrady").

Distortion coefficients are read into a `lens.Distortion` (None when all
are zero); an unsupported model is refused naming it. YAML is parsed by
PyYAML's safe loader only (no Python objects), without aliases and at most
`MAX_YAML_NESTING` deep, so a file can never run code, expand into
gigabytes or keep the parser busy for minutes.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import reprlib
from collections.abc import Mapping

import numpy as np

from jaxsc.io import lens
from jaxsc.io.errors import InputError

YAML_SUFFIXES = (".yaml", ".yml")
# A camera_info file is a few hundred bytes; anything this big is no
# calibration and is refused before the parser builds it.
MAX_YAML_BYTES = 1 << 16
# PyYAML's pure-Python scanner takes time quadratic in the nesting depth
# (8 s for 1000 brackets), so deeper files are refused unread; a
# camera_info nests 2 levels and indents 4 columns.
MAX_YAML_NESTING = 32

_DISTORTION_KEYS = ("distortion_coefficients", "D", "d", "coeffs",
                    "distortion")
_MODEL_KEYS = ("distortion_model", "model")


@dataclasses.dataclass(frozen=True)
class Calibration:
  """What an intrinsics mapping says.

  Attributes:
    fx, fy, cx, cy: the pinhole part, pixels.
    size: `(width, height)` the calibration is for, or None.
    distortion: the lens, or None for a pinhole camera.
  """

  fx: float
  fy: float
  cx: float
  cy: float
  size: tuple[int, int] | None = None
  distortion: lens.Distortion | None = None


def load_yaml(path: str | os.PathLike):
  """A YAML file's first document (a ROS file may end with `---`).

  Args:
    path: the file.

  Returns:
    Plain data (mappings, lists, numbers, strings), or None if empty.

  Raises:
    InputError: naming the file, if it is unreadable, too large, holds
      aliases or is not YAML.
  """
  import yaml

  path = pathlib.Path(path)
  if path.stat().st_size > MAX_YAML_BYTES:
    raise InputError(path, f"a YAML intrinsics file over {MAX_YAML_BYTES} "
                     f"bytes is no camera calibration")
  # The C parser where PyYAML has it: the same safe loader, linear time.
  loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
  try:
    text = path.read_text()
    _check_nesting(text, path)
    # Aliases let a kilobyte name a billion list entries; no camera_info
    # file has one.
    if any(isinstance(token, yaml.AliasToken)
           for token in yaml.scan(text, Loader=loader)):
      raise InputError(path, "YAML aliases (*name) are not accepted in an "
                       "intrinsics file")
    documents = [d for d in yaml.load_all(text, Loader=loader)
                 if d is not None]
  except InputError:
    raise
  except UnicodeDecodeError:
    raise InputError(path, "not a text (YAML) file") from None
  # ValueError: an integer of over 4300 digits; RecursionError: deep nesting.
  except (yaml.YAMLError, ValueError, RecursionError) as err:
    problem = " ".join(str(err).split())[:200]
    raise InputError(path, f"corrupt YAML ({problem})") from None
  return documents[0] if documents else None


def _check_nesting(text: str, path: pathlib.Path) -> None:
  """Refuses YAML nested deeper than `MAX_YAML_NESTING`: brackets (flow
  collections) or indentation and `- ` prefixes (block collections)."""
  codes = np.frombuffer(text.encode("utf-8", "replace"), np.uint8)
  steps = np.isin(codes, (ord("["), ord("{"))).astype(np.int64) - np.isin(
    codes, (ord("]"), ord("}")))
  flow = int(np.cumsum(steps).max(initial=0))
  block = max((len(line) - len(line.lstrip(" -")) for line in
               text.splitlines()), default=0)
  if flow > MAX_YAML_NESTING or block > 2 * MAX_YAML_NESTING:
    raise InputError(path, f"YAML nested {max(flow, block // 2)} levels "
                     f"deep; an intrinsics file nests a few")


def read_mapping(spec: Mapping, source: str) -> Calibration:
  """The calibration in a mapping of any recognised layout.

  Args:
    spec: the mapping (JSON or YAML object).
    source: the file (or flag) it came from, for errors.

  Returns:
    The `Calibration`.

  Raises:
    InputError: naming `source`, for missing or malformed entries and
      unsupported distortion models.
  """
  for key in ("intrinsics", "intrinsic"):
    if isinstance(spec.get(key), Mapping):
      spec = spec[key]
  size = _size(spec, source)
  if "intrinsic_matrix" in spec:  # Open3D stores K column-major
    K = _matrix(spec["intrinsic_matrix"], source, "intrinsic_matrix",  # noqa: N806
                column_major=True)
  elif "camera_matrix" in spec:
    K = _matrix(_ros_data(spec["camera_matrix"], source, "camera_matrix",  # noqa: N806
                          (3, 3)), source, "camera_matrix")
  elif "K" in spec or "k" in spec:
    K = _matrix(spec.get("K", spec.get("k")), source, "K")  # noqa: N806
  elif all(k in spec for k in ("fx", "fy", "ppx", "ppy")):
    K = None  # noqa: N806
    values = numbers([spec[k] for k in ("fx", "fy", "ppx", "ppy")], source)
  else:
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in spec]
    if missing:
      raise InputError(source, f"intrinsics lack {missing}; give fx, fy, "
                       f"cx, cy or K (also read: ROS camera_matrix / K / k, "
                       f"Open3D intrinsic_matrix, RealSense fx fy ppx ppy)")
    K = None  # noqa: N806
    values = numbers([spec[k] for k in ("fx", "fy", "cx", "cy")], source)
  if K is not None:
    values = (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
  return Calibration(*(float(v) for v in values), size=size,
                     distortion=_distortion(spec, source))


def numbers(values, source: str) -> np.ndarray:
  """Finite float64 numbers from a flat sequence of numbers or numeric
  strings; one InputError for anything else."""
  try:
    flat = np.ravel(np.asarray(values, dtype=object))
    out = np.asarray([float(v) for v in flat], np.float64)
  except (TypeError, ValueError, OverflowError):
    raise InputError(source, f"expected numbers, got {reprlib.repr(values)}"
                     ) from None
  if not np.isfinite(out).all():
    raise InputError(source, "contains NaN or infinite numbers")
  return out


def check_K(K: np.ndarray, source: str) -> None:  # noqa: N802, N803
  """Raises InputError unless `K` is a pinhole `(3, 3)` without skew."""
  if abs(K[0, 1]) > 1e-9 or abs(K[1, 0]) > 1e-9 or not np.allclose(
      K[2], (0.0, 0.0, 1.0)):
    raise InputError(source, "a 3x3 K must be [[fx, 0, cx], [0, fy, cy], "
                     "[0, 0, 1]] (zero skew, last row 0 0 1; Open3D's "
                     "intrinsic_matrix is column-major)")


def _matrix(value, source: str, name: str, column_major: bool = False
            ) -> np.ndarray:
  K = numbers(value, source)  # noqa: N806
  if K.size != 9:
    raise InputError(source, f"{name} must have 9 numbers (a 3x3 matrix), "
                     f"got {K.size}")
  K = K.reshape(3, 3)  # noqa: N806
  if column_major:
    K = K.T  # noqa: N806
  check_K(K, source)
  return K


def _ros_data(value, source: str, name: str, shape=None):
  """The `data` of a ROS `{rows, cols, data}` matrix (or a plain list)."""
  if not isinstance(value, Mapping):
    return value
  if "data" not in value:
    raise InputError(source, f"{name} has no 'data' list")
  data = numbers(value["data"], source)
  if shape is not None and all(k in value for k in ("rows", "cols")):
    given = numbers([value["rows"], value["cols"]], source)
    if tuple(given) != shape:
      raise InputError(source, f"{name} must be {shape[0]}x{shape[1]}, got "
                       f"rows {value['rows']} cols {value['cols']}")
  return data


def _size(spec: Mapping, source: str) -> tuple[int, int] | None:
  for keys in (("width", "height"), ("image_width", "image_height")):
    if keys[0] in spec or keys[1] in spec:
      try:
        size = (int(spec[keys[0]]), int(spec[keys[1]]))
      except (KeyError, TypeError, ValueError, OverflowError):
        raise InputError(source, f"intrinsics need both {keys[0]} and "
                         f"{keys[1]}, as integers") from None
      if size == (0, 0):  # a CameraInfo message that does not say
        return None
      return size
  return None


def _distortion(spec: Mapping, source: str) -> lens.Distortion | None:
  key = next((k for k in _DISTORTION_KEYS if k in spec), None)
  model = next((spec[k] for k in _MODEL_KEYS if k in spec), None)
  if model is not None and not isinstance(model, str):
    raise InputError(source, f"the distortion model must be a name, got "
                     f"{reprlib.repr(model)}")
  if key is None:
    coefficients = []
  else:
    value = spec[key]
    coefficients = numbers(_ros_data(value, source, key)
                           if value is not None else [], source)
  try:
    return lens.make_distortion(model, coefficients)
  except ValueError as err:
    raise InputError(source, str(err)) from None
