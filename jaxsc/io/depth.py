"""Depth images and masks: 16-bit PNG in millimetres, NPY, mask images.

A depth image holds z-depth per pixel (CONVENTIONS.md), 0 = no
measurement. A 16-bit PNG holds integer millimetres (the format of Kinect,
RealSense and most datasets); an NPY holds float depth in the caller's
units, or uint16 millimetres. A `depth_scale` (depth units per metre: 1000
for millimetres, 5000 for TUM RGB-D, 4000 for a RealSense L515)
overrides both. An NPY of shape `(h, w)` is a depth image, one of shape
`(n, 3)` a point cloud (`capture.py`). A mask is an image of the depth
image's size whose non-zero pixels belong to the object; in a capture
folder `<stem>_mask.png` is the mask of `<stem>.png`. 8-bit colour images
(`COLOUR_MODES`) are recognised as such, so that a folder of RGB-D pairs
skips them (`is_colour_image`).
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from jaxsc.io.errors import InputError

MILLIMETRES_PER_METRE = 1000.0
IMAGE_SUFFIXES = (".png",)
MASK_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".npy")

COLOUR_SUFFIXES = (".png", ".jpg", ".jpeg")
MASK_SUFFIX = "_mask"

# PIL modes of single-channel 16-bit (or wider integer) images.
_DEEP_MODES = ("I;16", "I;16L", "I;16B", "I;16N", "I")
# PIL modes of colour images, which cannot hold depth.
COLOUR_MODES = ("RGB", "RGBA", "RGBX", "RGBa", "P", "PA", "CMYK", "YCbCr",
                "LAB", "HSV")
# More pixels than any depth sensor (8192 x 8192): a small file declaring
# more is refused before decoding allocates it (PIL only refuses 2**27.4).
MAX_PIXELS = 1 << 26


def _open_image(path: pathlib.Path):
  from PIL import Image, UnidentifiedImageError

  if not path.is_file():
    raise InputError(path, "no such file")
  try:
    image = Image.open(path)
    pixels = image.width * image.height
    if pixels <= MAX_PIXELS:
      image.load()
  except (UnidentifiedImageError, OSError, SyntaxError, ValueError,
          Image.DecompressionBombError) as err:
    raise InputError(path, f"corrupt or unreadable image ({err})") from None
  if pixels > MAX_PIXELS:
    raise InputError(path, f"the image claims {image.width}x{image.height} "
                     f"pixels, more than {MAX_PIXELS}")
  return image


def check_depth_scale(depth_scale: float | None) -> float | None:
  """`depth_scale` (depth units per metre) checked, or None.

  Raises:
    ValueError: unless it is a finite number >= 1 (a value below 1 is
      usually RealSense's `depth_scale`, metres per unit: its inverse).
  """
  if depth_scale is None:
    return None
  try:
    scale = float(depth_scale)
  except (TypeError, ValueError):
    raise ValueError(f"depth_scale must be a number of depth units per "
                     f"metre, got {depth_scale!r}") from None
  if not (np.isfinite(scale) and scale >= 1.0):
    hint = (f" (metres per unit, as RealSense's get_depth_scale() gives, "
            f"is its inverse: {1 / scale:.6g})" if 0 < scale < 1 else "")
    raise ValueError(f"depth_scale is depth units per metre, e.g. 1000 for "
                     f"millimetres or 5000 for TUM; got {depth_scale!r}"
                     f"{hint}")
  return scale


def is_colour_image(path: str | os.PathLike) -> bool:
  """Whether a file is a colour (8-bit RGB, RGBA, palette) image.

  Only the header is read. A missing, corrupt or non-image file is no
  colour image (it fails later, when read as what it claims to be).
  """
  from PIL import Image, UnidentifiedImageError

  path = pathlib.Path(path)
  if path.suffix.lower() not in COLOUR_SUFFIXES or not path.is_file():
    return False
  try:
    with Image.open(path) as image:
      return image.mode in COLOUR_MODES
  except (UnidentifiedImageError, OSError, SyntaxError, ValueError,
          Image.DecompressionBombError):
    return False


def mask_beside(path: str | os.PathLike) -> pathlib.Path | None:
  """`<stem>_mask.png` (or another mask suffix) beside a depth image, or
  None if there is none."""
  path = pathlib.Path(path)
  for suffix in MASK_SUFFIXES:
    candidate = path.with_name(path.stem + MASK_SUFFIX + suffix)
    if candidate != path and candidate.is_file():
      return candidate
  return None


def is_mask_name(path: str | os.PathLike) -> bool:
  """Whether a file is named as the mask of another (`<stem>_mask.*`)."""
  return pathlib.Path(path).stem.endswith(MASK_SUFFIX)


def read_depth_png(path: str | os.PathLike,
                   depth_scale: float | None = None) -> np.ndarray:
  """A 16-bit PNG of depth units (millimetres by default) as metres.

  Args:
    path: the PNG file.
    depth_scale: depth units per metre; None for millimetres (1000).

  Returns:
    `(h, w)` float32 z-depth in metres, 0 = no measurement.

  Raises:
    InputError: if the file is missing or corrupt, or not a 16-bit
      single-channel image.
  """
  path = pathlib.Path(path)
  image = _open_image(path)
  if image.mode in COLOUR_MODES:
    raise InputError(path, f"a colour image (PIL mode {image.mode!r}), not "
                     f"depth: a depth PNG is 16-bit single-channel")
  if image.mode not in _DEEP_MODES:
    raise InputError(path, f"a depth PNG must be 16-bit single-channel "
                     f"millimetres, got PIL mode {image.mode!r} (8-bit or "
                     f"colour images cannot hold depth)")
  depth = np.asarray(image).astype(np.float64)
  if depth.ndim != 2:
    raise InputError(path, f"a depth image must be 2-D, got shape "
                     f"{depth.shape}")
  if depth.min() < 0 or depth.max() > np.iinfo(np.uint16).max:
    raise InputError(path, "depth values outside the 16-bit range")
  scale = check_depth_scale(depth_scale) or MILLIMETRES_PER_METRE
  return (depth / scale).astype(np.float32)


def depth_from_array(array: np.ndarray, unit_scale: float, source,
                     depth_scale: float | None = None) -> np.ndarray:
  """A depth array as metres: floats in the caller's units, uint16 in mm.

  Args:
    array: `(h, w)` depth.
    unit_scale: metres per unit of float depth (1 for metres).
    source: the input's name for errors.
    depth_scale: depth units per metre of any numeric array, overriding
      both rules; None to keep them.

  Returns:
    `(h, w)` float32 metres; non-finite or negative values become 0 (no
    measurement).
  """
  array = np.asarray(array)
  if array.ndim != 2:
    raise InputError(source, f"a depth image must be (h, w), got shape "
                     f"{array.shape}")
  if depth_scale is not None and array.dtype.kind in "fiu":
    depth = array.astype(np.float64) / check_depth_scale(depth_scale)
  elif array.dtype == np.uint16:
    depth = array / MILLIMETRES_PER_METRE
  elif array.dtype.kind == "f":
    depth = array.astype(np.float64) * unit_scale
  else:
    raise InputError(source, f"depth arrays must be float (in the --units) "
                     f"or uint16 millimetres, got dtype {array.dtype}")
  depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
  return depth.astype(np.float32)


def read_mask(path: str | os.PathLike, shape: tuple[int, int]) -> np.ndarray:
  """A mask image (or NPY) as booleans, checked against the depth's size.

  Args:
    path: image or `.npy` file; non-zero pixels are the object.
    shape: `(h, w)` of the depth image.

  Returns:
    `(h, w)` bool.

  Raises:
    InputError: if the file is missing or corrupt or its size differs.
  """
  path = pathlib.Path(path)
  if path.suffix.lower() not in MASK_SUFFIXES:
    raise InputError(path, f"unknown mask format {path.suffix!r}; expected "
                     f"one of {MASK_SUFFIXES}")
  if path.suffix.lower() == ".npy":
    from jaxsc.io import clouds

    mask = clouds.read_array(path)[0]
  else:
    image = _open_image(path)
    mask = np.asarray(image.convert("L") if image.mode in ("RGB", "RGBA", "P")
                      else image)
  if mask.ndim != 2 or mask.dtype.kind not in "biuf":
    raise InputError(path, f"a mask must be a single-channel image, got "
                     f"shape {mask.shape} of {mask.dtype}")
  if mask.shape != tuple(shape):
    raise InputError(path, f"mask is {mask.shape[1]}x{mask.shape[0]} but the "
                     f"depth image is {shape[1]}x{shape[0]} (width x height)")
  return mask != 0
