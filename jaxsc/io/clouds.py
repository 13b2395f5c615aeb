"""Point-cloud files: PLY, PCD, XYZ, NPY and NPZ, read without pickle.

Readers return `(n, 3)` float64 coordinates exactly as stored (any units,
non-finite values kept: the caller decides what to drop). PLY (here) and
PCD (`io.pcd`) are parsed by jaxsc rather than a mesh library so that a
corrupt file gives a message about the file, not a stack trace: PLY ascii and
binary of either endianness (the `vertex` element's x, y, z); PCD `ascii`,
`binary` and `binary_compressed` (LZF). NPY and NPZ are opened with
`allow_pickle=False`, so a file can never run code.

Writers (PLY binary, PCD ascii/binary, XYZ, NPY) write to a temporary name
and rename, so a crash never leaves a partial file.
"""

from __future__ import annotations

import lzma
import math
import os
import pathlib
import tokenize
import zipfile
import zlib

import numpy as np

from jaxsc import atomic
from jaxsc.io import headers, pcd
from jaxsc.io.errors import InputError

CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz")
ARRAY_SUFFIXES = (".npy", ".npz")

# An NPZ member larger than this is no cloud, depth image or mask: refused
# before it is decompressed. (An NPY's array is bounded by the file's size.)
MAX_ARRAY_BYTES = 1 << 30
# Deflate expands at most 1032:1; a member claiming more is a zip bomb.
_MAX_EXPANSION = 1100
# numpy's own limit (np.load's max_header_size).
_MAX_NPY_HEADER = 10000
# What a corrupt file raises: zlib.error and LZMAError are no OSError,
# RuntimeError covers encrypted and unknown-compression members, and numpy
# parses an NPY header with `tokenize` (TokenError on unbalanced brackets).
_ARRAY_ERRORS = (ValueError, OSError, EOFError, RuntimeError,
                 zipfile.BadZipFile, zlib.error, lzma.LZMAError,
                 tokenize.TokenError)

_PLY_TYPES = {
  "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
  "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
  "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
  "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<",
                "binary_big_endian": ">"}


def read_cloud(path: str | os.PathLike) -> np.ndarray:
  """Reads the points of a cloud file; the format follows the suffix.

  Args:
    path: a `.ply`, `.pcd`, `.xyz`, `.npy` or `.npz` file.

  Returns:
    `(n, 3)` float64 coordinates as stored, non-finite values included.

  Raises:
    InputError: if the file is missing, of an unknown format, corrupt, or
      holds no `(n, 3)` array.
  """
  path = pathlib.Path(path)
  suffix = path.suffix.lower()
  readers = {".ply": read_ply, ".pcd": pcd.read_pcd, ".xyz": read_xyz,
             ".npy": _read_array_cloud, ".npz": _read_array_cloud}
  if suffix not in readers:
    raise InputError(path, f"unknown point-cloud format {suffix!r}; "
                     f"expected one of {CLOUD_SUFFIXES + ARRAY_SUFFIXES}")
  headers.check_file(path)
  return readers[suffix](path)


# ---------------------------------------------------------------- PLY


def _ply_elements(path, lines):
  """`(format, [(name, count, [(prop, dtype | None)])])` of a PLY header."""
  if not lines or lines[0] != "ply":
    raise InputError(path, "not a PLY file (first line is not 'ply')")
  fmt, elements = None, []
  for line in lines[1:-1]:
    words = line.split()
    if not words or words[0] in ("comment", "obj_info"):
      continue
    if words[0] == "format" and len(words) >= 2:
      fmt = words[1]
    elif words[0] == "element" and len(words) == 3:
      elements.append((words[1], headers.parse_count(path, words[2]), []))
    elif words[0] == "property" and elements and len(words) >= 3:
      if words[1] == "list":
        elements[-1][2].append((words[-1], None))
      elif len(words) == 3 and words[1] in _PLY_TYPES:
        elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
      else:
        raise InputError(path, f"corrupt PLY header line {line!r}")
    else:
      raise InputError(path, f"corrupt PLY header line {line!r}")
  if fmt not in _PLY_FORMATS:
    raise InputError(path, f"unknown PLY format {fmt!r}")
  for name, _, props in elements:
    if len({p for p, _ in props}) < len(props):
      raise InputError(path, f"corrupt PLY header: element {name!r} "
                       "repeats a property name")
  return fmt, elements


def read_ply(path: str | os.PathLike) -> np.ndarray:
  """Reads the x, y, z of a PLY file's `vertex` element.

  Args:
    path: an ascii or binary (either endianness) PLY file.

  Returns:
    `(n, 3)` float64 coordinates.
  """
  path = pathlib.Path(path)
  data = path.read_bytes()
  if data.split(b"\n", 1)[0].strip() != b"ply":
    raise InputError(path, "not a PLY file (first line is not 'ply')")
  lines, offset = headers.split_header(path, data, b"end_header")
  fmt, elements = _ply_elements(path, lines)
  names = [e[0] for e in elements]
  if "vertex" not in names:
    raise InputError(path, "PLY file has no 'vertex' element")
  index = names.index("vertex")
  _, count, props = elements[index]
  prop_names = [p[0] for p in props]
  if not {"x", "y", "z"} <= set(prop_names):
    raise InputError(path, f"PLY vertex element lacks x, y, z (has "
                     f"{prop_names})")
  if any(p[1] is None for p in props):
    raise InputError(path, "PLY vertex element has list properties, which "
                     "are not supported")
  if fmt == "ascii":
    return _ply_ascii(path, data[offset:], elements[:index], count,
                      [prop_names.index(a) for a in "xyz"])
  return _ply_binary(path, data, offset, _PLY_FORMATS[fmt],
                     elements[:index], count, props)


def _ply_ascii(path, body: bytes, before, count, columns) -> np.ndarray:
  lines = body.decode("ascii", errors="replace").splitlines()
  start = sum(e[1] for e in before)
  rows = lines[start:start + count]
  if len(rows) < count:
    raise InputError(path, f"truncated PLY: {count} vertices declared, "
                     f"{len(rows)} found")
  return headers.text_columns(path, rows, columns)


def _ply_binary(path, data, offset, endian, before, count, props
                ) -> np.ndarray:
  for name, size, element_props in before:
    if any(p[1] is None for p in element_props):
      raise InputError(path, f"PLY element {name!r} before the vertices "
                       "has list properties, which are not supported")
    offset += size * np.dtype([(p, endian + t) for p, t in element_props]
                              ).itemsize
  dtype = np.dtype([(p, endian + t) for p, t in props])
  if len(data) - offset < count * dtype.itemsize:
    raise InputError(path, f"truncated PLY: {count} vertices declared, the "
                     f"file holds {(len(data) - offset) // dtype.itemsize}")
  rows = np.frombuffer(data, dtype, count=count, offset=offset)
  return np.stack([rows[a].astype(np.float64) for a in "xyz"], axis=-1)


# ---------------------------------------------------------------- XYZ, NPY


def read_xyz(path: str | os.PathLike) -> np.ndarray:
  """Reads the first three columns of a whitespace or comma separated file.

  Args:
    path: a text file; lines starting with `#` and empty lines are skipped.

  Returns:
    `(n, 3)` float64 coordinates.
  """
  path = pathlib.Path(path)
  try:
    text = path.read_text("ascii")
  except UnicodeDecodeError:
    raise InputError(path, "not an XYZ text file (binary content)") from None
  rows = [r.replace(",", " ") for r in text.splitlines()
          if r.strip() and not r.lstrip().startswith("#")]
  if rows and len(rows[0].split()) < 3:
    raise InputError(path, f"XYZ rows need at least 3 columns, the first "
                     f"has {len(rows[0].split())}")
  return headers.text_columns(path, rows, (0, 1, 2))


def read_array(path: str | os.PathLike, keys: tuple[str, ...] = ()
               ) -> tuple[np.ndarray, str | None]:
  """The one array of an NPY file, or the chosen array of an NPZ file.

  Args:
    path: `.npy` or `.npz`, read with `allow_pickle=False`.
    keys: NPZ member names to prefer, in order (e.g. "points", "depth");
      without a match the archive must hold exactly one array.

  Returns:
    `(array, key)`: the array and its NPZ member name (None for NPY).
  """
  path = pathlib.Path(path)
  headers.check_file(path)
  try:
    with open(path, "rb") as f:
      if f.read(6) == np.lib.format.MAGIC_PREFIX:
        f.seek(0)
        check_npy_header(f, path.stat().st_size)
    data = np.load(path, allow_pickle=False)
    if isinstance(data, np.ndarray):
      return data, None
    with data:
      return _pick(path, data, keys)
  except _ARRAY_ERRORS as err:
    if isinstance(err, InputError):
      raise
    message = headers.first_line(err)
    if "pickle" in message.lower():
      message = "it holds Python objects, which are never unpickled"
    raise InputError(path, f"corrupt or unsupported array file ({message})"
                     ) from None


def check_npy_header(f, size: int) -> None:
  """Reads an NPY header, refusing an array that `size` bytes cannot hold.

  numpy allocates the header's shape before reading the data, so a
  few-byte file claiming `(10**12, 3)` would otherwise exhaust memory; it
  also reads a 2.0 header's declared length (up to 4 GiB) before its
  10000-byte limit applies.

  Args:
    f: a binary file object at the start of the NPY data.
    size: the NPY data's size in bytes (file or archive member).

  Raises:
    ValueError: if the header is corrupt, holds objects, or claims more
      than `size` bytes.
  """
  version = np.lib.format.read_magic(f)
  if version not in ((1, 0), (2, 0), (3, 0)):
    raise ValueError(f"unsupported NPY version {version}")
  if version != (1, 0):
    start = f.tell()
    length = int.from_bytes(f.read(4), "little")
    if length > _MAX_NPY_HEADER:
      raise ValueError(f"NPY header of {length} bytes")
    f.seek(start)
  # 3.0 differs from 2.0 only in the header's text encoding (utf-8), which
  # changes no size.
  read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
          else np.lib.format.read_array_header_2_0)
  shape, _, dtype = read(f, max_header_size=_MAX_NPY_HEADER)
  if dtype.hasobject:
    raise ValueError("Object arrays hold pickles")
  need = math.prod(shape) * dtype.itemsize
  if need > size - f.tell():
    raise ValueError(f"the header declares a {dtype} array of shape {shape}"
                     f" ({need} bytes), the data holds {size - f.tell()}")


def _pick(path, data, keys) -> tuple[np.ndarray, str]:
  files = list(data.files)
  for key in keys:
    if key in files:
      return _member(path, data, key), key
  if len(files) != 1:
    raise InputError(path, f"NPZ holds {files}; name the array one of "
                     f"{list(keys)} or store only one")
  return _member(path, data, files[0]), files[0]


def _member(path, data, key: str) -> np.ndarray:
  """`data[key]`, its declared sizes checked before anything is inflated."""
  name = key if key in data.zip.namelist() else key + ".npy"
  info = data.zip.getinfo(name)
  if (info.file_size > MAX_ARRAY_BYTES
      or info.file_size > _MAX_EXPANSION * info.compress_size + 4096):
    raise InputError(path, f"NPZ member {name!r} claims {info.file_size} "
                     f"bytes from {info.compress_size} compressed: refused "
                     f"(a zip bomb, or over {MAX_ARRAY_BYTES} bytes)")
  with data.zip.open(name) as member:
    if member.read(6) == np.lib.format.MAGIC_PREFIX:
      member.seek(0)
      check_npy_header(member, info.file_size)
  return np.asarray(data[key])


def _read_array_cloud(path: pathlib.Path) -> np.ndarray:
  array, _ = read_array(path, ("points", "xyz", "pcd"))
  return as_points(array, path)


def as_points(array: np.ndarray, source) -> np.ndarray:
  """An `(n, 3)` or organised `(h, w, 3)` numeric array as `(n, 3)` float64.

  Args:
    array: the array.
    source: the input's name for errors.

  Returns:
    `(n, 3)` float64.
  """
  array = np.asarray(array)
  if array.dtype.kind not in "fiu":
    raise InputError(source, f"points must be numeric, got dtype "
                     f"{array.dtype}")
  if array.ndim not in (2, 3) or array.shape[-1] != 3:
    raise InputError(source, f"expected an (n, 3) point array, got shape "
                     f"{array.shape}")
  return array.reshape(-1, 3).astype(np.float64)


# ---------------------------------------------------------------- writing


def _points_f32(points) -> np.ndarray:
  points = np.asarray(points, np.float32)
  if points.ndim != 2 or points.shape[1] != 3:
    raise ValueError(f"points: expected (n, 3), got shape {points.shape}")
  return np.ascontiguousarray(points)


def write_cloud(path: str | os.PathLike, points, *,
                pcd_data: str = "binary",
                properties: dict[str, np.ndarray] | None = None) -> None:
  """Writes an `(n, 3)` cloud as float32; the format follows the suffix.

  Args:
    path: `.ply` (binary little endian), `.pcd`, `.xyz` or `.npy`.
    points: `(n, 3)` coordinates.
    pcd_data: "ascii" or "binary", the PCD DATA kind.
    properties: PLY only: more per-point float32 vertex properties,
      `{name: (n,) values}`, after x, y, z (e.g. a probability).
  """
  path = pathlib.Path(path)
  points = _points_f32(points)
  suffix = path.suffix.lower()
  n = len(points)
  if properties and suffix != ".ply":
    raise ValueError(f"properties: only PLY files hold them, not {path}")
  if suffix == ".ply":
    columns = {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2]}
    for name, values in (properties or {}).items():
      values = np.asarray(values, np.float32)
      if name in columns or not name.isidentifier() or values.shape != (n,):
        raise ValueError(f"properties: {name!r} must be a new identifier "
                         f"with ({n},) values, got shape {values.shape}")
      columns[name] = values
    rows = np.empty(n, [(name, "<f4") for name in columns])
    for name, values in columns.items():
      rows[name] = values
    head = ("ply\nformat binary_little_endian 1.0\n"
            f"element vertex {n}\n"
            + "".join(f"property float {name}\n" for name in columns)
            + "end_header\n")
    data = head.encode() + rows.tobytes()
  elif suffix == ".pcd":
    if pcd_data not in ("ascii", "binary"):
      raise ValueError(f"pcd_data must be 'ascii' or 'binary', got "
                       f"{pcd_data!r}")
    head = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
            "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
            f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
            f"DATA {pcd_data}\n")
    body = (points.astype("<f4").tobytes() if pcd_data == "binary"
            else _text(points))
    data = head.encode() + body
  elif suffix == ".xyz":
    data = _text(points)
  elif suffix == ".npy":
    # np.save appends ".npy" to a name without it.
    with atomic.replacing(path, suffix=".tmp.npy") as tmp:
      np.save(tmp, points, allow_pickle=False)
    return
  else:
    raise ValueError(f"path: unsupported cloud suffix {suffix!r} of {path}")
  atomic.write_bytes(path, data)


def _text(points: np.ndarray) -> bytes:
  return "".join(f"{x:.9g} {y:.9g} {z:.9g}\n"
                 for x, y, z in points.tolist()).encode()
