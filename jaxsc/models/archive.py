"""The model file itself: a pickle-free `.npz` of arrays and a config.

The file holds every parameter array under its state path joined by "/"
(e.g. `decoder/blocks/0/fc_0/kernel`), plus `__jaxsc_config__`, the model
config (`jaxsc.models.factory`) as JSON text, and `__jaxsc_format__`. It is
read with `allow_pickle=False`, so loading runs no code from the file.

This module knows the format and nothing of the model: it reads and writes
arrays with numpy alone, so that a process that only calls stored programs
(`jaxsc.completion.programs`) reads its weights without importing flax.
`jaxsc.models.params_io` maps the arrays to and from a model's state.
"""

from __future__ import annotations

import json
import lzma
import math
import os
import tokenize
import zipfile
import zlib
from collections.abc import Mapping

import numpy as np

from jaxsc import atomic

FORMAT = "jaxsc-params-1"
CONFIG_KEY = "__jaxsc_config__"
FORMAT_KEY = "__jaxsc_format__"
# What a corrupt archive raises (zlib.error, LZMAError and TokenError, from
# numpy's header parser, are no ValueError or OSError).
_READ_ERRORS = (OSError, ValueError, EOFError, RuntimeError,
                zipfile.BadZipFile, zlib.error, lzma.LZMAError,
                tokenize.TokenError)
# Deflate expands at most 1032:1; a member claiming more is a zip bomb.
_MAX_EXPANSION = 1100


def write(path: str | os.PathLike, config: dict,
          arrays: Mapping[str, np.ndarray]) -> None:
  """Writes `arrays` (name -> array) and a plain JSON-able `config` to
  `path`, whole under a temporary name, then renamed.

  Raises:
    ValueError: if an array uses a reserved name or the config is not
      JSON-serialisable.
  """
  arrays = {name: np.asarray(value) for name, value in arrays.items()}
  if CONFIG_KEY in arrays or FORMAT_KEY in arrays:
    raise ValueError("params use a reserved name")
  try:
    text = json.dumps(config)
  except TypeError as err:
    raise ValueError(f"model_config is not JSON-serialisable: {err}") from err
  arrays[CONFIG_KEY] = np.array(text)
  arrays[FORMAT_KEY] = np.array(FORMAT)
  # np.savez appends ".npz" to a name without it.
  with atomic.replacing(path, suffix=".tmp.npz") as tmp:
    np.savez(tmp, **arrays)


def read(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
  """The parameter arrays and the config of a model file.

  Returns:
    `(arrays, config)`: name -> array (the reserved members removed), and
    the config as a dict.

  Raises:
    ValueError: naming the file, if it is missing, not an NPZ archive of
      arrays, a zip bomb, of another format, or its config is corrupt.
  """
  arrays = _arrays(path)
  fmt = arrays.pop(FORMAT_KEY, None)
  if not (isinstance(fmt, np.ndarray) and fmt.shape == ()
          and fmt.item() == FORMAT):
    raise ValueError(f"{path}: not a {FORMAT} file")
  others = [name for name, value in arrays.items()
            if not isinstance(value, np.ndarray)]
  if others:
    raise ValueError(f"{path}: members {others[:5]} are not NPY arrays")
  try:
    # .item(): ValueError unless one element; json: TypeError on a number.
    config = json.loads(arrays.pop(CONFIG_KEY).item())
  except (KeyError, TypeError, ValueError, RecursionError) as err:
    raise ValueError(f"{path}: model config missing or corrupt") from err
  if not isinstance(config, dict):
    raise ValueError(f"{path}: model config is not a JSON object")
  return arrays, config


def _check_sizes(archive: zipfile.ZipFile) -> None:
  """Refuses members that claim more bytes than the file can hold, before
  numpy allocates them (it allocates a header's shape, then reads)."""
  for info in archive.infolist():
    if info.file_size > _MAX_EXPANSION * info.compress_size + 4096:
      raise ValueError(f"member {info.filename!r} claims {info.file_size} "
                       f"bytes from {info.compress_size}: a zip bomb")
    with archive.open(info) as f:
      if f.read(6) != np.lib.format.MAGIC_PREFIX:
        continue
      f.seek(0)
      major, _ = np.lib.format.read_magic(f)
      shape, _, dtype = (np.lib.format.read_array_header_1_0(f) if major == 1
                         else np.lib.format.read_array_header_2_0(f))
      if math.prod(shape) * dtype.itemsize > info.file_size - f.tell():
        raise ValueError(f"member {info.filename!r} declares shape {shape}, "
                         f"more than its {info.file_size} bytes")


def _arrays(path: str | os.PathLike) -> dict[str, np.ndarray]:
  """All arrays of an NPZ file, refusing anything else."""
  try:
    with open(path, "rb") as f:
      # Else np.load reads an NPY or pickle, its header unchecked.
      if f.read(4) not in (b"PK\x03\x04", b"PK\x05\x06"):
        raise ValueError("not an NPZ archive")
    with np.load(path, allow_pickle=False) as data:
      _check_sizes(data.zip)
      arrays = {name: data[name] for name in data.files}
  except _READ_ERRORS as err:
    raise ValueError(f"{path}: not a readable jaxsc params file ({err})"
                     ) from err
  return arrays
