"""Data parallelism over a `jax.sharding` mesh, on one host or many.

One mesh axis, "data": parameters and optimizer state are replicated, every
batch is split along its leading axis. The step is plain `jax.jit` with these
shardings, so XLA inserts the gradient all-reduce; the same code runs on one
CPU, on forced host devices, on a GPU box or across hosts.
"""

from __future__ import annotations

import jax
import numpy as np
from absl import logging
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"


def initialize_distributed(coordinator_address: str | None,
                           num_processes: int, process_id: int) -> None:
  """Joins a multi-host run; a no-op for a single process.

  Must run before any other JAX call touches a device.

  Args:
    coordinator_address: `host:port` of process 0; None lets JAX detect a
      cluster (SLURM, TPU pods) from the environment.
    num_processes: processes in the run; 1 means single-host, nothing to do.
    process_id: this process, in `[0, num_processes)`.

  Raises:
    ValueError: on an inconsistent process count or id.
  """
  if num_processes < 1:
    raise ValueError(f"num_processes must be >= 1, got {num_processes}")
  if num_processes == 1:
    return
  if not 0 <= process_id < num_processes:
    raise ValueError(f"process_id must be in [0, {num_processes}), got "
                     f"{process_id}")
  jax.distributed.initialize(coordinator_address=coordinator_address,
                             num_processes=num_processes,
                             process_id=process_id)
  logging.info("process %d of %d, %d local / %d global devices",
               jax.process_index(), jax.process_count(),
               jax.local_device_count(), jax.device_count())


def make_mesh(num_devices: int | None = None) -> Mesh:
  """A one-axis "data" mesh over the first `num_devices` global devices.

  Args:
    num_devices: devices to use; None takes all of them.

  Returns:
    The mesh. Its axis is `Auto`, so shardings inside the model are left to
    the compiler (the model code is written without sharding annotations).
  """
  devices = jax.devices()
  count = len(devices) if num_devices is None else num_devices
  if not 1 <= count <= len(devices):
    raise ValueError(f"num_devices must be in [1, {len(devices)}], got "
                     f"{num_devices}")
  return jax.make_mesh((count,), (DATA_AXIS,),
                       axis_types=(AxisType.Auto,), devices=devices[:count])


def replicated(mesh: Mesh) -> NamedSharding:
  """The sharding of parameters and optimizer state: a copy per device."""
  return NamedSharding(mesh, PartitionSpec())


def batch_sharding(mesh: Mesh) -> NamedSharding:
  """The sharding of batches: the leading axis split over "data"."""
  return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def local_batch_size(global_batch_size: int, mesh: Mesh) -> int:
  """This process's share of a global batch.

  Args:
    global_batch_size: examples per step over all hosts.
    mesh: the data mesh.

  Returns:
    `global_batch_size / process_count`.

  Raises:
    ValueError: if the batch does not split evenly over the devices.
  """
  devices = mesh.devices.size
  if global_batch_size % devices:
    raise ValueError(f"batch size {global_batch_size} must be divisible by "
                     f"the {devices} devices of the data mesh")
  return global_batch_size // jax.process_count()


def shard_batch(batch, mesh: Mesh):
  """Assembles global, batch-sharded arrays from this process's numpy batch.

  Args:
    batch: a pytree of host arrays, each `(b_local, ...)`.
    mesh: the data mesh.

  Returns:
    The same pytree of `jax.Array`s, each `(b_local * processes, ...)`,
    sharded along axis 0.
  """
  sharding = batch_sharding(mesh)
  return jax.tree.map(
    lambda x: jax.make_array_from_process_local_data(sharding,
                                                     np.asarray(x)),
    batch)


def replicate(tree, mesh: Mesh):
  """Places a pytree of arrays on every device of the mesh.

  Across processes every process passes the same values (the same seed
  made them), and each places its copy on its own devices: `device_put`
  cannot reach another host's devices.
  """
  sharding = replicated(mesh)
  if jax.process_count() == 1:
    return jax.device_put(tree, sharding)
  return jax.tree.map(
    lambda x: jax.make_array_from_process_local_data(sharding, x), tree)
