"""PCD point clouds: `ascii`, `binary` and `binary_compressed` (LZF).

Parsed here rather than by a point-cloud library, so that a corrupt file
gives a one-line `InputError` about the file.
"""

from __future__ import annotations

import os
import pathlib
import struct

import numpy as np

from jaxsc.io import headers
from jaxsc.io.errors import InputError


def _pcd_header(path, lines) -> dict[str, list[str]]:
  header = {}
  for line in lines:
    words = line.split()
    if not words or words[0].startswith("#"):
      continue
    header[words[0].upper()] = words[1:]
  for key in ("FIELDS", "SIZE", "TYPE", "DATA"):
    if key not in header:
      raise InputError(path, f"corrupt PCD header: no {key} line")
  return header


def _pcd_dtype(path, header) -> tuple[np.dtype, list[str]]:
  """Row dtype of a PCD file (one sub-array per field) and field names."""
  fields, sizes, types = header["FIELDS"], header["SIZE"], header["TYPE"]
  counts = header.get("COUNT", ["1"] * len(fields))
  if not len(fields) == len(sizes) == len(types) == len(counts):
    raise InputError(path, "corrupt PCD header: FIELDS, SIZE, TYPE and "
                     "COUNT differ in length")
  names, columns = [], []
  for i, (field, size, kind, count) in enumerate(
      zip(fields, sizes, types, counts, strict=True)):
    if (kind not in ("F", "I", "U") or size not in ("1", "2", "4", "8")
        or kind + size == "F1"):
      raise InputError(path, f"corrupt PCD header: field {field!r} has "
                       f"TYPE {kind} SIZE {size}")
    code = {"F": "f", "I": "i", "U": "u"}[kind] + size
    # Padding fields may all be called "_"; numpy needs unique names.
    name = field if field not in names else f"{field}__{i}"
    names.append(name)
    count = headers.parse_count(path, count)
    if count < 1:
      raise InputError(path, f"corrupt PCD header: field {field!r} has "
                       f"COUNT {count}")
    columns.append((name, "<" + code, (count,)))
  if not {"x", "y", "z"} <= set(names):
    raise InputError(path, f"PCD file lacks x, y, z fields (has {fields})")
  try:
    return np.dtype(columns), names
  except ValueError:  # a COUNT beyond numpy's limits (2**31)
    raise InputError(path, "corrupt PCD header: absurd field COUNT"
                     ) from None


def read_pcd(path: str | os.PathLike) -> np.ndarray:
  """Reads the x, y, z fields of a PCD file.

  Args:
    path: a PCD file with DATA ascii, binary or binary_compressed (LZF).

  Returns:
    `(n, 3)` float64 coordinates (the first element of each field).
  """
  path = pathlib.Path(path)
  data = path.read_bytes()
  lines, offset = headers.split_header(path, data, b"DATA")
  header = _pcd_header(path, lines)
  dtype, names = _pcd_dtype(path, header)
  count = _pcd_points(path, header)
  kind = header["DATA"][0].lower() if header["DATA"] else ""
  if kind == "ascii":
    # Each field spans `count` columns; x, y, z take their first.
    starts = np.cumsum([0] + [dtype[n].shape[0] for n in names])
    columns = [int(starts[names.index(a)]) for a in "xyz"]
    rows = [r for r in data[offset:].decode("ascii", "replace").splitlines()
            if r.strip()]
    if len(rows) < count:
      raise InputError(path, f"truncated PCD: {count} points declared, "
                       f"{len(rows)} found")
    return headers.text_columns(path, rows[:count], columns)
  if kind == "binary":
    held = (len(data) - offset) // dtype.itemsize
    if held < count:
      raise InputError(path, f"truncated PCD: {count} points declared, "
                       f"the file holds {held}")
    rows = np.frombuffer(data, dtype, count=count, offset=offset)
    return np.stack([rows[a][:, 0].astype(np.float64) for a in "xyz"], -1)
  if kind == "binary_compressed":
    return _pcd_compressed(path, data[offset:], dtype, names, count)
  raise InputError(path, f"unknown PCD DATA kind {kind!r}")


def _pcd_points(path, header) -> int:
  if "POINTS" in header and header["POINTS"]:
    return headers.parse_count(path, header["POINTS"][0])
  width = headers.parse_count(path, (header.get("WIDTH") or ["-1"])[0])
  height = headers.parse_count(path, (header.get("HEIGHT") or ["1"])[0])
  return width * height


def _pcd_compressed(path, body: bytes, dtype, names, count) -> np.ndarray:
  """binary_compressed: two uint32 sizes, then LZF of the field columns."""
  if len(body) < 8:
    raise InputError(path, "truncated PCD: no compressed block")
  compressed, raw = struct.unpack("<II", body[:8])
  if raw != count * dtype.itemsize or len(body) - 8 < compressed:
    raise InputError(path, "corrupt PCD: compressed block sizes do not "
                     "match the header")
  try:
    plain = lzf_decompress(body[8:8 + compressed], raw)
  except ValueError as err:
    raise InputError(path, f"corrupt PCD: {err}") from None
  # The columns are stored field after field (struct of arrays).
  out, start = {}, 0
  for name in names:
    field = dtype[name]
    stop = start + count * field.itemsize
    out[name] = np.frombuffer(plain[start:stop], field.base).reshape(
      count, field.shape[0])
    start = stop
  return np.stack([out[a][:, 0].astype(np.float64) for a in "xyz"], -1)


def lzf_decompress(data: bytes, size: int) -> bytes:
  """Decompresses LZF (liblzf's format, as PCD's binary_compressed uses).

  Args:
    data: the compressed bytes.
    size: the exact decompressed size.

  Returns:
    `size` bytes.

  Raises:
    ValueError: if the stream is corrupt or decompresses to another size.
  """
  # A 3-byte back-reference yields at most 264 bytes: refuse a size the
  # stream cannot reach before allocating it.
  if size > 88 * len(data):
    raise ValueError(f"LZF stream of {len(data)} bytes cannot decompress "
                     f"to {size}")
  out = bytearray(size)
  i = o = 0
  n = len(data)
  while i < n:
    ctrl = data[i]
    i += 1
    if ctrl < 32:  # a literal run of ctrl + 1 bytes
      length = ctrl + 1
      if i + length > n or o + length > size:
        raise ValueError("LZF literal runs past the end")
      out[o:o + length] = data[i:i + length]
      i, o = i + length, o + length
      continue
    length = ctrl >> 5
    if length == 7:
      if i >= n:
        raise ValueError("LZF back-reference truncated")
      length += data[i]
      i += 1
    if i >= n:
      raise ValueError("LZF back-reference truncated")
    ref = o - ((ctrl & 0x1F) << 8) - data[i] - 1
    i += 1
    length += 2
    if ref < 0 or o + length > size:
      raise ValueError("LZF back-reference out of range")
    # A reference may overlap its own output: then it repeats the last
    # `o - ref` bytes (one slice, not a step per repeat: runs of zeros are
    # distance-1 references of up to 264 bytes).
    period = out[ref:min(o, ref + length)]
    out[o:o + length] = (period * (length // len(period) + 1))[:length]
    o += length
  if o != size:
    raise ValueError(f"LZF stream decompresses to {o} bytes, expected {size}")
  return bytes(out)
