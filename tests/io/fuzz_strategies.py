"""Strategies and checks of the fuzzed cloud readers (issue 14); the
image, camera, capture and model readers are in `fuzz_inputs.py`.

Each reader a user's file reaches has an entry in `READERS`: a strategy of
cases (valid files of random content, and damaged ones: truncated at every
kind of offset, bytes flipped or inserted, header numbers made absurd,
random bodies under valid-looking headers) and a check that allows exactly
two outcomes: a well-formed result, or one `InputError` line naming the
file. `tests/io/readers_fuzz_test.py` runs them briefly with the regression
examples; `benchmarks/fuzz_readers.py` runs them long, through that test
module, which imports both files by path (tests run with
`--import-mode=importlib`).
"""

import io
import os
import pathlib
import pickle
import struct
import tempfile
import tracemalloc
import zipfile

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jaxsc.io import clouds, pcd
from jaxsc.io.errors import InputError

# Numbers a header may claim: edge counts and absurd ones.
ABSURD = (0, 1, 2, 3, 255, 65535, 2**31 - 1, 2**31, 2**32 - 1, 2**32,
          10**9, 10**12, 2**63, 10**30, -1, -(2**31))


# ---------------------------------------------------------------- checks


# No case is larger than a few KB: a reader allocating more than this
# (Python objects and numpy arrays, as tracemalloc sees them) is a bug.
MAX_PEAK_BYTES = 256 << 20


def expect(path, read, valid):
  """Runs `read()`: its result must pass `valid`, its error be one line,
  and neither may take more than `MAX_PEAK_BYTES` of memory on the way.

  Args:
    path: the file (or files: any may be named) the error must name.
    read: the reader call.
    valid: asserts on a result.

  Returns:
    The result, or None after an InputError.
  """
  paths = [os.fspath(p) for p in (path if isinstance(path, list)
                                  else [path])]
  tracing = not tracemalloc.is_tracing()
  if tracing:
    tracemalloc.start()
  tracemalloc.reset_peak()
  try:
    result = read()
  except InputError as err:
    text = str(err)
    assert "\n" not in text, f"multi-line error: {text!r}"
    assert any(p in text for p in paths), f"{text!r} names none of {paths}"
    return None
  finally:
    peak = tracemalloc.get_traced_memory()[1]
    if tracing:
      tracemalloc.stop()
    assert peak <= MAX_PEAK_BYTES, f"the reader allocated {peak} bytes"
  valid(result)
  return result


def is_cloud(points):
  assert isinstance(points, np.ndarray) and points.dtype == np.float64
  assert points.ndim == 2 and points.shape[1] == 3, points.shape


def written(tmp, name: str, data: bytes) -> pathlib.Path:
  path = pathlib.Path(tmp) / name
  path.write_bytes(data)
  return path


def check_cloud(case):
  """`case`: `(suffix, bytes, expected (n, 3) or None)`."""
  suffix, data, expected = case
  with tempfile.TemporaryDirectory() as tmp:
    path = written(tmp, "cloud" + suffix, data)
    points = expect(path, lambda: clouds.read_cloud(path), is_cloud)
  if expected is not None:
    assert points is not None, "a valid file was refused"
    np.testing.assert_array_equal(points, expected)


# ---------------------------------------------------------------- damage


@st.composite
def damaged(draw, valid):
  """A valid `(suffix, bytes, expected)` case, maybe damaged.

  Damage: truncation (at 0, in the first line, around the header's end,
  in the body, one short), flipped or inserted bytes, a header number
  replaced by an absurd one, a 4-byte binary field set to an absurd value,
  a random body under the header, or a header line repeated, dropped or
  cut to its first word.
  """
  suffix, data, expected, head = draw(valid)
  kinds = draw(st.lists(st.sampled_from(
    ["truncate", "flip", "insert", "number", "field", "body", "line"]),
    max_size=3))
  data = bytearray(data)
  for kind in kinds:
    n = len(data)
    if kind == "truncate":
      cut = draw(st.one_of(st.integers(0, n), st.sampled_from(
        [0, 1, max(head - 1, 0), head, head + 1, max(n - 1, 0)])))
      del data[min(cut, n):]
    elif kind == "flip" and n:
      data[draw(st.integers(0, n - 1))] = draw(st.integers(0, 255))
    elif kind == "insert":
      at = draw(st.integers(0, n))
      data[at:at] = draw(st.binary(min_size=1, max_size=8))
    elif kind == "number":
      digits = [i for i in range(min(head, n)) if chr(data[i]).isdigit()
                and (i == 0 or not chr(data[i - 1]).isdigit())]
      if digits:
        at = draw(st.sampled_from(digits))
        end = at
        while end < n and chr(data[end]).isdigit():
          end += 1
        data[at:end] = str(draw(st.sampled_from(ABSURD))).encode()
    elif kind == "field" and n >= 4:
      at = draw(st.integers(0, n - 4))
      data[at:at + 4] = struct.pack("<I", draw(st.sampled_from(
        [a % 2**32 for a in ABSURD])))
    elif kind == "body":
      data[head:] = draw(st.binary(max_size=64))
    elif kind == "line":  # a header line repeated, dropped or cut short
      starts = [0] + [i + 1 for i in range(min(head, n)) if data[i] == 10]
      at = draw(st.sampled_from(starts))
      end = data.find(b"\n", at) + 1 or n
      line = bytes(data[at:end])
      data[at:end] = draw(st.sampled_from(
        [line + line, b"", line.split(b" ")[0] + b"\n"]))
  return suffix, bytes(data), None if kinds else expected


# ---------------------------------------------------------------- clouds

FLOATS = st.floats(width=32)  # NaN and infinities included


def point_arrays(max_rows=12):
  return hnp.arrays(np.float32, st.tuples(st.integers(0, max_rows),
                                          st.just(3)), elements=FLOATS)


_PLY_KINDS = {"float": "f4", "double": "f8", "int": "i4", "short": "i2",
              "uchar": "u1", "char": "i1", "uint": "u4", "ushort": "u2"}


@st.composite
def valid_ply(draw):
  """A PLY with random x, y, z types, extra properties and elements."""
  fmt = draw(st.sampled_from(["ascii", "binary_little_endian",
                              "binary_big_endian"]))
  endian = {"binary_big_endian": ">"}.get(fmt, "<")
  n = draw(st.integers(0, 8))
  props = [(a, draw(st.sampled_from(list(_PLY_KINDS)))) for a in "xyz"]
  props += [(f"p{i}", draw(st.sampled_from(list(_PLY_KINDS))))
            for i in range(draw(st.integers(0, 2)))]
  props = draw(st.permutations(props))
  dtype = np.dtype([(p, endian + _PLY_KINDS[t]) for p, t in props])
  rows = np.zeros(n, dtype)
  for p, t in props:
    kind = np.dtype(_PLY_KINDS[t])
    values = st.floats(width=32) if kind.kind == "f" else st.integers(
      np.iinfo(kind).min, np.iinfo(kind).max)
    rows[p] = draw(st.lists(values, min_size=n, max_size=n))
  before = draw(st.booleans())
  head = [f"ply\nformat {fmt} 1.0\ncomment fuzz\n"]
  if before:
    head.append("element camera 1\nproperty float fx\n")
  head.append(f"element vertex {n}\n")
  head += [f"property {t} {p}\n" for p, t in props]
  head.append("element face 0\nproperty list uchar int vertex_indices\n"
              "end_header\n")
  head = "".join(head).encode()
  if fmt == "ascii":
    lines = ["500.0\n"] if before else []
    lines += [" ".join(repr(v) for v in row) + "\n" for row in rows.tolist()]
    body = "".join(lines).encode()
  else:
    body = (np.array([500.0], endian + "f4").tobytes() if before else b"")
    body += rows.tobytes()
  expected = np.stack([rows[a].astype(np.float64) for a in "xyz"], -1)
  return ".ply", head + body, expected.reshape(-1, 3), len(head)


_PCD_TYPES = [("F", "4"), ("F", "8"), ("I", "1"), ("I", "2"), ("I", "4"),
              ("U", "1"), ("U", "2"), ("U", "4")]


def lzf_compress(data: bytes) -> bytes:
  """A greedy LZF compressor (liblzf's format) for building PCD files."""
  out, literal, last, i = bytearray(), bytearray(), {}, 0

  def flush():
    while literal:
      out.append(len(literal[:32]) - 1)
      out.extend(literal[:32])
      del literal[:32]

  while i < len(data):
    key = bytes(data[i:i + 3])
    ref = last.get(key) if len(key) == 3 else None
    last[key] = i
    if ref is None or i - ref - 1 >= 8192:
      literal.append(data[i])
      i += 1
      continue
    length = 3
    while (i + length < len(data) and length < 264
           and data[ref + length] == data[i + length]):
      length += 1
    flush()
    distance, code = i - ref - 1, length - 2
    out.append((min(code, 7) << 5) | (distance >> 8))
    if code >= 7:
      out.append(code - 7)
    out.append(distance & 0xFF)
    i += length
  flush()
  return bytes(out)


@st.composite
def valid_pcd(draw):
  """A PCD of random fields, DATA ascii, binary or binary_compressed."""
  kind = draw(st.sampled_from(["ascii", "binary", "binary_compressed"]))
  n = draw(st.integers(0, 8))
  fields = [(a, draw(st.sampled_from(_PCD_TYPES)), 1) for a in "xyz"]
  fields += [(name, draw(st.sampled_from(_PCD_TYPES)),
              draw(st.integers(1, 3)))
             for name in draw(st.lists(st.sampled_from(
               ["rgb", "intensity", "_", "normal_x"]), max_size=2))]
  fields = draw(st.permutations(fields))
  columns = []
  for _, (t, size), count in fields:
    dtype = np.dtype("<" + t.lower() + size)
    values = (FLOATS if dtype.kind == "f" else st.integers(
      np.iinfo(dtype).min, np.iinfo(dtype).max))
    column = np.array(draw(st.lists(values, min_size=n * count,
                                    max_size=n * count)), dtype)
    columns.append(column.reshape(n, count))
  width, height = draw(st.sampled_from([(n, 1), (1, n)]))
  head = ("# .PCD v0.7\nVERSION 0.7\n"
          f"FIELDS {' '.join(f[0] for f in fields)}\n"
          f"SIZE {' '.join(f[1][1] for f in fields)}\n"
          f"TYPE {' '.join(f[1][0] for f in fields)}\n"
          f"COUNT {' '.join(str(f[2]) for f in fields)}\n"
          f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n")
  if draw(st.booleans()):
    head += f"POINTS {n}\n"
  head = (head + f"DATA {kind}\n").encode()
  if kind == "ascii":
    body = "".join(" ".join(repr(v) for c in columns for v in c[i].tolist())
                   + "\n" for i in range(n)).encode()
  elif kind == "binary":
    body = b"".join(c[i].tobytes() for i in range(n) for c in columns)
  else:
    plain = b"".join(c.tobytes() for c in columns)
    packed = lzf_compress(plain)
    body = struct.pack("<II", len(packed), len(plain)) + packed
  names = [f[0] for f in fields]
  expected = np.stack([columns[names.index(a)][:, 0].astype(np.float64)
                       for a in "xyz"], -1)
  return ".pcd", head + body, expected, len(head)


@st.composite
def valid_xyz(draw):
  points = draw(point_arrays()).astype(np.float64)
  sep = draw(st.sampled_from([" ", "\t", ", ", ","]))
  extra = draw(st.sampled_from(["", f"{sep}1", f"{sep}0.5{sep}2"]))
  lines = [sep.join(repr(v) for v in row) + extra for row in points.tolist()]
  if lines and draw(st.booleans()):
    lines.insert(draw(st.integers(0, len(lines))), "# a comment")
  data = "".join(line + "\n" for line in lines).encode()
  return ".xyz", data, points, min(len(data), 16)


# NPY header fields: descriptors numpy accepts or refuses, shapes numpy
# can or cannot allocate.
_DESCRS = ["<f8", ">f4", "<f2", "|u1", "<i8", "<u2", "|b1", "<c16", "|O",
           "<U4", "|S3", "|V12", "<M8[s]", "bogus",
           [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]]


def npy_header(descr, shape, fortran=False, version=1) -> bytes:
  """An NPY header written by hand (numpy refuses to write absurd ones)."""
  text = (f"{{'descr': {descr!r}, 'fortran_order': {fortran!r}, "
          f"'shape': {tuple(shape)!r}, }}")
  size = 12 if version == 1 else 14
  text += " " * (-(size + len(text) + 1) % 64) + "\n"
  length = struct.pack("<H" if version == 1 else "<I", len(text))
  return b"\x93NUMPY" + bytes([version, 0]) + length + text.encode()


@st.composite
def crafted_npy(draw):
  """An NPY whose header and body are drawn separately."""
  descr = draw(st.sampled_from(_DESCRS))
  shape = draw(st.lists(st.one_of(st.integers(0, 6), st.sampled_from(
    [3, 10**12, 2**31, 2**63, -1])), max_size=3))
  head = npy_header(descr, shape, draw(st.sampled_from([False, True, "no"])),
                    draw(st.sampled_from([1, 2, 3])))
  if descr == "|O":
    body = pickle.dumps([[1.0, 2.0, 3.0]])
  else:
    body = draw(st.binary(max_size=96))
  return ".npy", head + body, None, len(head)


ARRAY_DTYPES = st.sampled_from([np.float32, np.float64, np.int16,
                                 np.uint8, np.float16, np.int64])


@st.composite
def valid_npy(draw):
  dtype = draw(ARRAY_DTYPES)
  shape = draw(st.sampled_from([(st.integers(0, 8), 3),
                                (st.integers(1, 3), st.integers(1, 3), 3)]))
  shape = tuple(draw(s) if not isinstance(s, int) else s for s in shape)
  elements = (st.floats(width=16 if dtype == np.float16 else 32)
              if np.dtype(dtype).kind == "f" else None)
  array = draw(hnp.arrays(dtype, shape, elements=elements))
  buffer = io.BytesIO()
  np.save(buffer, array, allow_pickle=False)
  return (".npy", buffer.getvalue(), array.reshape(-1, 3).astype(np.float64),
          128)


def zipped(members, compression=zipfile.ZIP_STORED) -> bytes:
  buffer = io.BytesIO()
  with zipfile.ZipFile(buffer, "w", compression) as archive:
    for name, data in members:
      archive.writestr(name, data)
  return buffer.getvalue()


def set_declared_size(data: bytes, size: int) -> bytes:
  """A zip whose entries all claim `size` uncompressed bytes."""
  data = bytearray(data)
  for signature, at in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):
    start = data.find(signature)
    while start >= 0:
      data[start + at:start + at + 4] = struct.pack("<I", size % 2**32)
      start = data.find(signature, start + 4)
  return bytes(data)


@st.composite
def crafted_npz(draw):
  """NPZ archives: valid members, crafted NPY members, non-NPY members,
  members whose header or zip entry claims gigabytes (zip bombs), under
  each compression."""
  members = []
  for name in draw(st.lists(st.sampled_from(
      ["points.npy", "xyz.npy", "depth.npy", "a.npy", "points", "b"]),
      min_size=0, max_size=2, unique=True)):
    kind = draw(st.sampled_from(["valid", "crafted", "bytes", "bomb"]))
    if kind == "valid":
      data = draw(valid_npy())[1]
    elif kind == "crafted":
      data = draw(crafted_npy())[1]
    elif kind == "bytes":
      data = draw(st.binary(max_size=64))
    else:
      rows = draw(st.sampled_from([10, 10**4, 10**8, 10**12]))
      data = npy_header("<f8", (rows, 3)) + bytes(min(rows * 24, 1 << 18))
    members.append((name, data))
  compression = draw(st.sampled_from([zipfile.ZIP_STORED,
                                      zipfile.ZIP_DEFLATED,
                                      zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA]))
  data = zipped(members, compression)
  if draw(st.booleans()):
    data = set_declared_size(data, draw(st.sampled_from(ABSURD)))
  return ".npz", data, None, 30


def clouds_cases():
  """Every cloud format, valid or damaged."""
  return damaged(st.one_of(valid_ply(), valid_pcd(), valid_xyz(),
                           valid_npy(), crafted_npy(), crafted_npz()))


@st.composite
def round_trips(draw):
  """`write_cloud` then `read_cloud`: the float32 values come back."""
  points = draw(point_arrays())
  name = draw(st.sampled_from(["a.ply", "a.pcd", "a.pcd/ascii", "a.xyz",
                               "a.npy"]))
  return points, name


def check_round_trip(case):
  points, name = case
  with tempfile.TemporaryDirectory() as tmp:
    path = pathlib.Path(tmp) / name.split("/")[0]
    kind = name.split("/")[1] if "/" in name else "binary"
    clouds.write_cloud(path, points, pcd_data=kind)
    read = clouds.read_cloud(path)
  is_cloud(read)
  # Text holds 9 significant digits: exact as float32, not as float64.
  np.testing.assert_array_equal(read.astype(np.float32), points)


@st.composite
def lzf_streams(draw):
  """`(stream, size, expected bytes or None)`: valid LZF built from drawn
  literal runs and back-references, or random bytes."""
  if draw(st.booleans()):
    return (draw(st.binary(max_size=64)), draw(st.sampled_from(ABSURD[:9])),
            None)
  stream, plain = bytearray(), bytearray()
  for _ in range(draw(st.integers(0, 12))):
    if not plain or draw(st.booleans()):
      run = draw(st.binary(min_size=1, max_size=32))
      stream += bytes([len(run) - 1]) + run
      plain += run
      continue
    distance = draw(st.integers(0, min(len(plain), 8192) - 1))
    length = draw(st.integers(3, 264))
    code = length - 2
    stream.append((min(code, 7) << 5) | (distance >> 8))
    if code >= 7:
      stream.append(code - 7)
    stream.append(distance & 0xFF)
    for _ in range(length):  # byte by byte: the reference semantics
      plain.append(plain[-distance - 1])
  return bytes(stream), len(plain), bytes(plain)


def check_lzf(case):
  stream, size, expected = case
  try:
    plain = expect("", lambda: pcd.lzf_decompress(stream, size), bytes)
  except ValueError as err:
    assert expected is None, f"valid stream refused: {err}"
    return
  assert len(plain) == size
  if expected is not None:
    assert plain == expected


READERS = {
  "ply": (lambda: damaged(valid_ply()), check_cloud),
  "pcd": (lambda: damaged(valid_pcd()), check_cloud),
  "xyz": (lambda: damaged(valid_xyz()), check_cloud),
  "npy": (lambda: damaged(st.one_of(valid_npy(), crafted_npy())),
          check_cloud),
  "npz": (lambda: damaged(crafted_npz()), check_cloud),
  "write_cloud": (round_trips, check_round_trip),
  "lzf": (lzf_streams, check_lzf),
}
