"""Strategies and checks of the fuzzed image, camera, capture and model
readers; see `fuzz_strategies` (which must be loaded first, under that
name: `readers_fuzz_test.py` loads both by path).
"""

import io
import json
import pathlib
import random
import struct
import tempfile
import zlib

import fuzz_strategies as fs
import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jaxsc.io import camera, capture, depth

# ---------------------------------------------------------------- images


def png_chunk(kind: bytes, data: bytes) -> bytes:
  return (struct.pack(">I", len(data)) + kind + data
          + struct.pack(">I", zlib.crc32(kind + data)))


@st.composite
def crafted_png(draw):
  """A PNG with valid chunk CRCs around a drawn IHDR and IDAT: any size
  (up to 2**32 - 1 a side), bit depth and colour type."""
  size = st.one_of(st.integers(0, 6), st.sampled_from(
    [65535, 10**5, 2**31 - 1, 2**32 - 1]))
  ihdr = struct.pack(">IIBBBBB", draw(size), draw(size),
                     draw(st.sampled_from([1, 2, 4, 8, 16, 3])),
                     draw(st.sampled_from([0, 2, 3, 4, 6, 5])), 0, 0,
                     draw(st.sampled_from([0, 1])))
  raw = draw(st.binary(max_size=64))
  data = (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr)
          + png_chunk(b"IDAT", zlib.compress(raw) if draw(st.booleans())
                      else raw) + png_chunk(b"IEND", b""))
  return ".png", data, None, 33


_IMAGE_MODES = {"I;16": np.uint16, "L": np.uint8, "1": np.bool_,
                "RGB": np.uint8, "RGBA": np.uint8, "I": np.int32,
                "F": np.float32, "P": np.uint8}
_IMAGE_FORMATS = {".png": ("I;16", "L", "1", "RGB", "RGBA", "P"),
                  ".bmp": ("L", "1", "RGB", "P"),
                  ".tif": ("I;16", "L", "1", "RGB", "I", "F"),
                  ".jpg": ("L", "RGB")}


@st.composite
def valid_image(draw, suffixes=tuple(_IMAGE_FORMATS)):
  """A small image written by PIL; `expected` is its array."""
  from PIL import Image

  suffix = draw(st.sampled_from(suffixes))
  mode = draw(st.sampled_from(_IMAGE_FORMATS[suffix]))
  shape = (draw(st.integers(1, 5)), draw(st.integers(1, 5)))
  shape += (len(mode),) if mode in ("RGB", "RGBA") else ()
  dtype = _IMAGE_MODES[mode]
  array = draw(hnp.arrays(dtype, shape, elements=(
    st.floats(0, 10, width=32) if mode == "F" else st.integers(0, 9000)
    if mode == "I" else None)))
  image = Image.fromarray(array)
  if mode == "P":
    image = image.convert("P")
  buffer = io.BytesIO()
  image.save(buffer, format={".jpg": "JPEG", ".tif": "TIFF"}.get(
    suffix, suffix[1:].upper()))
  return suffix, buffer.getvalue(), array, 16


def depth_pngs():
  return fs.damaged(st.one_of(valid_image((".png",)), crafted_png()))


def check_depth_png(case):
  suffix, data, expected = case
  with tempfile.TemporaryDirectory() as tmp:
    path = fs.written(tmp, "depth.png", data)

    def valid(result):
      assert result.dtype == np.float32 and result.ndim == 2
      assert np.isfinite(result).all() and (result >= 0).all()

    result = fs.expect(path, lambda: depth.read_depth_png(path), valid)
  if expected is not None and expected.dtype == np.uint16:
    np.testing.assert_array_equal(result, (expected / 1000.0).astype(
      np.float32))


@st.composite
def masks(draw):
  """`(mask case, (h, w))`: images of every mask format, NPY arrays."""
  case = draw(fs.damaged(st.one_of(valid_image(), crafted_png(),
                                   fs.valid_npy(), fs.crafted_npy())))
  shape = draw(st.tuples(st.integers(1, 5), st.integers(1, 5)))
  return case, shape


def check_mask(case):
  (suffix, data, _), shape = case
  with tempfile.TemporaryDirectory() as tmp:
    path = fs.written(tmp, "mask" + suffix, data)

    def valid(result):
      assert result.dtype == np.bool_ and result.shape == shape

    fs.expect(path, lambda: depth.read_mask(path, shape), valid)


# ---------------------------------------------------------------- camera

_JSON_SCALARS = st.one_of(
  st.none(), st.booleans(), st.floats(), st.integers(),
  st.sampled_from([10**400, -(10**30), 1e308, "1e999", "nan", "500"]),
  st.text(max_size=4))
JSON_VALUES = st.recursive(
  _JSON_SCALARS, lambda inner: st.lists(inner, max_size=5)
  | st.dictionaries(st.text(max_size=3), inner, max_size=3), max_leaves=16)


def _rotation(draw):
  q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
  q = q / np.linalg.norm(q) if np.linalg.norm(q) > 1e-3 else np.eye(4)[0]
  w, x, y, z = q
  return np.array([
    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@st.composite
def camera_values(draw):
  """What a camera file or sidecar holds: near-valid intrinsics and poses
  (any field swapped for arbitrary JSON), or arbitrary JSON."""
  number = st.one_of(st.floats(-1e3, 1e3), st.integers(1, 2000))
  pose = np.eye(4)
  pose[:3, :3], pose[:3, 3] = _rotation(draw), draw(st.lists(
    st.floats(-5, 5), min_size=3, max_size=3))
  fields = {"fx": number, "fy": number, "cx": number, "cy": number,
            "width": st.integers(0, 8), "height": st.integers(0, 8),
            "K": st.just([[500.0, 0, 2], [0, 500.0, 2], [0, 0, 1]]),
            "camera_to_world": st.just(pose.tolist()),
            "mask": st.sampled_from(["mask.png", "none.png", ""])}
  value = {}
  for key in draw(st.lists(st.sampled_from(list(fields)), unique=True)):
    value[key] = draw(st.one_of(fields[key], JSON_VALUES)
                      if draw(st.booleans()) else fields[key])
  if draw(st.booleans()):
    value = {"intrinsics": value, **({"camera_to_world": value.pop(
      "camera_to_world")} if "camera_to_world" in value else {})}
  return draw(st.one_of(st.just(value), JSON_VALUES, st.just(
    pose.ravel().tolist()), st.just(pose[:3].ravel().tolist())))


@st.composite
def camera_files(draw):
  """`(suffix, bytes, None)`: JSON, text or NPY camera files, or damaged
  JSON text (truncated, deeply nested, numbers of 5000 digits)."""
  value = draw(camera_values())
  suffix = draw(st.sampled_from([".json", ".json", ".txt", ".npy"]))
  if suffix == ".json":
    text = json.dumps(value)
    trouble = draw(st.sampled_from(["", "truncate", "nest", "digits"]))
    if trouble == "truncate":
      text = text[:draw(st.integers(0, len(text)))]
    elif trouble == "nest":
      depth_ = draw(st.sampled_from([10, 1000, 100000]))
      text = "[" * depth_ + text + "]" * depth_
    elif trouble == "digits":
      text = text.replace("1", "1" * draw(st.sampled_from([400, 5000])), 1)
    return suffix, text.encode(), None
  if suffix == ".txt":
    words = draw(st.lists(st.one_of(st.sampled_from(
      ["500", "1e999", "nan", "-0", "x", ","]), st.floats().map(repr)),
      max_size=17))
    return suffix, " ".join(words).encode(), None
  if draw(st.booleans()):
    return draw(fs.crafted_npy())[:3]
  values = draw(st.lists(st.floats(), max_size=17))
  buffer = io.BytesIO()
  np.save(buffer, np.array(values), allow_pickle=False)
  return suffix, buffer.getvalue(), None


def _size(draw):
  return draw(st.integers(0, 8)), draw(st.integers(0, 8))


@st.composite
def intrinsics_files(draw):
  return draw(camera_files()), _size(draw)


def check_intrinsics(case):
  (suffix, data, _), (width, height) = case
  with tempfile.TemporaryDirectory() as tmp:
    path = fs.written(tmp, "k" + suffix, data)

    def valid(result):
      assert result.width == width and result.height == height
      assert result.fx > 0 and result.fy > 0

    fs.expect(path, lambda: camera.parse_intrinsics(str(path), width,
                                                     height), valid)


@st.composite
def camera_info_files(draw):
  """`((suffix, bytes, None), size)`: ROS / Open3D / RealSense layouts,
  fields swapped for any JSON, truncated, aliased or Python-tagged."""
  number = st.one_of(st.floats(-1e3, 1e3), st.integers(1, 2000))
  k = [500.0, 0, 2, 0, 500.0, 2, 0, 0, 1]
  fields = {
    "camera_matrix": st.just({"rows": 3, "cols": 3, "data": k}),
    "K": st.just(k), "k": st.just(k), "intrinsic_matrix": st.just(
      [500.0, 0, 0, 0, 500.0, 0, 2, 2, 1]), "fx": number, "fy": number,
    "ppx": number, "ppy": number, "width": st.integers(0, 8),
    "image_height": st.integers(0, 8),
    "distortion_model": st.sampled_from(
      ["plumb_bob", "rational_polynomial", "equidistant", "none",
       "distortion.inverse_brown_conrady"]),
    "D": st.lists(st.floats(-1, 1), max_size=15),
    "distortion_coefficients": st.builds(
      lambda d: {"rows": 1, "cols": len(d), "data": d},
      st.lists(st.floats(-1, 1), max_size=9))}
  value = {key: draw(st.one_of(fields[key], JSON_VALUES)
                     if draw(st.booleans()) else fields[key])
           for key in draw(st.lists(st.sampled_from(list(fields)),
                                    unique=True))}
  text = json.dumps(value)  # JSON is YAML
  trouble = draw(st.sampled_from(["", "", "truncate", "alias", "tag"]))
  if trouble == "truncate":
    text = text[:draw(st.integers(0, len(text)))]
  elif trouble == "alias":
    text = "a: &a [1, 2]\nb: [*a, *a]\n" + text
  elif trouble == "tag":
    text = "!!python/object/apply:os.getcwd []\n"
  suffix = draw(st.sampled_from([".yaml", ".yml", ".json"]))
  return (suffix, text.encode(), None), _size(draw)


def check_camera_info(case):
  (suffix, data, _), (width, height) = case
  with tempfile.TemporaryDirectory() as tmp:
    path = fs.written(tmp, "camera_info" + suffix, data)

    def valid(result):
      intrinsics, distortion = result
      assert (intrinsics.width, intrinsics.height) == (width, height)
      assert intrinsics.fx > 0 and intrinsics.fy > 0
      assert distortion is None or np.isfinite(
        distortion.coefficients).all()

    fs.expect(path, lambda: camera.parse_camera(str(path), width, height),
              valid)


def check_pose(case):
  suffix, data, _ = case
  with tempfile.TemporaryDirectory() as tmp:
    path = fs.written(tmp, "pose" + suffix, data)

    def valid(result):
      assert result.shape == (4, 4) and np.isfinite(result).all()

    fs.expect(path, lambda: camera.parse_pose(str(path)), valid)


@st.composite
def sidecars(draw):
  return ".json", json.dumps(draw(camera_values())).encode(), None


def check_sidecar(case):
  with tempfile.TemporaryDirectory() as tmp:
    side = fs.written(tmp, "view.json", case[1])
    fs.expect(side, lambda: camera.read_sidecar(side.with_suffix(".ply")),
              lambda result: isinstance(result, camera.Sidecar))


# ---------------------------------------------------------------- capture


@st.composite
def depth_arrays(draw):
  """A depth `.npy` or `.npz` (key "depth"), float or uint16, any size."""
  dtype = draw(st.sampled_from([np.float32, np.float64, np.uint16,
                                np.int32]))
  shape = (draw(st.integers(0, 6)), draw(st.integers(0, 6)))
  array = draw(hnp.arrays(dtype, shape))
  buffer = io.BytesIO()
  if draw(st.booleans()):
    np.save(buffer, array, allow_pickle=False)
    return ".npy", buffer.getvalue(), None, 128
  np.savez(buffer, depth=array)
  return ".npz", buffer.getvalue(), None, 30


@st.composite
def captures(draw):
  """An input file (any cloud or depth format, maybe damaged), a sidecar,
  a mask, and flags."""
  source = draw(st.one_of(fs.clouds_cases(), depth_pngs(),
                          fs.damaged(depth_arrays())))
  side = draw(st.one_of(st.none(), sidecars()))
  mask = draw(st.one_of(st.none(), masks().map(lambda m: m[0])))
  flags = draw(st.fixed_dictionaries({}, optional={
    "intrinsics": st.sampled_from([[500, 500, 2, 2], ["1", "x"], [0] * 9]),
    "camera_to_world": st.sampled_from([np.eye(4).ravel().tolist(),
                                        [1.0] * 16]),
    "gravity": st.sampled_from([[0, 1, 0], [0, 0, 0], [1, 2]]),
    "units": st.sampled_from(["m", "mm"])}))
  return source, side, mask, flags


def check_capture(case):
  (suffix, data, _), side, mask, flags = case
  with tempfile.TemporaryDirectory() as tmp:
    path = fs.written(tmp, "view" + suffix, data)
    if side is not None:
      fs.written(tmp, "view.json", side[1])
    if mask is not None:
      fs.written(tmp, "mask.png", mask[1])

    def valid(result):
      assert isinstance(result, capture.Capture)
      fs.is_cloud(result.points)

    fs.expect(path, lambda: capture.load_capture(path, **flags), valid)


# ---------------------------------------------------------------- models

_MODEL = {}


def model_arrays() -> dict[str, np.ndarray]:
  """The arrays of a tiny random-weight model file, built once."""
  if not _MODEL:
    import importlib.util
    import sys

    name = "completion_helpers"
    if name not in sys.modules:  # the conftest's module, if loaded
      spec = importlib.util.spec_from_file_location(
        name, pathlib.Path(__file__).parents[1] / f"{name}.py")
      sys.modules[name] = importlib.util.module_from_spec(spec)
      spec.loader.exec_module(sys.modules[name])
    helpers = sys.modules[name]
    state = random.getstate()  # hypothesis forbids strategies touching it
    with tempfile.TemporaryDirectory() as tmp:
      path = helpers.write_random_model(pathlib.Path(tmp) / "m.npz",
                                        helpers.tiny_config(3))
      with np.load(path, allow_pickle=False) as data:
        _MODEL.update({key: data[key] for key in data.files})
    random.setstate(state)
  return _MODEL


@st.composite
def model_files(draw):
  """`(npz bytes, sidecar name, its bytes or None)`: a tiny model with
  arrays dropped, added, retyped, reshaped or NaN, its config or format
  key replaced, the archive damaged, and a sidecar (`model.json`, or a
  run's `config.json`) of arbitrary values."""
  arrays = dict(model_arrays())
  names = sorted(k for k in arrays if not k.startswith("__"))
  for edit in draw(st.lists(st.sampled_from(
      ["drop", "extra", "dtype", "shape", "nan", "config", "format"]),
      max_size=2)):
    name = draw(st.sampled_from(names))
    if edit == "drop":
      arrays.pop(name, None)
    elif edit == "extra":
      arrays["extra/kernel"] = np.zeros(2)
    elif edit == "dtype" and name in arrays:
      arrays[name] = arrays[name].astype(draw(fs.ARRAY_DTYPES))
    elif edit == "shape" and name in arrays:
      arrays[name] = np.zeros(draw(st.sampled_from([(), (1,), (3, 2)])))
    elif edit == "nan" and name in arrays:
      arrays[name] = np.full_like(arrays[name], np.nan)
    elif edit == "config":
      config = json.loads(model_arrays()["__jaxsc_config__"].item())
      if draw(st.booleans()):
        config[draw(st.sampled_from(list(config)))] = draw(JSON_VALUES)
        value = np.array(json.dumps(config))
      else:
        value = draw(st.sampled_from([np.array(5.0), np.array(["a", "b"]),
                                      np.array("{"), np.array("[]")]))
      arrays["__jaxsc_config__"] = value
    elif edit == "format":
      arrays["__jaxsc_format__"] = draw(st.sampled_from(
        [np.array("other"), np.array(3), np.array(["jaxsc-params-1"] * 2)]))
  buffer = io.BytesIO()
  (np.savez_compressed if draw(st.booleans()) else np.savez)(buffer,
                                                             **arrays)
  data = buffer.getvalue()
  if draw(st.integers(0, 2)) == 0:  # most cases reach the config and sidecar
    data = draw(fs.damaged(st.just((".npz", data, None, 0))))[1]
  pair = st.fixed_dictionaries({}, optional={
    key: st.one_of(st.floats(0, 1), _JSON_SCALARS)
    for key in ("threshold", "uncertain_threshold")})
  values = {"num_points": st.integers(0, 300), "num_samples": st.integers(
    0, 30), "gradient_of": st.sampled_from(["logit", "prob", "x"]),
    "threshold": st.floats(0, 1), "uncertain_threshold": st.floats(0, 1),
    "operating_points": st.dictionaries(st.sampled_from(
      ["safe", "iou", "x"]), st.one_of(pair, JSON_VALUES), max_size=2)}
  metadata = draw(st.one_of(st.none(), JSON_VALUES, st.fixed_dictionaries(
    {}, optional={key: st.one_of(value, _JSON_SCALARS)
                  for key, value in values.items()})))
  name = draw(st.sampled_from(["model.json", "config.json"]))
  if name == "config.json":  # a training run's config beside the file
    metadata = {"data": {"num_points": draw(_JSON_SCALARS)}}
  text = json.dumps(metadata)
  if draw(st.integers(0, 4)) == 0:
    text = draw(st.sampled_from(["[" * 100000, text[:len(text) // 2],
                                 "1" * 5000]))
  return data, name, None if metadata is None else text.encode()


def check_model(case):
  from jaxsc.completion import model as model_lib

  data, name, metadata = case
  with tempfile.TemporaryDirectory() as tmp:
    path = fs.written(tmp, "model.npz", data)
    if metadata is not None:
      fs.written(tmp, name, metadata)

    def load():
      model = model_lib.load_model(path)
      return model, model.settings()

    fs.expect([path, path.with_name(name)], load,
              lambda result: isinstance(result[0], model_lib.Model))


READERS = {
  "depth_png": (depth_pngs, check_depth_png),
  "mask": (masks, check_mask),
  "intrinsics": (intrinsics_files, check_intrinsics),
  "camera_info": (camera_info_files, check_camera_info),
  "pose": (camera_files, check_pose),
  "sidecar": (sidecars, check_sidecar),
  "capture": (captures, check_capture),
  "model": (model_files, check_model),
}
