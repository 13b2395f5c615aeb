"""Fuzzed readers: any file gives a result or one InputError line naming it.

The strategies and checks live in `fuzz_strategies.py` (clouds, LZF) and
`fuzz_inputs.py` (depth images, masks, camera files, sidecars, captures,
model files), imported here by path. Each `@example` and each plain test
below is an input that once crashed a reader (a numpy, zipfile, json or
PIL traceback, a MemoryError, a multi-gigabyte allocation or a recursion)
and is kept as a regression. `benchmarks/fuzz_readers.py` runs the same
`READERS` with many more examples.
"""

import importlib.util
import io
import json
import pathlib
import struct
import sys
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings

from jaxsc.io import camera, clouds, pcd
from jaxsc.io.errors import InputError


def _load(name: str):
  """A sibling module by path, registered under its plain name."""
  if name not in sys.modules:
    spec = importlib.util.spec_from_file_location(
      name, pathlib.Path(__file__).with_name(f"{name}.py"))
    sys.modules[name] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sys.modules[name])
  return sys.modules[name]


fs = _load("fuzz_strategies")  # first: fuzz_inputs imports it by name
fi = _load("fuzz_inputs")
READERS = {**fs.READERS, **fi.READERS}

# Reproducible in CI: the same examples every run, no example database.
settings.register_profile(
  "jaxsc-fuzz", deadline=None, derandomize=True, database=None,
  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                         HealthCheck.large_base_example,
                         HealthCheck.filter_too_much])
PROFILE = settings.get_profile("jaxsc-fuzz")


def fuzz(max_examples: int):
  return settings(PROFILE, max_examples=max_examples)


def _npy(descr, shape, body=b""):
  return (".npy", fs.npy_header(descr, shape) + body, None)


def _npz(members, compression=zipfile.ZIP_STORED):
  return (".npz", fs.zipped(members, compression), None)


_XYZ = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
_POINTS3 = "property float x\nproperty float y\nproperty float z\n"


@fuzz(60)
@example((".ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty\n"
          b"end_header\n", None))  # IndexError
@example((".ply", ("ply\nformat binary_little_endian 1.0\nelement vertex 1\n"
                   "property float x\n" + _POINTS3 + "end_header\n").encode()
          + bytes(16), None))  # numpy: field 'x' occurs more than once
@example((".ply", (f"ply\nformat binary_little_endian 1.0\nelement vertex "
                   f"{10**12}\n{_POINTS3}end_header\n").encode(), None))
@example((".ply", (f"ply\nformat ascii 1.0\nelement vertex {10**12}\n"
                   f"{_POINTS3}end_header\n1 2 3\n").encode(), None))
@given(READERS["ply"][0]())
def test_ply(case):
  fs.check_cloud(case)


@fuzz(60)
@example((".pcd", f"{_XYZ}COUNT 0 1 1\nPOINTS 1\nDATA binary\n".encode(),
          None))  # ZeroDivisionError
@example((".pcd", f"{_XYZ}COUNT {2**32} 1 1\nPOINTS 1\nDATA ascii\n1 2 3\n"
          .encode(), None))  # numpy: dimension does not fit into a C int
@example((".pcd", b"FIELDS x y z\nSIZE 1 4 4\nTYPE F F F\nPOINTS 1\n"
          b"DATA ascii\n1 2 3\n", None))  # numpy: data type '<f1'
@example((".pcd", f"{_XYZ}WIDTH 0\nHEIGHT 1\nDATA binary_compressed\n"
          .encode() + bytes(8), None))  # numpy: cannot reshape size 0
@example((".pcd", f"{_XYZ}POINTS 357913941\nDATA binary_compressed\n"
          .encode() + struct.pack("<II", 2, 357913941 * 12) + b"\x00\x00",
          None))  # allocated 4 GiB for 2 compressed bytes
@example((".pcd", f"{_XYZ}POINTS {10**12}\nDATA binary\n".encode(), None))
@example((".pcd", f"{_XYZ}POINTS {10**12}\nDATA ascii\n1 2 3\n".encode(),
          None))
@given(READERS["pcd"][0]())
def test_pcd(case):
  fs.check_cloud(case)


@fuzz(40)
@given(READERS["xyz"][0]())
def test_xyz(case):
  fs.check_cloud(case)


@fuzz(60)
@example(_npy("<f8", (10**12, 3)))  # MemoryError: 21.8 TiB
@example(_npy("|V12", (4, 2**31, 4)))  # MemoryError: 384 GiB
@example((".npy", b"\x93NUMPY\x01\x00\x10\x00{'descr': [('x',    \n",
          None))  # tokenize.TokenError from numpy's header parser
@example((".npy", b"\x93NUMPY\x03\x00" + struct.pack("<I", 0x95F1A064)
          + b"{'descr': '<i1', ", None))  # read 2.5 GB of header
@given(READERS["npy"][0]())
def test_npy(case):
  fs.check_cloud(case)


@fuzz(60)
@example(_npz([("points.npy", fs.npy_header("|u1", (10**12,)))],
              zipfile.ZIP_DEFLATED))  # MemoryError: 931 GiB
@example((".npz", fs.zipped([("a.npy", b"x")], zipfile.ZIP_DEFLATED)
          .replace(b"K\x04\x00", b"\x00\x00\x00"), None))  # zlib.error
@example((".npz", fs.zipped([("a.npy", b"x")], zipfile.ZIP_BZIP2)
          .replace(b"\x0c\x00", b"\x63\x00"), None))  # NotImplementedError
@given(READERS["npz"][0]())
def test_npz(case):
  fs.check_cloud(case)


@fuzz(30)
@given(READERS["write_cloud"][0]())
def test_write_cloud_round_trips(case):
  fs.check_round_trip(case)


@fuzz(60)
@example((b"\x00\x00", 2**32 - 1, None))  # allocated 4 GiB
@given(READERS["lzf"][0]())
def test_lzf(case):
  fs.check_lzf(case)


_HUGE_PNG = (b"\x89PNG\r\n\x1a\n" + fi.png_chunk(
  b"IHDR", struct.pack(">IIBBBBB", 65535, 100000, 16, 0, 0, 0, 0))
  + fi.png_chunk(b"IEND", b""))


@fuzz(40)
@example((".png", _HUGE_PNG, None))  # PIL DecompressionBombError
@given(READERS["depth_png"][0]())
def test_depth_png(case):
  fi.check_depth_png(case)


def _saved(array) -> bytes:
  buffer = io.BytesIO()
  np.save(buffer, array, allow_pickle=False)
  return buffer.getvalue()


@fuzz(40)
@example(((".png", _HUGE_PNG, None), (2, 2)))
@example(((".npy", _saved(np.zeros((2, 2), "i4,i4")), None), (2, 2)))
@example(((".npy", _saved(np.zeros((2, 2), "U2")), None), (2, 2)))
@example(((".npy", fs.npy_header("<i8", (10**12,)), None), (4, 5)))
@given(READERS["mask"][0]())
def test_mask(case):  # above: TypeError (void != 0), a str "mask", 7 TiB
  fi.check_mask(case)


def _json(text: str):
  return (".json", text.encode(), None)


_K = '"fx": 1, "fy": 1, "cx": 0, "cy": 0'


@fuzz(40)
@example((_json("{" + _K + ', "width": 1e999, "height": 1}'), (4, 4)))
@example((_json('{"fx": 1' + "0" * 400 + ', "fy": 1, "cx": 0, "cy": 0}'),
          (4, 4)))  # OverflowError: int too large to convert to float
@example((_json('{"fx": 1' + "0" * 5000 + "}"), (4, 4)))  # int digit limit
@example((_json("[" * 100000 + "]" * 100000), (4, 4)))  # RecursionError
@example((_json("[[1], [[2]]]"), (4, 4)))  # numpy: inhomogeneous shape
@example((_json('{"K": [[1, 0, 0], [0, 1, 0], [0, 0]]}'), (4, 4)))
@example((_json("{" + _K + "}"), (0, 2)))  # ValueError: Intrinsics 0x2
@given(READERS["intrinsics"][0]())
def test_intrinsics(case):
  fi.check_intrinsics(case)


def _yaml(text: str):
  return ((".yaml", text.encode(), None), (4, 4))


@fuzz(30)
@example(_yaml("k: [" + "[" * 100000 + "]" * 100000 + "]"))  # deep nesting
@example(_yaml("k: 1" + "0" * 5000))  # int digit limit
@example(_yaml("a: &a [1]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
               "k: [*b, *b, *b, *b, *b, *b, *b, *b, *b]\n"))  # alias bomb
@example(_yaml("K: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n---\nK: [2]\n"))
@example(((".yml", b"k: [\xff\xfe]", None), (4, 4)))  # not UTF-8
@given(READERS["camera_info"][0]())
def test_camera_info(case):
  fi.check_camera_info(case)


@fuzz(40)
@example(_json("1" + "0" * 400))
@example(_json("[" * 100000 + "]" * 100000))
@given(READERS["pose"][0]())
def test_pose(case):
  fi.check_pose(case)


@fuzz(30)
@example(_json('{"camera_to_world": [[1' + "0" * 5000 + "]]}"))
@given(READERS["sidecar"][0]())
def test_sidecar(case):
  fi.check_sidecar(case)


@fuzz(40)
@example(((".npy", _saved(np.zeros((0, 5), np.float32)), None), None, None,
          {"intrinsics": [500, 500, 2, 2]}))  # ValueError: Intrinsics 5x0
@given(READERS["capture"][0]())
def test_capture(case):
  fi.check_capture(case)


@fuzz(12)
@given(READERS["model"][0]())
def test_model(case):
  fi.check_model(case)


# ---------------------------------------------------------------- plain


@pytest.mark.parametrize("content", ["name", "list", "mapping"])
def test_a_pose_file_naming_itself_is_refused(tmp_path, content):
  """Used to recurse until RecursionError: a file's content is values,
  never another file."""
  path = tmp_path / "pose.json"
  value = {"name": str(path), "list": [str(path)],
           "mapping": {"camera_to_world": str(path)}}[content]
  path.write_text(json.dumps(value))
  with pytest.raises(InputError, match="expected numbers") as err:
    camera.parse_pose(str(path))
  assert str(path) in str(err.value)
  side = tmp_path / "view.json"
  side.write_text(json.dumps({"camera_to_world": str(side)}))
  with pytest.raises(InputError, match="expected numbers"):
    camera.read_sidecar(tmp_path / "view.ply")


def test_npz_member_claiming_gigabytes_is_refused_before_inflating(
    tmp_path):
  """A zip entry declaring 3 GiB (a zip bomb) is refused from its sizes;
  an honest, highly compressed member is still read."""
  rows = 3 << 27
  data = fs.zipped([("points.npy", fs.npy_header("<f8", (rows, 3)))],
                   zipfile.ZIP_DEFLATED)
  path = tmp_path / "bomb.npz"
  path.write_bytes(fs.set_declared_size(data, 3 << 30))
  with pytest.raises(InputError, match="zip bomb"):
    clouds.read_cloud(path)
  np.savez_compressed(tmp_path / "zeros.npz", points=np.zeros((100000, 3)))
  assert (tmp_path / "zeros.npz").stat().st_size < 10000
  assert clouds.read_cloud(tmp_path / "zeros.npz").shape == (100000, 3)


def test_lzf_long_runs_decompress_in_one_slice_each():
  """A run of zeros is distance-1 references of 264 bytes; they used to be
  copied a byte per step (4 MB: 2.3 s, now 0.04 s)."""
  refs = 4000
  stream = b"\x00a" + bytes([7 << 5, 255, 0]) * refs + bytes([4 << 5, 2])
  plain = b"a" * (1 + 264 * refs) + b"aaaaaa"
  assert pcd.lzf_decompress(stream, len(plain)) == plain
  plain = bytes(1 << 16) + b"abc" * 1000
  assert pcd.lzf_decompress(fs.lzf_compress(plain), len(plain)) == plain


def _model_file(tmp_path, edit: dict, side: tuple | None = None):
  np.savez(tmp_path / "model.npz", **{**fi.model_arrays(), **edit})
  if side is not None:
    (tmp_path / side[0]).write_text(side[1])
  return tmp_path / "model.npz"


_CONFIG = "__jaxsc_config__"


@pytest.mark.parametrize("edit,side,problem", [
  ({_CONFIG: np.array(5.0)}, None, "config missing or corrupt"),  # TypeError
  ({_CONFIG: np.array(["a", "b"])}, None, "config missing or corrupt"),
  ({_CONFIG: np.array('{"arch": "conv_onet_grid", "num_classes": {}}')},
   None, "does not describe a model"),  # TypeError in factory
  ({_CONFIG: np.array("[]")}, None, "not a JSON object"),  # AttributeError
  ({}, ("model.json", json.dumps({"operating_points": {"safe": {
    "threshold": 10**400, "uncertain_threshold": 0.5}}})), "operating"),
  ({}, ("model.json", json.dumps({"threshold": 10**400})), "a number"),
  ({}, ("model.json", "[" * 100000), "corrupt model metadata"),
  ({}, ("config.json", json.dumps({"data": {"num_points": -5}})),
   "config.json: corrupt training-run config"),  # named model.json
  ({}, ("config.json", '{"data": {"num_points": 1e999}}'), "config.json"),
])
def test_model_file_regressions(tmp_path, edit, side, problem):
  from jaxsc.completion import model as model_lib

  path = _model_file(tmp_path, edit, side)
  with pytest.raises(InputError, match=problem) as err:
    model_lib.load_model(path).settings()
  assert "\n" not in str(err.value)
