"""What the text-headed cloud readers (PLY, PCD) share: file checks,
header splitting, counts and numeric text columns, each failing with an
`InputError` that names the file.
"""

from __future__ import annotations

import pathlib

import numpy as np

from jaxsc.io.errors import InputError

# A header longer than this is not a header: the file is not PLY/PCD text.
MAX_HEADER = 1 << 16


def check_file(path: pathlib.Path) -> None:
  """Raises InputError unless `path` is an existing regular file."""
  if not path.exists():
    raise InputError(path, "no such file")
  if not path.is_file():
    raise InputError(path, "not a regular file")


def split_header(path: pathlib.Path, data: bytes, end: bytes
                  ) -> tuple[list[str], int]:
  """Header lines up to and including the line starting with `end`."""
  lines, offset = [], 0
  while True:
    newline = data.find(b"\n", offset)
    if newline < 0 or newline > MAX_HEADER:
      raise InputError(path, f"corrupt header: no {end.decode()!r} line")
    try:
      line = data[offset:newline].decode("ascii").strip()
    except UnicodeDecodeError:
      raise InputError(path, "corrupt header: not ASCII text") from None
    offset = newline + 1
    lines.append(line)
    if line.split()[:1] == [end.decode()]:
      return lines, offset


def parse_count(path, text: str) -> int:
  """A header's element count, a non-negative int."""
  try:
    value = int(text)
  except ValueError:
    value = -1
  if value < 0:
    raise InputError(path, f"corrupt header: bad element count {text!r}")
  return value


def text_columns(path, rows, columns) -> np.ndarray:
  """Columns of whitespace-separated numeric text rows, `(n, 3)` float64."""
  if not rows:
    return np.zeros((0, 3))
  try:
    values = np.loadtxt(rows, dtype=np.float64, usecols=columns, ndmin=2,
                        comments=None)
  except ValueError as err:
    raise InputError(path, f"corrupt numeric data ({first_line(err)})"
                     ) from None
  return values.reshape(-1, 3)


def first_line(err: Exception) -> str:
  """The first line of an error's message, for one-line errors."""
  text = str(err).strip().splitlines()
  return text[0] if text else type(err).__name__
