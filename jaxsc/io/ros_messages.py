"""ROS sensor messages as arrays: `sensor_msgs/PointCloud2` and depth
`sensor_msgs/Image`.

The messages are the deserialised objects of any reader (the `rosbags`
package's, as `io.rosbag` uses, or rclpy's): only their documented fields
are read, so this module imports no ROS library. Only little-endian data
is read (every x86 and ARM robot computer writes it); a big-endian message
is refused rather than misread.
"""

from __future__ import annotations

import numpy as np

from jaxsc.io import depth
from jaxsc.io.errors import InputError

# PointField datatypes (sensor_msgs/PointField constants) as numpy codes.
_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4",
                7: "f4", 8: "f8"}
_DEPTH_ENCODINGS = {"16uc1": "<u2", "mono16": "<u2", "32fc1": "<f4"}


def cloud_points(message, source: str) -> np.ndarray:
  """A `sensor_msgs/PointCloud2`'s finite points.

  Args:
    message: the deserialised message (`fields`, `point_step`,
      `row_step`, `width`, `height`, `is_bigendian`, `data`).
    source: the message's name for errors.

  Returns:
    `(n, 3)` float64 x, y, z of the points whose coordinates are all
    finite, in the message's unit (metres).
  """
  if message.is_bigendian:
    raise InputError(source, "the PointCloud2 is big-endian "
                     "(is_bigendian); only little-endian clouds are read")
  fields = {f.name: f for f in message.fields}
  missing = [axis for axis in "xyz" if axis not in fields]
  if missing:
    raise InputError(source, f"the PointCloud2 has no {', '.join(missing)} "
                     f"field(s); its fields: {', '.join(fields) or 'none'}")
  step, width, height = message.point_step, message.width, message.height
  formats = []
  for axis in "xyz":
    code = _FIELD_TYPES.get(fields[axis].datatype)
    if code is None:
      raise InputError(source, f"PointCloud2 field {axis} has datatype "
                       f"{fields[axis].datatype}, not a PointField number")
    if fields[axis].offset + int(code[1]) > step:
      raise InputError(source, f"PointCloud2 field {axis} (offset "
                       f"{fields[axis].offset}) lies beyond point_step "
                       f"{step}")
    formats.append("<" + code)
  data = np.asarray(message.data, np.uint8)
  if message.row_step < width * step or data.size < height * (
      message.row_step):
    raise InputError(source, f"the PointCloud2 is truncated: {data.size} "
                     f"bytes for {height} rows of {message.row_step} bytes "
                     f"({width} points of {step} bytes each)")
  rows = data[:height * message.row_step].reshape(height, message.row_step)
  row_type = np.dtype({"names": list("xyz"), "formats": formats,
                       "offsets": [fields[a].offset for a in "xyz"],
                       "itemsize": step})
  table = np.ascontiguousarray(rows[:, :width * step]).view(row_type)
  points = np.stack([table[a].ravel() for a in "xyz"], axis=1).astype(
    np.float64)
  return points[np.isfinite(points).all(axis=1)]


def depth_image(message, source: str, depth_scale: float | None = None
                ) -> np.ndarray:
  """A depth `sensor_msgs/Image` as metres.

  Args:
    message: the deserialised message (`encoding`, `is_bigendian`,
      `width`, `height`, `step`, `data`).
    source: the message's name for errors.
    depth_scale: depth units per metre; None: 16UC1 millimetres, 32FC1
      metres.

  Returns:
    `(h, w)` float32 z-depth in metres, 0 = no measurement (NaN too).
  """
  encoding = message.encoding.lower()
  if encoding not in _DEPTH_ENCODINGS:
    raise InputError(source, f"image encoding {message.encoding!r} is no "
                     f"depth image; expected 16UC1 (millimetres) or 32FC1 "
                     f"(metres)")
  if message.is_bigendian:
    raise InputError(source, "the depth image is big-endian "
                     "(is_bigendian); only little-endian images are read")
  dtype = np.dtype(_DEPTH_ENCODINGS[encoding])
  width, height, step = message.width, message.height, message.step
  data = np.asarray(message.data, np.uint8)
  if step < width * dtype.itemsize or data.size < height * step:
    raise InputError(source, f"the depth image is truncated: {data.size} "
                     f"bytes for {height} rows of {step} bytes ({width} "
                     f"pixels of {dtype.itemsize} bytes each)")
  rows = data[:height * step].reshape(height, step)[:, :width * dtype.itemsize]
  pixels = np.ascontiguousarray(rows).view(dtype).astype(dtype.newbyteorder(
    "="))
  return depth.depth_from_array(pixels, 1.0, source, depth_scale)
