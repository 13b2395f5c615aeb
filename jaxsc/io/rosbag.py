"""ROS bags as captures: one view per message of a sensor topic.

ROS 1 bags (`.bag`) and ROS 2 bags (a folder with `metadata.yaml`, or
its `.db3` / `.mcap` file) are read through the pure-Python `rosbags`
package, the optional extra `pip install 'jaxsc[ros]'`; jaxsc imports
without it and says so when a bag is given.

- `sensor_msgs/PointCloud2` (decoded by `io.ros_messages`): float or
  integer `x`, `y`, `z` fields at any offsets, any `point_step` and
  `row_step` padding; NaN points (the no-return pixels of an organised
  cloud) are dropped; big-endian clouds are refused.
- `sensor_msgs/Image` depth: `16UC1` (or `mono16`) in millimetres, `32FC1`
  in metres (`depth_scale` overrides either), with the
  `sensor_msgs/CameraInfo` of its namespace (`.../camera_info`, or
  `camera_info_topic`) nearest in time, read as a `camera_info` file is
  (`io.calibration`): its lens distortion is undone.
- Pose: where the bag has TF (`/tf`, `/tf_static`), `camera_to_world` is
  the chain from the message's `header.frame_id` to `world_frame` (default:
  the root of the TF tree holding that frame, and the capture says so),
  each `/tf` transform the one nearest the message's stamp (`io.tf`).
  Without TF there is no pose, and gravity or an upright camera applies as
  for any capture; a pose or gravity given by the caller wins over TF.

Times are header stamps (the bag's receive time where a stamp is 0);
`start` and `end` select by receive time, in seconds from the bag's
first message. ROS data are metres (REP 103): `units` only chooses the
outputs' unit. Errors are `InputError`s naming the bag.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import weakref

import numpy as np

from jaxsc.io import camera, capture, ros_messages, tf
from jaxsc.io.errors import InputError

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
IMAGE_TYPE = "sensor_msgs/msg/Image"
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
TF_TOPICS = {"/tf": False, "/tf_static": True}  # topic -> static
INSTALL = "reading ROS bags needs the rosbags package: pip install 'jaxsc[ros]'"
# A TF transform further than this from the message is reported: the pose
# may be stale (a robot that stopped publishing, a bag cut short).
TF_GAP_WARNING_S = 0.5


def is_bag(path: str | os.PathLike) -> bool:
  """Whether a path is a ROS bag: a `.bag`, `.db3` or `.mcap` file, or a
  folder holding `metadata.yaml` (a ROS 2 bag)."""
  path = pathlib.Path(path)
  if path.is_dir():
    return (path / "metadata.yaml").is_file()
  return path.suffix.lower() in BAG_SUFFIXES


def _rosbags(path):
  """The `rosbags` reader module and its errors, or an InputError."""
  try:
    from rosbags import highlevel, rosbag1, rosbag2, typesys
  except ImportError:
    raise InputError(path, INSTALL) from None
  errors = (highlevel.AnyReaderError, rosbag1.ReaderError,
            rosbag2.ReaderError, OSError, ValueError, KeyError, EOFError)
  return highlevel, typesys, errors


@dataclasses.dataclass(frozen=True, eq=False)
class View:
  """One message of a bag's topic: a capture once `load`ed.

  Attributes:
    bag: the open bag.
    index: the message's index in the topic (0 = its first message).
    time_ns: its receive time in the bag, nanoseconds.
  """

  bag: Bag
  index: int
  time_ns: int

  @property
  def name(self) -> str:
    """`<bag stem>_<index>`, zero-padded to the topic's message count."""
    return f"{self.bag.stem}_{self.index:0{self.bag.digits}d}"

  @property
  def stem(self) -> str:
    """The output folder's name, as a file's stem is (`name`)."""
    return self.name

  @property
  def source(self) -> str:
    """`<bag>:<topic>/<name>`: the capture's `source`."""
    return f"{self.bag.path}:{self.bag.topic}/{self.name}"

  def load(self, **kwargs) -> capture.Capture:
    """The message as a capture; `Bag.load`'s keyword arguments."""
    return self.bag.load(self, **kwargs)


class Bag:
  """A bag opened on one topic, with its TF and camera info read.

    with jaxsc.io.rosbag.Bag("capture.bag", "/camera/depth/points") as bag:
      captures = [view.load() for view in bag.views(every=10)]

  Attributes:
    path: the bag.
    topic: the sensor topic.
    kind: "cloud" (PointCloud2) or "depth" (Image).
    tf: the bag's `tf.TfTree` (empty without TF).
    world_frame: the `world_frame` asked for, or None for each frame's
      TF root.
  """

  def __init__(self, path: str | os.PathLike, topic: str | None, *,
               camera_info_topic: str | None = None,
               world_frame: str | None = None):
    """Opens the bag and reads its TF and camera info.

    Args:
      path: the bag (see `is_bag`).
      topic: a PointCloud2 or depth Image topic; None raises an error
        listing the bag's topics.
      camera_info_topic: the depth image's CameraInfo topic; default its
        namespace's `camera_info`.
      world_frame: the TF frame poses are given in; default the root of
        the sensor frame's tree.

    Raises:
      InputError: naming the bag: rosbags missing, unreadable bag, no
        such topic, a topic of another type, no camera info for a depth
        topic, a `world_frame` without TF.
    """
    self.path = pathlib.Path(path)
    self.topic, self.world_frame = topic, world_frame
    highlevel, typesys, self._errors = _rosbags(self.path)
    if not self.path.exists():
      raise InputError(self.path, "no such bag")
    try:
      self._reader = highlevel.AnyReader(
        [self.path],
        default_typestore=typesys.get_typestore(typesys.Stores.LATEST))
      self._reader.open()
    except self._errors as err:
      raise InputError(self.path, f"cannot read the bag ({err})") from None
    # Closed when the bag is dropped, so a caller that forgets `close`
    # leaks no file.
    self._finalizer = weakref.finalize(self, self._reader.close)
    self._cursor = None
    try:
      self._open(topic, camera_info_topic)
    except BaseException:
      self.close()
      raise

  def _open(self, topic, camera_info_topic) -> None:
    topics = self._reader.topics
    if topic not in topics:
      listing = "; ".join(f"{name} ({info.msgtype})"
                          for name, info in topics.items())
      wanted = (f"no topic {topic!r}" if topic is not None
                else "a bag needs a topic (--topic)")
      raise InputError(self.path, f"{wanted}; its topics: {listing}")
    msgtype = topics[topic].msgtype
    if msgtype not in (CLOUD_TYPE, IMAGE_TYPE):
      raise InputError(self.path, f"topic {topic} is {msgtype}; jaxsc "
                       f"completes {CLOUD_TYPE} or a depth {IMAGE_TYPE}")
    self.kind = "cloud" if msgtype == CLOUD_TYPE else "depth"
    self._connections = topics[topic].connections
    self._times = np.asarray(
      [time for _, time, _ in self._messages(self._connections)], np.int64)
    self.digits = max(4, len(str(max(len(self._times) - 1, 0))))
    self.tf = tf.TfTree(os.fspath(self.path))
    for name, static in TF_TOPICS.items():
      if name in topics and topics[name].msgtype == TF_TYPE:
        self._read_tf(topics[name].connections, static)
    if self.world_frame is not None and not self.tf:
      raise InputError(self.path, f"a world frame ({self.world_frame}) is "
                       f"given but the bag has no /tf or /tf_static")
    self._info_topic, self._infos = None, []
    if self.kind == "depth":
      self._read_infos(topics, camera_info_topic)

  @property
  def stem(self) -> str:
    """The bag's name without suffix (a ROS 2 folder's name)."""
    return self.path.stem if self.path.is_file() else self.path.name

  def _messages(self, connections, start=None):
    """`(connection, time, raw)` of the connections from `start` on."""
    try:
      yield from self._reader.messages(connections, start=start)
    except self._errors as err:
      raise InputError(self.path, f"corrupt bag ({err})") from None

  def _decode(self, connection, raw):
    try:
      return self._reader.deserialize(raw, connection.msgtype)
    except self._errors as err:
      raise InputError(self.path, f"corrupt {connection.msgtype} message "
                       f"on {connection.topic} ({err})") from None

  def _read_tf(self, connections, static: bool) -> None:
    for connection, time, raw in self._messages(connections):
      for item in self._decode(connection, raw).transforms:
        t, q = item.transform.translation, item.transform.rotation
        self.tf.add(item.header.frame_id, item.child_frame_id,
                    _stamp(item.header) or time,
                    [t.x, t.y, t.z, q.x, q.y, q.z, q.w], static)

  def _read_infos(self, topics, camera_info_topic) -> None:
    name = camera_info_topic or self.topic.rsplit("/", 1)[0] + "/camera_info"
    found = [t for t, info in topics.items() if info.msgtype == INFO_TYPE]
    self._missing_info = (
      f"no {INFO_TYPE} messages on {name} for the depth images (camera "
      f"info topics: {', '.join(found) or 'none'}); give "
      f"--camera_info_topic or --intrinsics")
    if name not in found:
      return
    self._info_topic = name
    for connection, time, raw in self._messages(topics[name].connections):
      message = self._decode(connection, raw)
      self._infos.append((_stamp(message.header) or time, {
        "width": message.width, "height": message.height,
        "K": list(_field(message, "K")), "D": list(_field(message, "D")),
        "distortion_model": message.distortion_model}))

  @property
  def seconds(self) -> np.ndarray:
    """`(k,)` receive time of each message of the topic, seconds from the
    bag's first message."""
    return (self._times - self._reader.start_time) * 1e-9

  def views(self, every: int = 1, start: float | None = None,
            end: float | None = None) -> list[View]:
    """The selected messages, in bag order.

    Args:
      every: keep every N-th message of those in the time range.
      start, end: seconds from the bag's first message (receive time),
        both inclusive; None for the bag's start or end.

    Returns:
      The views; their `index` is the message's index in the topic
      whatever the selection, so names stay the same across selections.
    """
    if every < 1:
      raise ValueError(f"every must be >= 1, got {every}")
    # In whole nanoseconds, so that a message at exactly `end` is kept.
    offsets = self._times - self._reader.start_time
    keep = np.ones(len(offsets), bool)
    if start is not None:
      keep &= offsets >= round(start * 1e9)
    if end is not None:
      keep &= offsets <= round(end * 1e9)
    indices = np.flatnonzero(keep)[::every]
    return [View(self, int(i), int(self._times[i])) for i in indices]

  def load(self, view: View, *, units: str = "m", intrinsics=None,
           mask=None, camera_to_world=None, gravity=None,
           depth_scale: float | None = None) -> capture.Capture:
    """One message as a capture, as `capture.load_capture` makes one.

    Args:
      view: one of `views()`.
      units: the outputs' unit (ROS data are metres); `camera_to_world`
        translations are in it.
      intrinsics: for depth: overrides the CameraInfo (anything
        `camera.parse_camera` takes).
      mask: for depth: a path or `(h, w)` array.
      camera_to_world, gravity: the camera's orientation, overriding TF.
      depth_scale: depth units per metre; default 16UC1 millimetres and
        32FC1 metres.

    Returns:
      The capture, `source` `view.source`; `frame_source` "tf" where TF
      gave the pose.
    """
    scale = capture.check_units(units)
    message = self._read(view)
    source = view.source
    stamp = _stamp(message.header) or view.time_ns
    notes, tf_pose = [], None
    if camera_to_world is None and gravity is None and self.tf:
      tf_pose = self._tf_pose(tf.frame_name(message.header.frame_id), stamp,
                              notes)
      if tf_pose is not None:
        camera_to_world = tf_pose.copy()
        camera_to_world[:3, 3] /= scale  # make_capture takes `units`
    kwargs = dict(units=units, mask=mask, camera_to_world=camera_to_world,
                  gravity=gravity)
    if self.kind == "cloud":
      points = ros_messages.cloud_points(message, source) / scale
      result = capture.make_capture(source, points=points, **kwargs)
    else:
      depth_m = ros_messages.depth_image(message, source, depth_scale)
      if intrinsics is None:
        intrinsics = self._intrinsics(stamp, depth_m.shape, source)
      result = capture.make_capture(source, depth_m=depth_m,
                                    intrinsics=intrinsics, **kwargs)
    if not notes:
      return result
    return dataclasses.replace(
      result, warnings=result.warnings + tuple(notes),
      frame_source="tf" if tf_pose is not None else result.frame_source)

  def _read(self, view: View):
    """The view's message, from the running cursor when it is the next
    one (a pass in order reads the bag once)."""
    if self._cursor is None or self._cursor[1] != view.index:
      if self._cursor is not None:
        self._cursor[0].close()
      first = int(np.searchsorted(self._times, view.time_ns))
      self._cursor = [self._messages(self._connections, view.time_ns), first]
    for connection, _, raw in self._cursor[0]:
      self._cursor[1] += 1
      if self._cursor[1] - 1 == view.index:
        return self._decode(connection, raw)
    raise InputError(self.path, f"message {view.index} of {self.topic} "
                     f"is gone (the bag changed since it was opened)")

  def _tf_pose(self, frame: str, stamp: int, notes: list[str]):
    """`camera_to_world` in metres from TF, or None (with a note)."""
    if self.world_frame is None and frame not in self.tf.frames:
      notes.append(f"the sensor frame {frame!r} is not in the bag's TF: no "
                   f"camera pose")
      return None
    world = self.world_frame or self.tf.root(frame)
    pose, gap = self.tf.pose(frame, world, stamp)
    if self.world_frame is None:
      notes.append(f"camera_to_world from TF: {frame!r} in {world!r}, the "
                   f"root of its TF tree (--world_frame for another)")
    if gap > TF_GAP_WARNING_S:
      notes.append(f"the nearest TF transform is {gap:.2f} s from the "
                   f"message: the pose may be stale")
    return pose

  def _intrinsics(self, stamp: int, shape, source: str) -> dict:
    """The nearest CameraInfo as a mapping, checked against the image."""
    if not self._infos:
      raise InputError(source, self._missing_info)
    times = np.asarray([time for time, _ in self._infos], np.int64)
    info = self._infos[int(np.abs(times - stamp).argmin())][1]
    # Checked here so that an error names the topic, not --intrinsics.
    camera.parse_camera(info, shape[1], shape[0],
                        f"{self.path}:{self._info_topic}")
    return info

  def close(self) -> None:
    """Closes the bag (idempotent); its views can no longer load."""
    if self._cursor is not None:
      self._cursor[0].close()
      self._cursor = None
    self._finalizer()

  def __enter__(self) -> Bag:
    return self

  def __exit__(self, *exc) -> None:
    self.close()


def _stamp(header) -> int:
  """A header's stamp in nanoseconds (0 where the sender left it 0)."""
  return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _field(message, name: str):
  """A CameraInfo field by its ROS 1 (`K`) or ROS 2 (`k`) name."""
  value = getattr(message, name, None)
  return getattr(message, name.lower()) if value is None else value
