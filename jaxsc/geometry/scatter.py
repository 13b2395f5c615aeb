"""Masked reductions of per-point values into cells, and the way back.

Values are `(b, n, c)` per point, `index` is `(b, n)` flat cell indices in
`[0, cells)` (`jaxsc.geometry.coords.flat_cell_index`) and `mask` is `(b, n)`
bool, True for real points. Padded points (mask False) are routed into one
extra discarded segment, so they change no cell; cells without a real point
hold 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _segments(index: jax.Array, mask: jax.Array, cells: int) -> jax.Array:
  """`(b * n,)` segment ids over all batches; padded points get the last."""
  if index.shape != mask.shape or index.ndim != 2:
    raise ValueError(f"index {index.shape} and mask {mask.shape} must both "
                     "be (b, n)")
  b = index.shape[0]
  offset = (jnp.arange(b, dtype=jnp.int32) * cells)[:, None]
  return jnp.where(mask, index + offset, b * cells).reshape(-1)


def _check_values(values: jax.Array, index: jax.Array) -> None:
  """Raises unless values are `(b, n, c)` over the `(b, n)` index."""
  if values.ndim != 3 or values.shape[:2] != index.shape:
    raise ValueError(f"values must be (b, n, c) over index {index.shape}, "
                     f"got {values.shape}")


def count_points(index: jax.Array, mask: jax.Array, cells: int) -> jax.Array:
  """Real points per cell.

  Args:
    index: `(b, n)` int flat cell indices.
    mask: `(b, n)` bool, True for real points.
    cells: number of cells.

  Returns:
    `(b, cells)` float32 counts.
  """
  ones = jnp.ones((*index.shape, 1), jnp.float32)
  return _reduce_cells(jax.ops.segment_sum, ones, index, mask, cells)[..., 0]


def _reduce_cells(reduce, values: jax.Array, index: jax.Array,
                  mask: jax.Array, cells: int) -> jax.Array:
  """`(b, cells, c)` segment reduction of `(b, n, c)` values by cell; padded
  points go to a spill segment that is dropped."""
  _check_values(values, index)
  b, _, c = values.shape
  segment = _segments(index, mask, cells)
  out = reduce(values.reshape(-1, c), segment, num_segments=b * cells + 1)
  return out[:-1].reshape(b, cells, c)


def scatter_mean(values: jax.Array, index: jax.Array, mask: jax.Array,
                 cells: int) -> jax.Array:
  """Mean of the real points' values in each cell, 0 in empty cells.

  Args:
    values: `(b, n, c)` per-point values.
    index: `(b, n)` int flat cell indices in `[0, cells)`.
    mask: `(b, n)` bool, True for real points.
    cells: number of cells.

  Returns:
    `(b, cells, c)` cell means.
  """
  total = _reduce_cells(jax.ops.segment_sum, values, index, mask, cells)
  counts = count_points(index, mask, cells)
  return total / jnp.maximum(counts, 1.0)[..., None]


def scatter_max(values: jax.Array, index: jax.Array, mask: jax.Array,
                cells: int) -> jax.Array:
  """Channel-wise max of the real points' values in each cell, 0 if empty.

  Args:
    values: `(b, n, c)` per-point values.
    index: `(b, n)` int flat cell indices in `[0, cells)`.
    mask: `(b, n)` bool, True for real points.
    cells: number of cells.

  Returns:
    `(b, cells, c)` cell maxima.
  """
  top = _reduce_cells(jax.ops.segment_max, values, index, mask, cells)
  # segment_max leaves -inf in empty cells; 0 keeps every value finite.
  return jnp.where(jnp.isneginf(top), 0.0, top)


def gather_cells(cell_values: jax.Array, index: jax.Array) -> jax.Array:
  """Each point's cell value.

  Args:
    cell_values: `(b, cells, c)` values per cell.
    index: `(b, n)` int flat cell indices in `[0, cells)`.

  Returns:
    `(b, n, c)` the value of each point's cell.
  """
  if cell_values.ndim != 3 or cell_values.shape[0] != index.shape[0]:
    raise ValueError(f"cell_values {cell_values.shape} must be (b, cells, c) "
                     f"over index {index.shape}")
  return jnp.take_along_axis(cell_values, index[..., None], axis=1,
                             mode="clip")
