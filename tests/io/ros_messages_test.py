"""Tests of jaxsc.io.ros_messages on message-like objects: no ROS library
needed (tests/io/rosbag_test.py reads real bags)."""

from types import SimpleNamespace

import numpy as np
import pytest

from jaxsc.io import ros_messages
from jaxsc.io.errors import InputError


def _field(name, offset, datatype=7):
  return SimpleNamespace(name=name, offset=offset, datatype=datatype,
                         count=1)


def _cloud(points, *, dtype="<f4", datatype=7, step=16, row_pad=0,
           height=1, **overrides):
  """A PointCloud2 with x y z at offsets 0, size, 2 size and padding."""
  points = np.asarray(points)
  size = np.dtype(dtype).itemsize
  width = len(points) // height
  packed = np.zeros((len(points), step), np.uint8)
  packed[:, :3 * size] = points.astype(dtype).view(np.uint8).reshape(
    len(points), -1)
  rows = np.zeros((height, width * step + row_pad), np.uint8)
  rows[:, :width * step] = packed.reshape(height, -1)
  message = dict(fields=[_field(a, i * size, datatype)
                         for i, a in enumerate("xyz")],
                 point_step=step, row_step=rows.shape[1], width=width,
                 height=height, is_bigendian=False, data=rows.ravel())
  message.update(overrides)
  return SimpleNamespace(**message)


def test_cloud_layouts():
  points = np.arange(24, dtype=np.float64).reshape(8, 3) / 10
  for kwargs in ({}, dict(step=32, row_pad=5, height=2),
                 dict(dtype="<f8", datatype=8, step=24),
                 dict(dtype="<i2", datatype=3, step=6)):
    source = np.rint(points * 10) if "i2" in kwargs.get("dtype", "") else (
      points)
    got = ros_messages.cloud_points(_cloud(source, **kwargs), "m")
    np.testing.assert_allclose(got, source, atol=1e-6)
  with_nan = points.copy()
  with_nan[2, 1] = np.nan
  with_nan[5] = np.inf
  got = ros_messages.cloud_points(_cloud(with_nan), "m")
  np.testing.assert_allclose(got, np.delete(points, [2, 5], axis=0),
                             atol=1e-6)


def test_cloud_errors():
  points = np.zeros((4, 3))
  cases = [
    (dict(is_bigendian=True), "big-endian"),
    (dict(fields=[_field("x", 0), _field("y", 4)]), r"no z field"),
    (dict(fields=[_field("x", 0), _field("y", 4), _field("z", 14)]),
     "beyond point_step 16"),
    (dict(fields=[_field("x", 0, 9), _field("y", 4), _field("z", 8)]),
     "datatype 9"),
    (dict(data=np.zeros(40, np.uint8)), "truncated: 40 bytes"),
    (dict(row_step=8), "truncated"),
  ]
  for overrides, problem in cases:
    with pytest.raises(InputError, match=problem) as err:
      ros_messages.cloud_points(_cloud(points, **overrides), "bag:/pts/0")
    assert err.value.source == "bag:/pts/0"


def _image(pixels, encoding, row_pad=2, **overrides):
  pixels = np.ascontiguousarray(pixels)
  height, width = pixels.shape
  rows = np.zeros((height, width * pixels.itemsize + row_pad), np.uint8)
  rows[:, :width * pixels.itemsize] = pixels.view(np.uint8).reshape(
    height, -1)
  message = dict(encoding=encoding, is_bigendian=0, width=width,
                 height=height, step=rows.shape[1], data=rows.ravel())
  message.update(overrides)
  return SimpleNamespace(**message)


def test_depth_images():
  mm = np.array([[0, 500, 1000], [1500, 2000, 65535]], np.uint16)
  np.testing.assert_allclose(
    ros_messages.depth_image(_image(mm, "16UC1"), "d"), mm / 1000, rtol=1e-6)
  np.testing.assert_allclose(
    ros_messages.depth_image(_image(mm, "mono16"), "d", depth_scale=5000),
    mm / 5000, rtol=1e-6)
  metres = np.array([[np.nan, 0.5], [np.inf, 1.25]], np.float32)
  np.testing.assert_array_equal(
    ros_messages.depth_image(_image(metres, "32FC1"), "d"),
    [[0, 0.5], [0, 1.25]])
  for message, problem in (
      (_image(mm, "rgb8"), "encoding 'rgb8' is no depth image"),
      (_image(mm, "16UC1", is_bigendian=1), "big-endian"),
      (_image(mm, "16UC1", step=4), "truncated"),
      (_image(mm, "16UC1", data=np.zeros(9, np.uint8)), "truncated")):
    with pytest.raises(InputError, match=problem):
      ros_messages.depth_image(message, "d")
