"""Small ROS bags written by `rosbags` itself, for the tests that read them
(tests/io/rosbag_test.py, tests/cli/watch_test.py)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

T0 = 1_700_000_000 * 10**9  # the first message's time, ns
SECOND = 10**9
CLOUD = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"
INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
KINDS = ("ros1", "sqlite3", "mcap")


class BagWriter:
  """Writes a ROS 1 bag or a ROS 2 bag (sqlite3 or mcap) of typed messages.

  Message fields follow the kind's typestore (ROS 1 headers have `seq`,
  its CameraInfo `K` and `D`; ROS 2's `k` and `d`).
  """

  def __init__(self, path, kind: str):
    pytest.importorskip("rosbags")
    from rosbags import rosbag1, rosbag2
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    self.ros1 = kind == "ros1"
    self.store = get_typestore(Stores.ROS1_NOETIC if self.ros1
                               else Stores.ROS2_HUMBLE)
    # The stores lack tf2_msgs; its one message, as tf2_msgs defines it.
    self.store.register(get_types_from_msg(
      "geometry_msgs/TransformStamped[] transforms", TF))
    self.types = self.store.types
    if self.ros1:
      self.writer = rosbag1.Writer(path)
    else:
      plugin = (rosbag2.StoragePlugin.MCAP if kind == "mcap"
                else rosbag2.StoragePlugin.SQLITE3)
      self.writer = rosbag2.Writer(path, version=9, storage_plugin=plugin)
    self.writer.open()
    self.connections = {}

  def write(self, topic: str, msgtype: str, time_ns: int, message) -> None:
    if topic not in self.connections:
      self.connections[topic] = self.writer.add_connection(
        topic, msgtype, typestore=self.store)
    serialize = (self.store.serialize_ros1 if self.ros1
                 else self.store.serialize_cdr)
    self.writer.write(self.connections[topic], time_ns,
                      serialize(message, msgtype))

  def header(self, time_ns: int, frame: str):
    stamp = self.types["builtin_interfaces/msg/Time"](
      sec=time_ns // SECOND, nanosec=time_ns % SECOND)
    extra = {"seq": 0} if self.ros1 else {}
    return self.types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame,
                                             **extra)

  def cloud(self, topic, time_ns, frame, points, *, height=1, code="<f4",
            row_pad=8, big_endian=False):
    """Points after an `intensity` float, 4 padding bytes per point and
    `row_pad` bytes per row."""
    points = np.asarray(points)
    count, size = len(points), np.dtype(code).itemsize
    width, step = count // height, 4 + 3 * size + 4
    packed = np.zeros((count, step), np.uint8)
    packed[:, 4:4 + 3 * size] = np.ascontiguousarray(
      points.astype(code)).view(np.uint8).reshape(count, 3 * size)
    rows = np.zeros((height, width * step + row_pad), np.uint8)
    rows[:, :width * step] = packed.reshape(height, width * step)
    field = self.types["sensor_msgs/msg/PointField"]
    datatype = {4: 7, 8: 8}[size]
    fields = [field(name="intensity", offset=0, datatype=7, count=1)] + [
      field(name=axis, offset=4 + i * size, datatype=datatype, count=1)
      for i, axis in enumerate("xyz")]
    self.write(topic, CLOUD, time_ns, self.types[CLOUD](
      header=self.header(time_ns, frame), height=height, width=width,
      fields=fields, is_bigendian=big_endian, point_step=step,
      row_step=rows.shape[1], data=rows.ravel(), is_dense=False))

  def image(self, topic, time_ns, frame, pixels, encoding, row_pad=6):
    pixels = np.ascontiguousarray(pixels)
    height, width = pixels.shape
    row = width * pixels.itemsize
    rows = np.zeros((height, row + row_pad), np.uint8)
    rows[:, :row] = pixels.view(np.uint8).reshape(height, row)
    self.write(topic, IMAGE, time_ns, self.types[IMAGE](
      header=self.header(time_ns, frame), height=height, width=width,
      encoding=encoding, is_bigendian=0, step=row + row_pad,
      data=rows.ravel()))

  def camera_info(self, topic, time_ns, frame, width, height, K, D=(),  # noqa: N803
                  model="plumb_bob"):
    names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
    values = (np.asarray(D, np.float64), np.asarray(K, np.float64).ravel(),
              np.eye(3).ravel(), np.zeros(12))
    roi = self.types["sensor_msgs/msg/RegionOfInterest"](
      x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    self.write(topic, INFO, time_ns, self.types[INFO](
      header=self.header(time_ns, frame), height=height, width=width,
      distortion_model=model, binning_x=0, binning_y=0, roi=roi,
      **dict(zip(names, values, strict=True))))

  def tf(self, time_ns, parent, child, pose, static=False):
    """One transform: `pose` is the `(4, 4)` parent_T_child."""
    types = self.types
    x, y, z = pose[:3, 3]
    qx, qy, qz, qw = Rotation.from_matrix(pose[:3, :3]).as_quat()
    stamped = types["geometry_msgs/msg/TransformStamped"](
      header=self.header(time_ns, parent), child_frame_id=child,
      transform=types["geometry_msgs/msg/Transform"](
        translation=types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
        rotation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz,
                                                       w=qw)))
    self.write("/tf_static" if static else "/tf", TF, time_ns,
               types[TF](transforms=[stamped]))

  def close(self):
    self.writer.close()
