"""A model's state to and from its file (`jaxsc.models.archive`).

Parameters are stored under their state path joined by "/" (e.g.
`decoder/blocks/0/fc_0/kernel`) beside the model config, so `load_model`
rebuilds the model the config names and fills it. Training checkpoints
(optimizer state, steps) belong to orbax; this format is for shipping and
loading a trained model.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np
from flax import nnx

from jaxsc.models import archive, factory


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
  """A ConfigDict or mapping as a plain dict (`archive.write` checks that
  it serialises)."""
  return (model_config.to_dict() if hasattr(model_config, "to_dict")
          else dict(model_config))


def save_params(path: str | os.PathLike, model_config: Any,
                params: nnx.State) -> None:
  """Writes a model's parameters and config to one `.npz` file.

  Args:
    path: file to write, by convention ending in ".npz"; written whole
        under a temporary name, then renamed.
    model_config: the config `make_model` built the model from.
    params: the model's state, e.g. from `nnx.split(model)`.
  """
  archive.write(path, _plain_config(model_config),
                _flatten(nnx.to_pure_dict(params)))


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
  arrays, config = archive.read(path)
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


def leaf_names(state: nnx.State) -> list[str]:
  """The file's names ("/"-joined state paths, as `save_params` writes
  them) of `state`'s leaves, in `jax.tree.leaves(state)` order."""
  paths, _ = jax.tree_util.tree_flatten_with_path(state)
  return ["/".join(str(key.key) for key in path
                   if isinstance(key, jax.tree_util.DictKey))
          for path, _ in paths]
