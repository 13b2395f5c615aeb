"""Reading and checking training configs (with `cli/`, the only reader).

A config is an `ml_collections.ConfigDict` built by `get_config(arg=None)`
of a module of `jaxsc.configs` (named: `tiny`, `cpu_fast`, ...) or of a
config file anywhere (`path/to/file.py`), on top of `jaxsc.configs.default`.
`validate` checks it against that default's keys and types and against the
values a run can take, so a bad config fails before any model is built,
with the key named.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
from collections.abc import Mapping
from typing import Any

import ml_collections

CONFIG_DIR = os.path.normpath(
  os.path.join(os.path.dirname(__file__), "..", "configs"))
DATA_SOURCES = ("views", "synthetic")
PROTOCOLS = ("novel_view", "novel_instance")
VOXEL_TARGETS = ("nearest", "queries")
# Sections whose keys the model factory checks itself.
_OPEN_SECTIONS = ("model.sizes",)


class ConfigError(ValueError):
  """A config that no run can use."""


def config_names() -> tuple[str, ...]:
  """The configs packaged in `jaxsc.configs`, by name."""
  return tuple(sorted(
    name[:-3] for name in os.listdir(CONFIG_DIR)
    if name.endswith(".py") and not name.startswith("_")))


def _load_module(path: str):
  """A config module: a name of `jaxsc.configs` or a file's path.

  Packaged configs import each other as `jaxsc.configs.<name>`, so they
  load the same from a source tree and from an installed wheel.
  """
  if path in config_names():
    return importlib.import_module(f"jaxsc.configs.{path}")
  if not os.path.isfile(path):
    raise ConfigError(f"config {path!r} does not exist (no such file and no "
                      f"packaged config of that name; known: "
                      f"{', '.join(config_names())})")
  name = "jaxsc_config_" + os.path.splitext(os.path.basename(path))[0]
  spec = importlib.util.spec_from_file_location(name, path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


def build_config(path: str) -> ml_collections.ConfigDict:
  """Builds and locks a config, before overrides and checks (`jaxsc train`
  types its `--config.*` overrides by it).

  Args:
    path: as `load_config`'s.

  Raises:
    ConfigError: no such config, or `get_config` refused its argument.
  """
  file, _, arg = path.partition(":")
  module = _load_module(file)
  try:
    config = module.get_config(arg or None)
  except ValueError as e:  # e.g. default.parse_arg: an unknown argument
    raise ConfigError(f"config {path!r}: {e}") from e
  config.lock()
  return config


def load_config(path: str, overrides: Mapping[str, Any] | None = None
                ) -> ml_collections.ConfigDict:
  """Builds, locks, overrides and validates a config.

  Args:
    path: a packaged config's name or a `file.py`, optionally followed by
      `:arg` (the arg goes to `get_config`), e.g. `tiny:trinary=true`.
    overrides: `{"train.batch_size": 8, ...}`; an unknown key or a value of
      the wrong type raises.

  Returns:
    The locked config.

  Raises:
    ConfigError: on any problem, naming the key.
  """
  config = build_config(path)
  try:
    config.update_from_flattened_dict(dict(overrides or {}))
  except (KeyError, TypeError) as e:
    raise ConfigError(f"bad override in {dict(overrides)}: {e}") from e
  validate(config)
  return config


def default_config() -> ml_collections.ConfigDict:
  """The shared defaults: `jaxsc.configs.default.get_config()`."""
  return _load_module("default").get_config()


def _leaves(config, prefix: str = "") -> dict[str, Any]:
  """`{"a.b": value}` of a nested ConfigDict, open sections kept whole."""
  out = {}
  for key, value in config.items():
    name = f"{prefix}{key}"
    if (isinstance(value, ml_collections.ConfigDict)
        and name not in _OPEN_SECTIONS):
      out.update(_leaves(value, name + "."))
    else:
      out[name] = value
  return out


def _type_ok(value: Any, reference: Any) -> bool:
  """Same type as the default, an int where a float is expected, or unset."""
  if reference is None or value is None:
    return True
  if isinstance(reference, float) and isinstance(value, int):
    return not isinstance(value, bool)
  if isinstance(reference, ml_collections.ConfigDict):
    return isinstance(value, ml_collections.ConfigDict | Mapping)
  return type(value) is type(reference)


def check_keys(config: ml_collections.ConfigDict,
               defaults: ml_collections.ConfigDict) -> None:
  """Every key of `config` exists in `defaults`, with the same type.

  Raises:
    ConfigError: naming unknown keys, missing keys or wrong types.
  """
  given, known = _leaves(config), _leaves(defaults)
  unknown = sorted(set(given) - set(known))
  if unknown:
    raise ConfigError(f"unknown config keys {unknown} (misspelt? the keys "
                      f"are those of jaxsc/configs/default.py)")
  missing = sorted(set(known) - set(given))
  if missing:
    raise ConfigError(f"config lacks keys {missing}; build it on "
                      "jaxsc/configs/default.py")
  for name, value in given.items():
    if not _type_ok(value, known[name]):
      raise ConfigError(f"config.{name} = {value!r} should be a "
                        f"{type(known[name]).__name__}")


def _require(ok: bool, message: str) -> None:
  if not ok:
    raise ConfigError(message)


def _check_values(config: ml_collections.ConfigDict) -> None:
  """Ranges and choices of the values a run reads."""
  t, e, d = config.train, config.eval, config.data
  for name in ("batch_size", "num_steps", "log_every", "checkpoint_every",
               "keep_checkpoints", "lr_reference_batch", "microbatches"):
    _require(t[name] >= 1, f"config.train.{name} must be >= 1, got "
             f"{t[name]}")
  _require(t.batch_size % t.microbatches == 0, f"config.train.batch_size "
           f"{t.batch_size} must be divisible by config.train.microbatches "
           f"{t.microbatches}")
  _require(t.learning_rate > 0, "config.train.learning_rate must be > 0")
  _require(t.schedule in ("constant", "cosine"),
           f"config.train.schedule must be 'constant' or 'cosine', got "
           f"{t.schedule!r}")
  _require(0 <= t.warmup_steps < max(t.num_steps, 1),
           "config.train.warmup_steps must lie in [0, num_steps)")
  _require(t.weight_decay >= 0, "config.train.weight_decay must be >= 0")
  _require(0 <= t.ema_decay < 1, f"config.train.ema_decay must lie in "
           f"[0, 1), got {t.ema_decay}")
  _require(0 <= t.b1 < 1 and 0 <= t.b2 < 1, "config.train.b1/b2 in [0, 1)")
  for name in ("every", "num_views", "early_stopping_patience"):
    _require(e[name] >= 0, f"config.eval.{name} must be >= 0")
  _require(e.batch_size >= 1 and e.num_queries >= 1,
           "config.eval.batch_size and num_queries must be >= 1")
  for name in ("threshold", "uncertain_threshold"):
    _require(0 < e[name] < 1, f"config.eval.{name} must lie in (0, 1), got "
             f"{e[name]}")
  _require(config.model.num_classes in (1, 3),
           f"config.model.num_classes must be 1 or 3, got "
           f"{config.model.num_classes}")
  _require(config.num_devices is None or config.num_devices >= 1,
           "config.num_devices must be >= 1 or None (all devices)")
  _require(d.source in DATA_SOURCES, f"config.data.source must be one of "
           f"{DATA_SOURCES}, got {d.source!r}")
  _require(d.num_points >= 1 and d.num_queries >= 1,
           "config.data.num_points and num_queries must be >= 1")
  _require(d.synthetic_shapes >= 1, "config.data.synthetic_shapes >= 1")
  _require(d.read_threads >= 1 and d.num_workers >= 0,
           "config.data.read_threads >= 1 and num_workers >= 0")
  _require(d.protocol in PROTOCOLS, f"config.data.protocol must be one of "
           f"{PROTOCOLS}, got {d.protocol!r}")
  query_kinds(config)
  _require(0 <= d.handle_queries < 1, f"config.data.handle_queries must lie "
           f"in [0, 1), got {d.handle_queries}")
  _require(0 <= d.stretch <= 1, f"config.data.stretch must lie in [0, 1], "
           f"got {d.stretch}")
  _require(t.box_jitter >= 0, "config.train.box_jitter must be >= 0")
  _require(t.voxel_targets in VOXEL_TARGETS, f"config.train.voxel_targets "
           f"must be one of {VOXEL_TARGETS}, got {t.voxel_targets!r}")
  if config.model.arch == "vae":
    _require(bool(t.flow_params), "config.train.flow_params is empty; the "
             "VAE needs its box flow: train the realnvp config "
             "and pass --config.train.flow_params=<its workdir>/"
             "model_best.npz")
    _require(os.path.isfile(t.flow_params), f"config.train.flow_params "
             f"{t.flow_params!r} does not exist")
  if t.init_from:
    init_model_path(config)
  _require(bool(t.init_from) or not t.init_new_head,
           "config.train.init_new_head needs config.train.init_from")
  if d.source == "views":
    directories = training_directories(config)
    _check_dataset(directories[0], "config.data.directory")
    for directory in directories[1:]:
      _check_dataset(directory, "config.data.extra_directories")


def init_model_path(config) -> str:
  """The file `config.train.init_from` names: a committed model's or the
  path itself; ConfigError if there is none."""
  # Imported here: the committed models' table lives with inference.
  from jaxsc.completion import model as completion_model
  from jaxsc.io.errors import InputError

  try:
    return str(completion_model.model_path(config.train.init_from))
  except InputError as e:
    raise ConfigError(f"config.train.init_from: {e}") from None


def training_directories(config) -> tuple[str, ...]:
  """`config.data.directory` and its `extra_directories`, in order."""
  extra = [d.strip() for d in config.data.extra_directories.split(",")]
  return (config.data.directory, *(d for d in extra if d))


def _check_dataset(directory: str, name: str) -> None:
  """A complete dataset written by `jaxsc data` is at `directory`, which
  the config option `name` gave."""
  _require(bool(directory), f"{name} is empty; set it to a "
           "dataset written by `jaxsc data` (or use source synthetic)")
  _require(os.path.isdir(directory), f"{name} {directory!r} does not exist")
  # Imported here: the dataset reader is only needed for source "views".
  from jaxsc.data import dataset

  try:
    dataset.read_manifest(directory)
  except dataset.DatasetError as e:
    raise ConfigError(f"{name}: {e}") from e


def query_kinds(config) -> tuple[int, ...]:
  """The `QueryKind`s that `config.data.query_kinds` names, e.g.
  "uniform,surface"."""
  from jaxsc.data.queries import QueryKind

  known = {kind.name.lower(): kind for kind in QueryKind}
  names = [n.strip() for n in config.data.query_kinds.split(",")]
  unknown = [n for n in names if n not in known]
  _require(not unknown, f"config.data.query_kinds: unknown {unknown}; "
           f"allowed: {sorted(known)}")
  return tuple(int(known[n]) for n in names)


def validate(config: ml_collections.ConfigDict,
             defaults: ml_collections.ConfigDict | None = None) -> None:
  """Checks keys, types and values; raises ConfigError naming the key.

  Args:
    config: the config of a run.
    defaults: the schema; `jaxsc.configs.default` if None.
  """
  check_keys(config, default_config() if defaults is None else defaults)
  _check_values(config)
