"""Host-side evaluation of a query function over many points, chunk by chunk.

A query function maps points `(c, 3)` (or `(b, c, 3)`, a leading batch of
shapes) to any pytree of per-point arrays, leaves `(c, ...)` (or
`(b, c, ...)`). Calling it on chunks of one fixed size `c`, the last one
padded by repeating its final point, lets a jitted function compile once
however many points a call has; outputs come back to the host chunk by
chunk, so device memory holds one chunk and host memory the result.

Bind model parameters by closure over a *jitted* function of them, e.g.
`lambda p: occupancy.logits(params, field, p)`, so they stay arguments of
the compiled function instead of constants baked into it.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

DEFAULT_CHUNK_SIZE = 65536


def check_chunk_size(chunk_size: int) -> None:
  """Raises ValueError unless `chunk_size` is a positive integer."""
  if not isinstance(chunk_size, int | np.integer) or chunk_size < 1:
    raise ValueError(f"chunk_size must be a positive integer, got "
                     f"{chunk_size!r}")


def _allocate(result, point_axis: int, num_points: int, chunk_size: int):
  """Host buffers for the whole output, shaped like one chunk's result."""
  def one(leaf):
    # Shape and dtype only: reading them does not wait for the device.
    shape = list(np.shape(leaf))
    if len(shape) <= point_axis or shape[point_axis] != chunk_size:
      raise ValueError(
        f"fn must return per-point arrays with {chunk_size} points on axis "
        f"{point_axis}, got a leaf of shape {tuple(shape)}")
    shape[point_axis] = num_points
    dtype = leaf.dtype if hasattr(leaf, "dtype") else np.asarray(leaf).dtype
    return np.empty(shape, dtype)

  return jax.tree.map(one, result)


def _store(buffers, result, point_axis: int, start: int) -> None:
  """Copies one chunk's result into the buffers, dropping padded points."""
  def one(buffer, leaf):
    stop = min(start + leaf.shape[point_axis], buffer.shape[point_axis])
    index = (slice(None),) * point_axis + (slice(start, stop),)
    buffer[index] = np.asarray(leaf)[(slice(None),) * point_axis
                                     + (slice(0, stop - start),)]

  jax.tree.map(one, buffers, jax.device_get(result))


def map_chunks(fn: Callable, make_chunk: Callable[[int], np.ndarray],
               num_points: int, chunk_size: int, point_axis: int):
  """Evaluates `fn` on generated chunks and gathers the per-point outputs.

  The next chunk is dispatched before the previous one is copied back, so
  host work (making points, copying) overlaps the device's.

  Args:
    fn: query function of one chunk of points.
    make_chunk: `start -> points` of the chunk `[start, start + chunk_size)`,
      already padded to `chunk_size` points.
    num_points: total number of (unpadded) points, `>= 1`.
    chunk_size: points per call of `fn`.
    point_axis: the points axis of the chunks and of every output leaf.

  Returns:
    The pytree of `fn`, each leaf with `num_points` along `point_axis`, as
    numpy arrays.
  """
  check_chunk_size(chunk_size)
  if num_points < 1:
    raise ValueError(f"num_points must be positive, got {num_points}")
  buffers, pending = None, None
  for start in range(0, num_points, chunk_size):
    result = fn(make_chunk(start))
    if pending is not None:
      _store(buffers, pending[1], point_axis, pending[0])
    if buffers is None:
      buffers = _allocate(result, point_axis, num_points, chunk_size)
    pending = (start, result)
  _store(buffers, pending[1], point_axis, pending[0])
  return buffers


def query_in_chunks(fn: Callable, points, chunk_size: int =
                    DEFAULT_CHUNK_SIZE):
  """Evaluates a query function on any number of points in fixed chunks.

  Args:
    fn: `(c, 3) -> pytree of (c, ...)` or `(b, c, 3) -> pytree of
      (b, c, ...)`, `c = chunk_size`; usually jitted.
    points: `(m, 3)` or `(b, m, 3)` query points, `m >= 1`; cast to
      float32.
    chunk_size: points per call; the last chunk is padded by repeating its
      final point (edge mode) so every call has the same shape.

  Returns:
    `fn`'s pytree with `m` points per leaf, as numpy arrays.
  """
  points = np.asarray(points, dtype=np.float32)
  if points.ndim not in (2, 3) or points.shape[-1] != 3:
    raise ValueError(f"points: expected (m, 3) or (b, m, 3), got shape "
                     f"{points.shape}")
  point_axis = points.ndim - 2
  num_points = points.shape[point_axis]
  if num_points == 0:
    raise ValueError("points: need at least one point, got none")
  check_chunk_size(chunk_size)

  def make_chunk(start: int) -> np.ndarray:
    index = np.minimum(np.arange(start, start + chunk_size), num_points - 1)
    return np.take(points, index, axis=point_axis)

  return map_chunks(fn, make_chunk, num_points, chunk_size, point_axis)
