"""Tests of jaxsc.io.depth: 16-bit PNG depth, depth arrays and masks."""

import numpy as np
import pytest
from PIL import Image

from jaxsc.io import depth
from jaxsc.io.errors import InputError


def test_png_millimetres_become_metres(tmp_path):
  mm = np.array([[0, 1, 1000], [65535, 250, 0]], np.uint16)
  Image.fromarray(mm).save(tmp_path / "d.png")
  out = depth.read_depth_png(tmp_path / "d.png")
  assert out.dtype == np.float32
  np.testing.assert_allclose(out, mm / 1000.0, rtol=1e-6)


@pytest.mark.parametrize("mode", ["L", "RGB"])
def test_8_bit_png_is_refused(tmp_path, mode):
  Image.new(mode, (4, 3)).save(tmp_path / "d.png")
  with pytest.raises(InputError, match="16-bit"):
    depth.read_depth_png(tmp_path / "d.png")


def test_corrupt_and_missing_png(tmp_path):
  (tmp_path / "d.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
  with pytest.raises(InputError, match="corrupt or unreadable image"):
    depth.read_depth_png(tmp_path / "d.png")
  with pytest.raises(InputError, match="no such file"):
    depth.read_depth_png(tmp_path / "none.png")


def test_depth_arrays_by_dtype():
  floats = np.array([[0.5, np.nan], [-1.0, np.inf]], np.float32)
  np.testing.assert_allclose(depth.depth_from_array(floats, 1.0, "d"),
                             [[0.5, 0.0], [0.0, 0.0]])
  np.testing.assert_allclose(depth.depth_from_array(floats * 1000, 1e-3, "d"),
                             [[0.5, 0.0], [0.0, 0.0]], rtol=1e-6)
  mm = np.array([[500, 0]], np.uint16)
  np.testing.assert_allclose(depth.depth_from_array(mm, 1.0, "d"),
                             [[0.5, 0.0]])
  with pytest.raises(InputError, match="dtype int64"):
    depth.depth_from_array(np.zeros((2, 2), np.int64), 1.0, "d")
  with pytest.raises(InputError, match=r"must be \(h, w\)"):
    depth.depth_from_array(np.zeros((2, 2, 2)), 1.0, "d")


def test_masks_from_images_and_arrays(tmp_path):
  mask = np.zeros((3, 4), np.uint8)
  mask[1, 2] = 255
  Image.fromarray(mask).save(tmp_path / "m.png")
  Image.fromarray(np.stack([mask] * 3, -1)).save(tmp_path / "rgb.png")
  np.save(tmp_path / "m.npy", mask > 0)
  for name in ("m.png", "rgb.png", "m.npy"):
    np.testing.assert_array_equal(depth.read_mask(tmp_path / name, (3, 4)),
                                  mask > 0)


def test_mask_of_the_wrong_size(tmp_path):
  Image.fromarray(np.zeros((3, 4), np.uint8)).save(tmp_path / "m.png")
  with pytest.raises(InputError, match="mask is 4x3 but the depth image is "
                     "640x480") as err:
    depth.read_mask(tmp_path / "m.png", (480, 640))
  assert str(err.value).startswith(str(tmp_path / "m.png"))
