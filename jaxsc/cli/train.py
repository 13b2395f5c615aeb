"""`jaxsc train`: train a model from a config file.

  jaxsc train --config=experiments/configs/tiny.py --workdir=/tmp/tiny
  jaxsc train --config=experiments/configs/cpu_binary.py --workdir=runs/b \
      --config.train.num_steps=20000

`--config.<key>=<value>` overrides any key of the file; unknown keys and
values of the wrong type are errors. A workdir that holds a checkpoint is
resumed. For several hosts, start one process per host with the same
`--coordinator_address` and `--num_processes` and its own `--process_id`.
"""

from __future__ import annotations

import sys

from absl import app, flags, logging
from ml_collections import config_flags

_CONFIG = config_flags.DEFINE_config_file(
  "config", None, "training config file, e.g. experiments/configs/tiny.py",
  lock_config=True)
_WORKDIR = flags.DEFINE_string(
  "workdir", None, "run directory: checkpoints, logs, exported params")
_COORDINATOR = flags.DEFINE_string(
  "coordinator_address", None, "host:port of process 0 (multi-host only)")
_NUM_PROCESSES = flags.DEFINE_integer(
  "num_processes", 1, "number of processes (hosts) of the run")
_PROCESS_ID = flags.DEFINE_integer("process_id", 0, "this process's index")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv: list[str]) -> None:
  """Checks the config, joins the hosts, trains."""
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  if not flags.FLAGS["verbosity"].present:
    # orbax logs every save at INFO; the progress line says what matters.
    logging.set_verbosity(logging.WARNING)
  # Imported here so that `--help` and config errors come before JAX starts.
  from jaxsc.train import config as config_lib

  config = _CONFIG.value
  try:
    config_lib.validate(config)
  except config_lib.ConfigError as e:
    print(f"jaxsc train: bad config: {e}", file=sys.stderr)
    sys.exit(2)
  from jaxsc.train import loop, parallel

  parallel.initialize_distributed(_COORDINATOR.value, _NUM_PROCESSES.value,
                                  _PROCESS_ID.value)
  loop.train_and_evaluate(config, _WORKDIR.value)


def run(argv: list[str]) -> None:
  """Entry point used by the `jaxsc` dispatcher."""
  app.run(main, argv=argv)


if __name__ == "__main__":
  run(sys.argv)
