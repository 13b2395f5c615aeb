r"""`jaxsc train`: train a model from a config.

  jaxsc train --config=tiny --workdir=/tmp/tiny
  jaxsc train --config=tiny:trinary=true -o /tmp/tiny3 \
      --config.train.num_steps=50
  jaxsc train --config=cpu_fast --workdir=runs/trinary \
      --config.data.directory=data/mugs --config.model.num_classes=3
  jaxsc train --config=my_config.py --workdir=runs/mine

`--config=NAME|FILE[:arg]` names a config of `jaxsc.configs` (listed below)
or a config file, with an optional argument for its `get_config`.
`--config.<key>=<value>` overrides any key (bool, int, float, string, or a
tuple as `1,2,3`); an unknown key or a value of the wrong type is a usage
error. A workdir that holds a checkpoint is resumed; it ends up with
checkpoints/, metrics.jsonl, tensorboard/, model_best.npz and
model_last.npz. For several hosts (or GPUs), start one process per host
with the same `--coordinator_address` and `--num_processes` and its own
`--process_id`, or `--scheduler` under SLURM or Open MPI: each reads only
its share of every global batch, and the run equals one process with the
same `--config.train.batch_size` (docs/distributed.md).

Exit status: 0 when the run finished, 1 if its checkpoint is unusable or
the loss stopped being finite, 2 for a usage error (a bad config
included).
"""

from __future__ import annotations

import ast
import contextlib
import difflib
import os
import sys
import textwrap
from typing import Any

import ml_collections
from absl import app

from jaxsc.cli import command, processes
from jaxsc.train import config as config_lib

# The help lists the configs the installed package holds (`default` only
# holds the keys the others build on).
COMMAND = command.Command(
  "train", __doc__.rstrip() + "\n\n" + textwrap.fill(
    "Packaged configs: " + ", ".join(
      n for n in config_lib.config_names() if n != "default") + ".", 76),
  overrides="config")
_CONFIG = COMMAND.define(
  "string", "config", None, "a packaged config's name (tiny, cpu_fast, ...) "
  "or a config file, optionally :arg", required=True)
# The run directory keeps its Flax name (the configs, the multi-host
# instructions and every run script say --workdir); -o/--output reach it
# too, as in the other commands that write.
_WORKDIR = COMMAND.define(
  "string", "workdir", None, "run directory: checkpoints, logs, exported "
  "params; resumed if it holds a checkpoint", short_name="o",
  required=True)
COMMAND.alias("output", "workdir")
PROCESSES = processes.define_flags(COMMAND)

_TRUE, _FALSE = ("true", "yes", "1"), ("false", "no", "0")
_KINDS = {bool: "a bool (true or false)", int: "an integer", float: "a number",
          tuple: "a tuple (1,2,3)"}


def _field(config: ml_collections.ConfigDict, key: str):
  """`(parent ConfigDict, leaf name)` of a dotted key, or a usage error
  naming the key (with the nearest existing one)."""
  node, parts = config, key.split(".")
  for depth, part in enumerate(parts):
    if not isinstance(node, ml_collections.ConfigDict) or part not in node:
      known = [".".join(parts[:depth] + [k]) for k in
               (node.keys() if isinstance(node, ml_collections.ConfigDict)
                else [])]
      near = difflib.get_close_matches(key, known, n=1)
      hint = f" (did you mean {near[0]}?)" if near else ""
      raise app.UsageError(f"--config.{key}: no such config key{hint}")
    if depth < len(parts) - 1:
      node = node[part]
  if isinstance(node[parts[-1]], ml_collections.ConfigDict):
    raise app.UsageError(f"--config.{key} is a section; set its keys, e.g. "
                         f"--config.{key}.{next(iter(node[parts[-1]]), 'x')}"
                         "=VALUE")
  return node, parts[-1]


def _scalar(text: str, kind: type) -> Any:
  """`text` as a bool, int, float or str; ValueError if it is none."""
  if kind is bool:
    if text.lower() not in _TRUE + _FALSE:
      raise ValueError
    return text.lower() in _TRUE
  if kind in (int, float, str):
    return kind(text)
  # An unset key without a placeholder type takes any literal, else text.
  try:
    return ast.literal_eval(text)
  except (ValueError, SyntaxError):
    return text


def parse_override(config: ml_collections.ConfigDict, key: str,
                   text: str) -> Any:
  """The value of `--config.<key>=<text>`, typed like the key in `config`.

  Args:
    config: the config the override applies to.
    key: dotted, e.g. "train.num_steps".
    text: as given; a tuple as `1,2,3` or `(1, 2, 3)`, `none` for a key
      that may be unset.

  Returns:
    The bool, int, float, string or tuple.

  Raises:
    app.UsageError: an unknown key or a value of another type, naming the
      key.
  """
  parent, leaf = _field(config, key)
  current, kind = parent[leaf], parent.get_ref(leaf).get_type()
  if text.lower() == "none" and current is None:
    return None
  try:
    if kind is tuple:
      items = [t.strip() for t in text.strip().strip("()[]").split(",")]
      element = type(current[0]) if current else str
      return tuple(_scalar(t, element) for t in items if t)
    return _scalar(text, kind)
  except ValueError:
    raise app.UsageError(f"--config.{key}={text}: not "
                         f"{_KINDS.get(kind, kind.__name__)}") from None


@contextlib.contextmanager
def _silenced_stderr(quiet: bool):
  """Sends file descriptor 2 to /dev/null while training, with --quiet.

  The loop prints its progress to the stderr stream it bound at import, so
  only the descriptor silences it; errors print after it is restored.
  """
  if not quiet:
    yield
    return
  sys.stderr.flush()
  saved = os.dup(2)
  try:
    with open(os.devnull, "w") as null:
      os.dup2(null.fileno(), 2)
    yield
  finally:
    sys.stderr.flush()
    os.dup2(saved, 2)
    os.close(saved)


def load(name: str, overrides: dict[str, str]) -> ml_collections.ConfigDict:
  """The config `--config=name` with the `--config.*` overrides, checked.

  Raises:
    app.UsageError: a missing or bad config, an unknown key or a value of
      the wrong type, naming it.
  """
  try:
    base = config_lib.build_config(name)
    typed = {key: parse_override(base, key, text)
             for key, text in overrides.items()}
    return config_lib.load_config(name, typed)
  except config_lib.ConfigError as err:
    raise app.UsageError(f"bad config: {err}") from None


def main(argv: list[str]) -> int:
  """Checks the config, joins the hosts, trains; returns the exit status."""
  del argv  # no positional arguments (the builder checks)
  config = load(_CONFIG.value, COMMAND.overrides)
  # Imported here: --help and config errors come before JAX starts.
  from jaxsc.train import checkpoint, loop

  processes.initialize(PROCESSES)
  try:
    with _silenced_stderr(COMMAND.quiet.value):
      loop.train_and_evaluate(config, _WORKDIR.value)
  except (checkpoint.CheckpointError, loop.NonFiniteLossError) as err:
    print(f"error: {err}", file=sys.stderr)
    return 1
  except config_lib.ConfigError as err:
    # What only the built run can check: the devices, the files it names.
    raise app.UsageError(f"bad config: {err}") from None
  return 0


def run(argv: list[str]) -> None:
  """Entry point used by `jaxsc.cli.main`."""
  COMMAND.run(main, argv)


if __name__ == "__main__":
  run([COMMAND.program] + sys.argv[1:])
