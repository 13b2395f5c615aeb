"""Shard files: named numpy arrays in one uncompressed, reproducible zip.

A shard is a standard `.npz` (readable by `np.load(path,
allow_pickle=False)`) with two guarantees numpy's own writer lacks:

- **Reproducible bytes.** Members are written in sorted order with a fixed
  timestamp, so the same arrays always give the same file; a resumed
  generation therefore ends with exactly the files of an uninterrupted one,
  and a SHA-256 in the manifest identifies each shard.
- **Atomic appearance.** The file is written under a temporary name in the
  same directory, flushed to disk and renamed; a reader never sees half a
  shard under its final name.

Members are never pickled. A small JSON header travels as the uint8 member
`meta`. Every read failure (truncation, bad CRC, missing member, bad
header) surfaces as a `DatasetError` naming the file.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import zipfile
import zlib

import numpy as np

from jaxsc import atomic

# Zip cannot store dates before 1980; any fixed value makes bytes stable.
_EPOCH = (1980, 1, 1, 0, 0, 0)
META = "meta"
TMP_SUFFIX = ".tmp"


class DatasetError(Exception):
  """A dataset on disk is missing, incomplete, corrupt or incompatible."""


def write_shard(path: str, arrays: dict[str, np.ndarray],
                meta: dict) -> int:
  """Writes arrays and a JSON header atomically to `path`.

  Args:
    path: destination, conventionally ending in `.npz`.
    arrays: member name -> array; names may contain `/` but not end in
      `.npy`; object dtypes are refused (they would need pickling).
    meta: JSON-serialisable header, stored as the member `meta`.

  Returns:
    The size of the written file in bytes.

  Raises:
    ValueError: for an object array or the reserved name `meta`.
  """
  if META in arrays:
    raise ValueError(f"write_shard: member name {META!r} is reserved")
  members = dict(arrays)
  members[META] = np.frombuffer(
    json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
  with atomic.replacing(path, suffix=TMP_SUFFIX) as tmp, open(tmp, "wb") as f:
    with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
      for name in sorted(members):
        _write_member(zf, name, members[name])
    f.flush()
    os.fsync(f.fileno())
  return os.path.getsize(path)


def _write_member(zf: zipfile.ZipFile, name: str, array: np.ndarray) -> None:
  array = np.asarray(array)
  if array.dtype.hasobject:
    raise ValueError(f"write_shard: member {name!r} has object dtype; "
                     "only plain numeric arrays are stored")
  info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
  info.compress_type = zipfile.ZIP_STORED
  info.external_attr = 0o644 << 16
  with zf.open(info, "w", force_zip64=True) as g:
    np.lib.format.write_array(g, np.ascontiguousarray(array),
                              allow_pickle=False)


def file_sha256(path: str) -> str:
  """Hex SHA-256 of a file's bytes."""
  digest = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      digest.update(block)
  return digest.hexdigest()


# numpy parses .npy headers with `ast.literal_eval`, and CPython 3.11's AST
# constructor is not thread-safe: grain's read threads parsing at once die
# with "SystemError: AST constructor recursion depth mismatch". Headers are
# tiny, so one process-wide lock around the parse costs nothing.
_HEADER_LOCK = threading.Lock()


def read_npy(f) -> np.ndarray:
  """Reads one `.npy` stream; safe to call from several threads at once.

  Args:
    f: a binary file object positioned at the start of a `.npy` record.

  Returns:
    The array, with the stored shape, dtype and memory order.

  Raises:
    ValueError: on a bad magic string or header, an object dtype (never
      unpickled) or a truncated payload.
  """
  version = np.lib.format.read_magic(f)
  with _HEADER_LOCK:
    if version == (1, 0):
      shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
    else:
      shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
  if dtype.hasobject:
    raise ValueError("object arrays are never read (they need pickle)")
  count = int(np.prod(shape, dtype=np.int64))
  data = f.read(count * dtype.itemsize)
  if len(data) != count * dtype.itemsize:
    raise ValueError(f"array payload truncated: {len(data)} of "
                     f"{count * dtype.itemsize} bytes")
  array = np.frombuffer(data, dtype=dtype, count=count)
  # frombuffer views immutable bytes; a copy gives callers a writable array.
  return array.reshape(shape, order="F" if fortran else "C").copy()


# What a damaged zip or .npy member raises while being read.
_READ_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError,
                ValueError, KeyError)


class ShardReader:
  """Reads members of one shard on demand; the file stays open.

  Args:
    path: the shard file.
    expected_size: if given, the file must have exactly this many bytes
      (the manifest's record); a shorter file is an incomplete shard.

  Raises:
    DatasetError: if the file is missing, of the wrong size, not a zip or
      lacks a valid `meta` header.
  """

  def __init__(self, path: str, expected_size: int | None = None):
    self.path = path
    if not os.path.isfile(path):
      raise DatasetError(f"{path}: shard file is missing")
    size = os.path.getsize(path)
    if expected_size is not None and size != expected_size:
      raise DatasetError(
        f"{path}: incomplete or altered shard: {size} bytes, the manifest "
        f"records {expected_size}")
    try:
      self._zip = zipfile.ZipFile(path, "r")
    except _READ_ERRORS as e:
      raise DatasetError(f"{path}: not a readable shard ({e})") from e
    self.names = frozenset(n[:-4] for n in self._zip.namelist()
                           if n.endswith(".npy"))
    try:
      self.meta = json.loads(self[META].tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
      raise DatasetError(f"{path}: shard header is not valid JSON") from e

  def __getitem__(self, name: str) -> np.ndarray:
    """The member `name` as an array (reads and CRC-checks its bytes)."""
    if name not in self.names:
      raise DatasetError(f"{self.path}: shard has no member {name!r}")
    try:
      with self._zip.open(f"{name}.npy") as f:
        array = read_npy(f)
        # Reading to the end makes zipfile compare the CRC-32.
        if f.read(1):
          raise ValueError("trailing bytes after the array")
    except _READ_ERRORS as e:
      raise DatasetError(
        f"{self.path}: corrupt shard member {name!r} ({e})") from e
    return array

  def check_all(self) -> None:
    """Reads every member, so any damaged byte raises `DatasetError`."""
    for name in sorted(self.names):
      self[name]

  def close(self) -> None:
    """Closes the file."""
    self._zip.close()

  def __enter__(self) -> ShardReader:
    return self

  def __exit__(self, *exc) -> None:
    self.close()
