"""Several processes on one job: the flags and the few steps they share.

`jaxsc train` and `jaxsc complete` take the same three flags (or
`--scheduler`, where a cluster scheduler such as SLURM or Open MPI started the
processes and `jax.distributed.initialize` reads them from the
environment). Training runs one SPMD program over every process's devices;
completion gives each process its own share of the inputs and joins them
only at the end, where process 0 writes the merged summary.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TypeVar

from absl import app, flags

T = TypeVar("T")


@dataclasses.dataclass(frozen=True)
class ProcessFlags:
  """The multi-process flags of a command (`define_flags`)."""

  coordinator_address: flags.FlagHolder
  num_processes: flags.FlagHolder
  process_id: flags.FlagHolder
  scheduler: flags.FlagHolder


def define_flags(command) -> ProcessFlags:
  """Defines `--coordinator_address --num_processes --process_id
  --scheduler` on a `command.Command`."""
  define = command.define
  return ProcessFlags(
    coordinator_address=define(
      "string", "coordinator_address", None,
      "host:port of process 0, reachable from every process (with "
      "--num_processes > 1)"),
    num_processes=define("integer", "num_processes", 1,
                         "processes (hosts, or one per GPU) of the job",
                         lower_bound=1),
    process_id=define("integer", "process_id", 0,
                      "this process's index, in [0, --num_processes)",
                      lower_bound=0),
    scheduler=define("bool", "scheduler", False,
                   "join the processes a cluster scheduler started "
                   "(SLURM, Open MPI, Kubernetes, TPU pods): JAX reads "
                   "their count, ids and coordinator from the "
                   "environment"))


def initialize(process_flags: ProcessFlags) -> None:
  """Joins the job's other processes; nothing for a single process.

  Must run before any JAX call touches a device.

  Raises:
    app.UsageError: on flags that do not describe a job.
  """
  from jaxsc.train import parallel

  count = process_flags.num_processes.value
  if process_flags.scheduler.value:
    if process_flags.num_processes.present or (
        process_flags.process_id.present):
      raise app.UsageError("--scheduler reads the processes from the "
                           "environment: leave out --num_processes and "
                           "--process_id")
    import jax

    jax.distributed.initialize(
      coordinator_address=process_flags.coordinator_address.value)
    return
  if count > 1 and process_flags.coordinator_address.value is None:
    raise app.UsageError(f"--num_processes={count}: give every process the "
                         "same --coordinator_address host:port (or "
                         "--scheduler under SLURM or Open MPI)")
  try:
    parallel.initialize_distributed(process_flags.coordinator_address.value,
                                    count, process_flags.process_id.value)
  except ValueError as err:
    raise app.UsageError(str(err)) from None


def share(items: Sequence[T], index: int, count: int) -> list[T]:
  """Process `index`'s share of `items`: every `count`-th one from
  `index`, so that neighbours (often alike in cost) spread evenly."""
  return list(items[index::count])


def barrier(name: str) -> None:
  """Waits until every process of the job has reached `name`."""
  import jax
  from jax.experimental import multihost_utils

  if jax.process_count() > 1:
    multihost_utils.sync_global_devices(name)
