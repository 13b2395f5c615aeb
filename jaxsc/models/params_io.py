"""Model parameters on disk: one pickle-free `.npz` with the model config.

The file holds every parameter array under its state path joined by "/"
(e.g. `decoder/blocks/0/fc_0/kernel`), plus `__jaxsc_config__`, the model
config (`jaxsc.models.factory`) as JSON text, and `__jaxsc_format__`. It is
read with `allow_pickle=False`, so loading runs no code from the file.
Training checkpoints (optimizer state, steps) belong to orbax; this format
is for shipping and loading a trained model.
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
from typing import Any

import jax
import numpy as np
from flax import nnx

from jaxsc import atomic
from jaxsc.models import factory

FORMAT = "jaxsc-params-1"
_CONFIG_KEY = "__jaxsc_config__"
_FORMAT_KEY = "__jaxsc_format__"
# What a corrupt archive raises (zlib.error, LZMAError and TokenError, from
# numpy's header parser, are no ValueError or OSError).
_READ_ERRORS = (OSError, ValueError, EOFError, RuntimeError,
                zipfile.BadZipFile, zlib.error, lzma.LZMAError,
                tokenize.TokenError)
# Deflate expands at most 1032:1; a member claiming more is a zip bomb.
_MAX_EXPANSION = 1100


def _flatten(tree: Mapping, prefix: str = "") -> dict[str, Any]:
  """Nested dict of arrays -> {"a/b/0/c": array}."""
  flat = {}
  for key, value in tree.items():
    name = f"{prefix}{key}"
    if isinstance(value, Mapping):
      flat.update(_flatten(value, name + "/"))
    else:
      flat[name] = value
  return flat


def _fill(tree: Mapping, arrays: Mapping[str, np.ndarray],
          prefix: str = "") -> dict:
  """The nested dict `tree` with each leaf replaced by `arrays[path]`."""
  out = {}
  for key, value in tree.items():
    name = f"{prefix}{key}"
    out[key] = (_fill(value, arrays, name + "/")
                if isinstance(value, Mapping) else arrays[name])
  return out


def _plain_config(model_config: Any) -> dict:
  """A ConfigDict or mapping as a JSON-serialisable dict."""
  config = (model_config.to_dict() if hasattr(model_config, "to_dict")
            else dict(model_config))
  try:
    json.dumps(config)
  except TypeError as err:
    raise ValueError(f"model_config is not JSON-serialisable: {err}") from err
  return config


def save_params(path: str | os.PathLike, model_config: Any,
                params: nnx.State) -> None:
  """Writes a model's parameters and config to one `.npz` file.

  Args:
    path: file to write, by convention ending in ".npz"; written whole
        under a temporary name, then renamed.
    model_config: the config `make_model` built the model from.
    params: the model's state, e.g. from `nnx.split(model)`.
  """
  arrays = {name: np.asarray(value)
            for name, value in _flatten(nnx.to_pure_dict(params)).items()}
  if _CONFIG_KEY in arrays or _FORMAT_KEY in arrays:
    raise ValueError("params use a reserved name")
  arrays[_CONFIG_KEY] = np.array(json.dumps(_plain_config(model_config)))
  arrays[_FORMAT_KEY] = np.array(FORMAT)
  # np.savez appends ".npz" to a name without it.
  with atomic.replacing(path, suffix=".tmp.npz") as tmp:
    np.savez(tmp, **arrays)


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


def _read(path: str | os.PathLike) -> dict[str, np.ndarray]:
  """All arrays of a params file, refusing anything else."""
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
  fmt = arrays.get(_FORMAT_KEY)
  if not (isinstance(fmt, np.ndarray) and fmt.shape == ()
          and fmt.item() == FORMAT):
    raise ValueError(f"{path}: not a {FORMAT} file")
  others = [name for name, value in arrays.items()
            if not isinstance(value, np.ndarray)]
  if others:
    raise ValueError(f"{path}: members {others[:5]} are not NPY arrays")
  return arrays


def load_model(path: str | os.PathLike) -> tuple[nnx.Module, dict]:
  """Rebuilds a model from a file written by `save_params`.

  Args:
    path: the `.npz` file.

  Returns:
    `(model, config)`: the model with the saved parameters and its config.

  Raises:
    ValueError: naming the file, if it is missing, corrupt, or its arrays
      do not match the model its config describes.
  """
  arrays = _read(path)
  try:
    # .item(): ValueError unless one element; json: TypeError on a number.
    config = json.loads(arrays.pop(_CONFIG_KEY).item())
  except (KeyError, TypeError, ValueError, RecursionError) as err:
    raise ValueError(f"{path}: model config missing or corrupt") from err
  if not isinstance(config, dict):
    raise ValueError(f"{path}: model config is not a JSON object")
  arrays.pop(_FORMAT_KEY)
  try:
    abstract = factory.abstract_model(config)
  except (KeyError, TypeError, ValueError, AttributeError) as err:
    raise ValueError(f"{path}: model config does not describe a model "
                     f"({type(err).__name__}: {err})") from err
  graphdef, state = nnx.split(abstract)
  expected = _flatten(nnx.to_pure_dict(state))
  missing = sorted(set(expected) - set(arrays))
  extra = sorted(set(arrays) - set(expected))
  if missing or extra:
    raise ValueError(f"{path}: params do not match config arch "
                     f"{config.get('arch')!r}: missing {missing[:5]}, "
                     f"unexpected {extra[:5]}")
  for name, spec in expected.items():
    if arrays[name].shape != spec.shape or arrays[name].dtype != spec.dtype:
      raise ValueError(f"{path}: {name} is {arrays[name].dtype}"
                       f"{list(arrays[name].shape)}, the model expects "
                       f"{spec.dtype}{list(spec.shape)}")
  # device_put copies; jnp.asarray would run (and compile, once per shape
  # and process) a conversion program per array: a second of a fresh
  # `jaxsc complete` process.
  device_arrays = {name: jax.device_put(arrays[name]) for name in expected}
  nnx.replace_by_pure_dict(state, _fill(nnx.to_pure_dict(state),
                                        device_arrays))
  return nnx.merge(graphdef, state), config
