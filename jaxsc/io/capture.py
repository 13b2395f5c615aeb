"""One capture: an input file (or arrays) as camera-frame points in metres.

A capture is a point cloud in the camera frame, or a depth image with its
intrinsics and an optional mask, plus what is known of the camera's
orientation: a `camera_to_world` pose in a z-up world, a gravity vector, or
nothing (then the camera is assumed upright, and the capture says so).
Flags win over a sidecar JSON beside the file (`camera.read_sidecar`).

Units: `units` is the unit of every coordinate the caller gives (cloud
values, float depth, pose translations) and of the outputs; 16-bit depth
is millimetres whatever `units` says, unless a `depth_scale` (depth units
per metre) says otherwise. Internally everything is metres.

A depth image is lifted through its camera's lens distortion where the
intrinsics file states one (`io.lens`). In a capture folder a depth image
`<stem>.png` takes `<stem>_mask.png` as its mask, and colour images are
skipped (`folder_inputs`). Arrays may also be Open3D or trimesh point
clouds (`points_array`), without either library imported here.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

import numpy as np

from jaxsc.geometry import cameras, frames
from jaxsc.io import camera, clouds, depth, lens
from jaxsc.io.errors import InputError

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
INPUT_SUFFIXES = clouds.CLOUD_SUFFIXES + clouds.ARRAY_SUFFIXES + (
  depth.IMAGE_SUFFIXES)

# "tf": a ROS bag's TF tree (`io.rosbag`).
FRAME_SOURCES = ("extrinsic", "gravity", "sidecar", "tf", "assumed upright")
ASSUMED_UPRIGHT = ("no camera pose or gravity given: assumed an upright "
                   "camera (image rows point down, optical axis level)")


@dataclasses.dataclass(frozen=True)
class Capture:
  """An input view, before any cleanup.

  Attributes:
    source: the input's name (its path, or "points"/"depth" for arrays).
    points: `(n, 3)` float64 camera-frame points in metres; may hold
      non-finite rows (`preprocess` drops them).
    kind: "cloud" or "depth".
    units: the caller's unit ("m", "cm" or "mm") for outputs.
    camera_to_world: `(4, 4)` pose in metres, or None.
    gravity: `(3,)` unit gravity in camera coordinates, or None.
    frame_source: how the orientation is known, one of `FRAME_SOURCES`.
    intrinsics: the depth image's camera, or None for clouds.
    distortion: the depth camera's lens distortion (already undone in
      `points`), or None.
    warnings: one-line notes for the user.
  """

  source: str
  points: np.ndarray
  kind: str
  units: str = "m"
  camera_to_world: np.ndarray | None = None
  gravity: np.ndarray | None = None
  frame_source: str = "assumed upright"
  intrinsics: cameras.Intrinsics | None = None
  distortion: lens.Distortion | None = None
  warnings: tuple[str, ...] = ()

  @property
  def unit_scale(self) -> float:
    """Metres per output unit."""
    return UNITS[self.units]

  @property
  def name(self) -> str:
    """The input's stem, e.g. "view_007" of "scans/view_007.ply"."""
    return pathlib.Path(self.source).stem

  @property
  def camera_to_gravity(self) -> np.ndarray:
    """`(4, 4)` rotation from the camera to the gravity-aligned frame."""
    if self.camera_to_world is not None:
      return frames.camera_to_gravity_from_extrinsic(self.camera_to_world)
    if self.gravity is not None:
      return frames.camera_to_gravity_from_gravity(self.gravity)
    return frames.camera_to_gravity_from_gravity(frames.UPRIGHT_GRAVITY)


def check_units(units: str) -> float:
  """Metres per unit; raises ValueError for an unknown unit."""
  if units not in UNITS:
    raise ValueError(f"units must be one of {sorted(UNITS)}, got {units!r}")
  return UNITS[units]


def load_capture(path: str | os.PathLike, *, units: str = "m",
                 intrinsics=None, mask=None, camera_to_world=None,
                 gravity=None, depth_scale: float | None = None,
                 use_sidecar: bool = True) -> Capture:
  """Reads one input file as a capture: the way to complete a file from
  Python.

    capture = jaxsc.io.load_capture("view_007.png",
                                    intrinsics="camera_info.yaml",
                                    camera_to_world=pose_4x4)
    result = model.complete_many([capture])[0]

  Args:
    path: a cloud (`.ply`, `.pcd`, `.xyz`, `.npy`/`.npz` `(n, 3)`) or a
      depth image (16-bit `.png` mm, `.npy`/`.npz` `(h, w)`).
    units: unit of the file's coordinates, the pose and the outputs.
    intrinsics: for depth images: anything `camera.parse_camera` takes
      (numbers, a mapping, or a JSON / YAML / text file such as a ROS
      `camera_info`, an Open3D or a pyrealsense2 intrinsics file); a lens
      distortion it states is undone.
    mask: for depth images: a path or an `(h, w)` bool array; default the
      sidecar's, else `<stem>_mask.png` beside the file if there is one.
    camera_to_world: anything `camera.parse_pose` takes, or None.
    gravity: 3 numbers pointing down in camera coordinates, or None.
    depth_scale: depth units per metre of a depth image (1000 for
      millimetres, 5000 for TUM); None: 16-bit PNG and uint16 NPY hold
      millimetres and float NPY holds `units`.
    use_sidecar: read `<stem>.json` beside the file for what is not given.

  Returns:
    The capture.

  Raises:
    InputError: naming the file, for any problem with it.
  """
  path = pathlib.Path(path)
  try:
    depth_scale = depth.check_depth_scale(depth_scale)
  except ValueError as err:
    raise InputError(path, str(err)) from None
  try:
    return _load(path, units, intrinsics, mask, camera_to_world, gravity,
                 depth_scale, use_sidecar)
  except InputError as err:
    if err.source == os.fspath(path):
      raise
    # A sidecar, mask or camera file failed: name the input first.
    raise InputError(path, str(err)) from None


def _load(path: pathlib.Path, units, intrinsics, mask, camera_to_world,
          gravity, depth_scale, use_sidecar) -> Capture:
  scale = check_units(units)
  suffix = path.suffix.lower()
  if suffix not in INPUT_SUFFIXES:
    raise InputError(path, f"unknown input format {suffix!r}; expected a "
                     f"point cloud (.ply, .pcd, .xyz, .npy, .npz) or a depth "
                     f"image (.png, .npy)")
  if not path.is_file():
    raise InputError(path, "no such file" if not path.exists()
                     else "not a regular file")
  sidecar = camera.read_sidecar(path) if use_sidecar else None
  kwargs = dict(units=units, intrinsics=intrinsics, mask=mask,
                camera_to_world=camera_to_world, gravity=gravity,
                sidecar=sidecar)
  if suffix in clouds.CLOUD_SUFFIXES:
    return make_capture(path, points=clouds.read_cloud(path), **kwargs)
  if suffix in depth.IMAGE_SUFFIXES:
    depth_m = depth.read_depth_png(path, depth_scale)
  else:
    array, key = clouds.read_array(path, ("points", "depth"))
    if key != "depth" and (array.ndim != 2 or array.shape[1] == 3):
      return make_capture(path, points=clouds.as_points(array, path),
                          **kwargs)
    depth_m = depth.depth_from_array(array, scale, path, depth_scale)
  if mask is None and (sidecar is None or sidecar.mask is None):
    kwargs["mask"] = depth.mask_beside(path)
  return make_capture(path, depth_m=depth_m, **kwargs)


def folder_inputs(folder: str | os.PathLike
                  ) -> tuple[list[pathlib.Path], list[pathlib.Path]]:
  """The input files of a capture folder, sorted, and its colour images.

  Sidecars (`.json`), masks (`<stem>_mask.*`, each its depth image's) and
  colour images (8-bit RGB / RGBA / palette PNG or JPEG, e.g. the colour
  half of RGB-D pairs) are not inputs.

  Args:
    folder: the directory.

  Returns:
    inputs: files to read as captures.
    colour: colour images skipped.
  """
  inputs, colour = [], []
  for path in sorted(pathlib.Path(folder).iterdir()):
    if not path.is_file() or depth.is_mask_name(path):
      continue
    if depth.is_colour_image(path):
      colour.append(path)
    elif path.suffix.lower() in INPUT_SUFFIXES:
      inputs.append(path)
  return inputs, colour


def points_array(points) -> np.ndarray:
  """The coordinates of an array or a point-cloud object, duck-typed.

  Accepts an `(n, 3)` array (anything `np.asarray` takes), an Open3D
  `PointCloud` (its `.points`), a trimesh `PointCloud` or mesh (its
  `.vertices`) and a `jaxsc.types.PointCloud` of one cloud (its real
  `.points`, by `.mask`), without importing any of those libraries.

  Args:
    points: the cloud.

  Returns:
    The coordinates as a numpy array (checked by the caller).
  """
  if isinstance(points, np.ndarray):
    return points
  for name in ("points", "vertices"):
    value = getattr(points, name, None)
    if value is None or callable(value):
      continue
    array = np.asarray(value)
    keep = getattr(points, "mask", None)
    if keep is not None and not callable(keep):
      keep = np.asarray(keep)
      if keep.shape == array.shape[:-1] and keep.dtype == bool:
        array = array[keep]
    return array
  return np.asarray(points)


def make_capture(source, *, points=None, depth_m=None, units: str = "m",
                 intrinsics=None, mask=None, camera_to_world=None,
                 gravity=None, sidecar: camera.Sidecar | None = None
                 ) -> Capture:
  """A capture from arrays: a cloud in `units` or a depth image in metres.

  Args:
    source: the input's name for errors and outputs.
    points: `(n, 3)` camera-frame coordinates in `units` (or an Open3D /
      trimesh point cloud, see `points_array`); or None.
    depth_m: `(h, w)` z-depth in metres; or None. Exactly one is given.
    units: see `load_capture`.
    intrinsics: for depth: anything `camera.parse_camera` takes.
    mask: for depth: a path or an `(h, w)` array (non-zero = object).
    camera_to_world: anything `camera.parse_pose` takes, or None.
    gravity: 3 numbers, or None.
    sidecar: the input's sidecar, consulted for what is not given.

  Returns:
    The capture.
  """
  source = os.fspath(source)
  scale = check_units(units)
  if (points is None) == (depth_m is None):
    raise ValueError("give exactly one of points and depth")
  warnings = []
  distortion = None
  if points is not None:
    if mask is not None:
      raise InputError(source, "--mask applies to depth images only; crop "
                       "a point cloud with the crop box instead")
    cloud = clouds.as_points(points_array(points), source) * scale
    view_intrinsics = None
    kind = "cloud"
  else:
    cloud, view_intrinsics, distortion, failed = _lift(
      source, depth_m, intrinsics, mask, sidecar)
    if failed:
      warnings.append(f"{failed} pixel(s) lie beyond where the lens "
                      f"distortion model can be inverted: dropped")
    kind = "depth"
  pose, grav, frame_source = _orientation(source, camera_to_world, gravity,
                                          sidecar, scale)
  if frame_source == "assumed upright":
    warnings.append(ASSUMED_UPRIGHT)
  return Capture(source=source, points=cloud, kind=kind, units=units,
                 camera_to_world=pose, gravity=grav,
                 frame_source=frame_source, intrinsics=view_intrinsics,
                 distortion=distortion, warnings=tuple(warnings))


def _lift(source, depth_m, intrinsics, mask, sidecar):
  """Back-projects a depth image with its intrinsics, lens and mask."""
  depth_m = np.asarray(depth_m)
  if depth_m.ndim != 2:
    raise InputError(source, f"a depth image must be (h, w), got shape "
                     f"{depth_m.shape}")
  height, width = depth_m.shape
  if intrinsics is None and sidecar is not None and sidecar.intrinsics:
    intrinsics, name = sidecar.intrinsics, os.fspath(sidecar.path)
  else:
    name = "--intrinsics"
  if intrinsics is None:
    raise InputError(source, "a depth image needs intrinsics: pass "
                     "--intrinsics fx fy cx cy (or a 3x3 K or a JSON/YAML "
                     "file), or put them in a sidecar JSON")
  view_intrinsics, distortion = camera.parse_camera(intrinsics, width,
                                                    height, name)
  if mask is None and sidecar is not None:
    mask = sidecar.mask
  if mask is not None and not isinstance(mask, np.ndarray):
    mask = depth.read_mask(mask, depth_m.shape)
  elif mask is not None and mask.shape != depth_m.shape:
    raise InputError(source, f"mask is {mask.shape[1]}x{mask.shape[0]} but "
                     f"the depth image is {width}x{height} (width x height)")
  points, failed = lens.backproject(
    depth_m, view_intrinsics, distortion,
    None if mask is None else mask.astype(bool))
  return points.astype(np.float64), view_intrinsics, distortion, failed


def _orientation(source, camera_to_world, gravity, sidecar, scale):
  """`(pose in metres | None, gravity | None, frame source)`."""
  if camera_to_world is not None and gravity is not None:
    raise InputError(source, "give either a camera pose (--extrinsic) or "
                     "--gravity, not both")
  if camera_to_world is not None:
    return _metric(camera.parse_pose(camera_to_world), scale), None, (
      "extrinsic")
  if gravity is not None:
    return None, camera.parse_gravity(gravity), "gravity"
  if sidecar is not None and sidecar.camera_to_world is not None:
    return _metric(sidecar.camera_to_world, scale), None, "sidecar"
  return None, None, "assumed upright"


def _metric(pose: np.ndarray, scale: float) -> np.ndarray:
  pose = np.array(pose, np.float64)
  pose[:3, 3] *= scale
  return pose
