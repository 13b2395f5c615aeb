"""What `jaxsc complete` reads: input paths, ROS bags, capture and cleanup
flags, each turned into the arguments `capture.load_capture` and
`preprocess.Cleanup` take.

`define_flags(COMMAND.define)` defines the flags (in the order `--help`
lists them) and returns them as one `InputFlags`; the functions below read
their values once absl has parsed them.
"""

from __future__ import annotations

import dataclasses
import pathlib

from absl import app

from jaxsc.cli import command


@dataclasses.dataclass(frozen=True)
class InputFlags:
  """The flag holders of the capture and cleanup flags (`define_flags`)."""

  units: object
  intrinsics: object
  depth_scale: object
  mask: object
  extrinsic: object
  pose: object
  gravity: object
  accelerometer: object
  topic: object
  camera_info_topic: object
  world_frame: object
  every: object
  start: object
  end: object
  crop: object
  remove_plane: object
  plane_distance: object
  cluster: object
  cluster_gap: object
  outliers: object
  outlier_neighbors: object
  outlier_std: object


def define_flags(define) -> InputFlags:
  """Defines the capture and cleanup flags with a command's `define`."""
  units = define("enum", "units", "m",
                 "unit of input coordinates, of lengths given here and of "
                 "outputs (16-bit PNG depth is always millimetres)",
                 enum_values=["m", "cm", "mm"])
  intrinsics = define("string", "intrinsics", None,
                      "depth camera: fx fy cx cy, the 9 numbers of a 3x3 K, "
                      "or a file: JSON/YAML (jaxsc's, ROS camera_info, "
                      "Open3D PinholeCameraIntrinsic, pyrealsense2 fx fy "
                      "ppx ppy; plumb_bob / rational_polynomial distortion "
                      "is undone, other models refused) or text")
  depth_scale = define("float", "depth_scale", None,
                       "depth image units per metre: 1000 for millimetres, "
                       "5000 for TUM RGB-D (the inverse of RealSense's "
                       "get_depth_scale()); default: 16-bit PNG and uint16 "
                       ".npy in millimetres, float .npy in --units")
  mask = define("string", "mask", None,
                "object mask image of a single depth input (non-zero = "
                "object)")
  extrinsic = define("string", "extrinsic", None,
                     "camera_to_world pose in a z-up world: 16 (4x4) or 12 "
                     "(3x4) numbers, or a JSON/NPY/text file")
  pose = define("string", "pose", None,
                "camera_to_world as TF gives it: x y z qx qy qz qw "
                "(translation in --units, quaternion scalar last), the "
                "pose of the camera's optical frame (OpenCV axes) in a z-up "
                "world, e.g. `tf2_echo world camera_depth_optical_frame`; "
                "instead of --extrinsic")
  gravity = define("string", "gravity", None,
                   "gravity in camera coordinates, pointing DOWN (towards "
                   "the floor), 3 numbers of any length: 0 1 0 for an "
                   "upright camera (image rows point down). An "
                   "accelerometer reads the opposite: give a raw reading "
                   "as --accelerometer")
  accelerometer = define("string", "accelerometer", None,
                         "accelerometer reading at rest in camera (optical) "
                         "coordinates, ax ay az in m/s^2: it reads +g "
                         "pointing UP, so gravity is its negation; its "
                         "magnitude must be 9.81 +- 1.5; instead of "
                         "--gravity")
  topic = define("string", "topic", None,
                 "ROS bag INPUTs (.bag, .db3, .mcap, or a ROS 2 bag folder; "
                 "pip install 'jaxsc[ros]'): the sensor_msgs/PointCloud2 "
                 "or depth sensor_msgs/Image topic; each message is a view "
                 "OUT/<bag stem>_<index>/, posed by the bag's TF")
  camera_info_topic = define("string", "camera_info_topic", None,
                             "the depth images' sensor_msgs/CameraInfo; "
                             "default <topic namespace>/camera_info")
  world_frame = define("string", "world_frame", None,
                       "TF frame of a bag's camera_to_world (z up); default "
                       "the root of the sensor frame's TF tree")
  every = define("integer", "every", 1,
                 "complete every N-th selected message of a bag",
                 lower_bound=1)
  start = define("float", "start", None,
                 "first message of a bag to complete, seconds from its "
                 "start")
  end = define("float", "end", None,
               "last message of a bag to complete, seconds from its start")
  crop = define("string", "crop", None,
                "keep points in the box lo_x lo_y lo_z hi_x hi_y hi_z of the "
                "output frame (--frame)")
  remove_plane = define("bool", "remove_plane", False,
                        "remove the table plane (RANSAC)")
  plane_distance = define("float", "plane_distance", None,
                          "plane inlier distance; default 6 mm")
  cluster = define("bool", "cluster", False, "keep the largest cluster")
  cluster_gap = define("float", "cluster_gap", None,
                       "gap that splits clusters; default 1 cm")
  outliers = define("bool", "remove_outliers", False,
                    "statistical outlier removal")
  outlier_neighbors = define("integer", "outlier_neighbors", 20,
                             "k of the outlier test", lower_bound=1)
  outlier_std = define("float", "outlier_std", 3.0,
                       "outlier cut, in standard deviations")
  return InputFlags(
    units=units, intrinsics=intrinsics, depth_scale=depth_scale, mask=mask,
    extrinsic=extrinsic, pose=pose, gravity=gravity,
    accelerometer=accelerometer, topic=topic,
    camera_info_topic=camera_info_topic, world_frame=world_frame, every=every,
    start=start, end=end, crop=crop, remove_plane=remove_plane,
    plane_distance=plane_distance, cluster=cluster, cluster_gap=cluster_gap,
    outliers=outliers, outlier_neighbors=outlier_neighbors,
    outlier_std=outlier_std)


def split_values(text: str | None) -> list[str] | None:
  """A vector flag's value as a list of numbers (as text) or one path."""
  if text is None:
    return None
  parts = [p for p in text.replace(",", " ").split() if p]
  return parts if all(command.is_number(p) for p in parts) else [text]


def read_manifest(path: str | None) -> list[str]:
  """The inputs a manifest file lists (none for None): one path per line,
  relative to the manifest's folder unless absolute; blank lines and
  `#` comments skipped.

  Raises:
    app.UsageError: naming the file if it cannot be read.
  """
  if path is None:
    return []
  manifest = pathlib.Path(path)
  try:
    lines = manifest.read_text(encoding="utf-8").splitlines()
  except (OSError, UnicodeDecodeError) as err:
    raise app.UsageError(f"--manifest {path}: cannot read it ({err})"
                         ) from None
  entries = [line.split("#", 1)[0].strip() for line in lines]
  return [str(manifest.parent / entry) for entry in entries if entry]


def expand_inputs(args: list[str], flags: InputFlags,
                  notes: list[str] | None = None) -> list[pathlib.Path]:
  """Input paths, each directory replaced by its input files (sorted).

  Sidecars (`.json`), masks (`*_mask.*`, each its depth image's) and colour
  images inside a directory are not inputs (`capture.folder_inputs`); a
  line per directory with colour images goes to `notes`. Missing paths are
  kept; they fail one by one. A ROS bag becomes its selected messages
  (`rosbag.View`s, named by `.stem` as files are).
  """
  from jaxsc.io import capture, rosbag

  out = []
  for arg in args:
    path = pathlib.Path(arg)
    if rosbag.is_bag(path):
      out.extend(bag_views(path, flags))
      continue
    if not path.is_dir():
      out.append(path)
      continue
    inputs, colour = capture.folder_inputs(path)
    out.extend(inputs)
    if colour and notes is not None:
      names = ", ".join(p.name for p in colour[:3])
      more = f" and {len(colour) - 3} more" if len(colour) > 3 else ""
      notes.append(f"{path}: skipped {len(colour)} colour image(s) "
                   f"({names}{more}): depth images are 16-bit")
  return out


def bag_views(path: pathlib.Path, flags: InputFlags) -> list:
  """A bag's messages selected by --every, --start and --end.

  Raises:
    app.UsageError: naming the bag, if it cannot be read or lacks the
      --topic (listing its topics).
  """
  from jaxsc.io import rosbag
  from jaxsc.io.errors import InputError

  try:
    bag = rosbag.Bag(path, flags.topic.value,
                     camera_info_topic=flags.camera_info_topic.value,
                     world_frame=flags.world_frame.value)
  except InputError as err:
    raise app.UsageError(str(err)) from None
  views = bag.views(flags.every.value, flags.start.value, flags.end.value)
  if not views:
    times = bag.seconds
    span = f" at {times[0]:.3f} to {times[-1]:.3f} s" if len(times) else ""
    raise app.UsageError(f"{path}: --start/--end select none of the "
                         f"{len(times)} message(s) of {flags.topic.value}"
                         f"{span}")
  return views


def load_kwargs(flags: InputFlags) -> dict:
  """The capture flags as `capture.load_capture` keyword arguments.

  Raises:
    app.UsageError: for two orientations at once (--extrinsic, --pose,
      --gravity, --accelerometer), a quaternion that is not unit, an
      accelerometer reading that is not gravity, a bad --depth_scale.
  """
  from jaxsc.io import camera, depth
  from jaxsc.io.errors import InputError

  given = [f"--{flag.name}" for flag in (flags.extrinsic, flags.pose,
                                         flags.gravity, flags.accelerometer)
           if flag.value is not None]
  if len(given) > 1:
    raise app.UsageError(f"{' and '.join(given)} each give the camera's "
                         f"orientation: give one")
  pose, gravity = split_values(flags.extrinsic.value), split_values(
    flags.gravity.value)
  try:
    if flags.pose.value is not None:
      pose = camera.pose_from_tf(split_values(flags.pose.value))
    if flags.accelerometer.value is not None:
      gravity = camera.gravity_from_accelerometer(
        split_values(flags.accelerometer.value))
    depth.check_depth_scale(flags.depth_scale.value)
  except InputError as err:
    raise app.UsageError(str(err)) from None
  except ValueError as err:
    raise app.UsageError(f"--depth_scale: {err}") from None
  return dict(units=flags.units.value,
              intrinsics=split_values(flags.intrinsics.value),
              mask=flags.mask.value, camera_to_world=pose, gravity=gravity,
              depth_scale=flags.depth_scale.value)


def output_names(paths: list[pathlib.Path]) -> list[str]:
  """One distinct folder name per input: its stem, numbered where stems
  repeat, skipping numbers another input's stem already is (`a.ply a.pcd
  a_2.ply` give `a a_3 a_2`, never one folder for two results)."""
  stems = [path.stem for path in paths]
  reserved, taken, names = set(stems), set(), []
  for stem in stems:
    name, number = stem, 1
    while name in taken or (number > 1 and name in reserved):
      number += 1
      name = f"{stem}_{number}"
    taken.add(name)
    names.append(name)
  return names


def cleanup(flags: InputFlags, unit_scale: float):
  """The cleanup flags in metres (lengths are given in --units)."""
  from jaxsc.completion import preprocess

  crop = split_values(flags.crop.value)
  if crop is not None:
    if len(crop) != 6:
      raise app.UsageError(f"--crop needs 6 numbers (lo_x lo_y lo_z hi_x "
                           f"hi_y hi_z), got {crop}")
    crop = ([float(v) for v in crop[:3]], [float(v) for v in crop[3:]])
  defaults = preprocess.Cleanup()
  lengths = {}
  for flag, name in ((flags.plane_distance, "plane_distance"),
                     (flags.cluster_gap, "cluster_gap")):
    if flag.value is not None:
      lengths[name] = flag.value * unit_scale
  try:
    return preprocess.Cleanup(
      crop=crop, remove_plane=flags.remove_plane.value,
      cluster=flags.cluster.value, remove_outliers=flags.outliers.value,
      outlier_neighbors=flags.outlier_neighbors.value,
      outlier_std=flags.outlier_std.value,
      plane_distance=lengths.get("plane_distance", defaults.plane_distance),
      cluster_gap=lengths.get("cluster_gap", defaults.cluster_gap))
  except ValueError as err:
    raise app.UsageError(str(err)) from None
