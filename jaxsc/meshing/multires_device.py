"""Multiresolution evaluation as one device program.

`multiresolution.evaluate_multires` refines level by level on the host
(numpy masks, index lists, one device round trip per chunk). Here the
same refinement runs in `jax.numpy` under one `jax.jit`, so a batch waits
on the host once, at the end:

  * the refinement test, the dilation, the trilinear upsampling and the
    new-point mask of every level are fixed-shape array ops on the
    level's lattice (the static index and weight tables of
    `multiresolution`, computed once per plan);
  * each level compacts its points to evaluate into a fixed-capacity
    buffer of flat lattice indices per shape (a running count and a
    scatter, as `jnp.nonzero(size=...)` but cheaper to compile) and
    evaluates them chunk by chunk in a `lax.fori_loop` whose trip count
    is the widest shape's count, so the query function runs on as many
    chunks as on the host, not on the whole capacity;
  * the values are scattered into the level's flat lattice.

The capacity is static, so a level with more points than it holds cannot
evaluate them all: the program counts every level's points per shape and
`overflowed` tells the host, which reruns the batch another way (the host
path or a larger capacity); points are never dropped silently.

Capacities are a *measured* bound, not the worst case: a level holds
`capacity` times its worst case (every new lattice point), rounded up to
whole chunks. The committed trinary model's fields on four mug views at
128^3 open at most 6.5 % of a level's new points (the occupied field's
first finer level; 2.7 to 5.4 % elsewhere), so the default of a quarter
leaves about four times that, for 8 bytes per slot and shape, less than
the level's values take. Coarse plans (a 16^3 base, dilation 2) and
random-weight models open more and fall back. `capacity=1.0` is the
worst case and never overflows.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxsc.meshing import chunks, multiresolution
from jaxsc.meshing.grid import VoxelGrid

# Fraction of a level's worst case each level's buffer holds (docstring).
CAPACITY_FRACTION = 0.25


@dataclasses.dataclass(frozen=True)
class _Step:
  """Static tables of one refinement step, coarse lattice -> fine."""

  left: np.ndarray         # (m,) coarse interval of each fine position
  weight: np.ndarray       # (m,) float32 weight towards its right end
  c0: np.ndarray           # (m,) first coarse cell containing it
  c1: np.ndarray           # (m,) second (== c0 inside a cell)
  old: np.ndarray          # (m,) bool: also a coarse lattice position
  old_index: np.ndarray    # (m,) its coarse index (0 where not old)
  coords: np.ndarray       # (m,) float32 coordinates of the fine lattice
  capacity: int            # points per shape the step's buffer holds


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
  """Everything static about a refinement: lattices, tables, capacities.

  Build with `make_plan`; equal arguments give the same (cached) plan, so
  jitted programs keyed on it compile once.

  Attributes:
    resolution: final voxels per axis `r`.
    base_resolution: cells per axis of the first level.
    padding: cube side `1 + padding`.
    dilation: rings of neighbour cells refined around opened cells.
    chunk_size: points per shape and call of the query function.
    base_size: `n`, points per axis of the base lattice.
    base_coords: `(n,)` float32 coordinates of the base lattice.
    steps: one `_Step` per finer level.
  """

  resolution: int
  base_resolution: int
  padding: float
  dilation: int
  chunk_size: int
  base_size: int
  base_coords: np.ndarray
  steps: tuple

  @property
  def capacities(self) -> tuple[int, ...]:
    """Points per shape each finer level can evaluate."""
    return tuple(step.capacity for step in self.steps)


def _round_up(value: int, multiple: int) -> int:
  return -(-value // multiple) * multiple


@functools.lru_cache(maxsize=64)
def make_plan(resolution: int = 128, base_resolution: int = 32,
         padding: float = 1.5, *, dilation: int = 1,
         chunk_size: int = 16384,
         capacity: float | tuple[int, ...] = CAPACITY_FRACTION) -> Plan:
  """The static plan of a device refinement.

  Args:
    resolution: final voxels per axis, `base_resolution * 2^k`.
    base_resolution: cells per axis of the first, dense level.
    padding: cube side `1 + padding`.
    dilation: rings of neighbour cells refined around crossed cells.
    chunk_size: points per shape and call of the query function.
    capacity: a fraction in `(0, 1]` of each level's worst case (its new
      lattice points), or a tuple of `k` point counts, one per finer
      level; rounded up to whole chunks.

  Returns:
    The `Plan`.
  """
  stride = multiresolution.check_levels(resolution, base_resolution)
  chunks.check_chunk_size(chunk_size)
  if not isinstance(dilation, int | np.integer) or dilation < 0:
    raise ValueError(f"dilation must be a non-negative integer, got "
                     f"{dilation!r}")
  grid = VoxelGrid(resolution, padding)
  lattice = multiresolution.lattice_indices(resolution, stride)
  levels = int(math.log2(stride))
  if isinstance(capacity, tuple):
    if len(capacity) != levels or any(
        not isinstance(c, int | np.integer) or c < 1 for c in capacity):
      raise ValueError(f"capacity must hold {levels} positive integers "
                       f"(one per finer level), got {capacity!r}")
    wanted = capacity
  elif 0.0 < capacity <= 1.0:
    wanted = None
  else:
    raise ValueError(f"capacity must be a fraction in (0, 1] or a tuple "
                     f"of counts, got {capacity!r}")
  base_coords = grid.index_to_points(lattice).astype(np.float32)
  steps = []
  while stride > 1:
    stride //= 2
    fine = multiresolution.lattice_indices(resolution, stride)
    left, weight = multiresolution.axis_weights(lattice, fine)
    c0, c1 = multiresolution.cell_pair(lattice, fine)
    pos = np.searchsorted(lattice, fine)
    old = (pos < len(lattice)) & (
      lattice[np.minimum(pos, len(lattice) - 1)] == fine)
    worst = len(fine) ** 3 - len(lattice) ** 3
    count = (math.ceil(capacity * worst) if wanted is None
             else int(wanted[len(steps)]))
    steps.append(_Step(
      left=left, weight=weight.astype(np.float32), c0=c0, c1=c1, old=old,
      old_index=np.where(old, pos, 0),
      coords=grid.index_to_points(fine).astype(np.float32),
      capacity=_round_up(min(count, worst), chunk_size)))
    lattice = fine
  return Plan(int(resolution), int(base_resolution), float(padding),
              int(dilation), int(chunk_size), len(base_coords),
              base_coords, tuple(steps))


def _near_level(values, lower, upper):
  """`(b, n, n, n)` -> `(b, n-1, n-1, n-1)` cells to refine, as the
  host's `multiresolution._near_level` (`lower = level - margin`,
  `upper = level + margin`)."""
  n = values.shape[1]
  corners = [values[:, dx:n - 1 + dx, dy:n - 1 + dy, dz:n - 1 + dz]
             for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
  high = functools.reduce(jnp.maximum, corners)
  low = functools.reduce(jnp.minimum, corners)
  return (high >= lower) & (low < upper)


def _dilate(mask, rings: int):
  """`rings` iterations of a 3x3x3 binary dilation, outside False.

  Iterated cube dilations of a box-shaped domain are one dilation by a
  `(2 rings + 1)`-cube, which separates into one OR per axis.
  """
  if rings == 0:
    return mask
  for axis in (1, 2, 3):
    n = mask.shape[axis]
    pad = [(0, 0)] * 4
    pad[axis] = (rings, rings)
    padded = jnp.pad(mask, pad)
    mask = functools.reduce(jnp.logical_or, [
      jax.lax.slice_in_dim(padded, shift, shift + n, axis=axis)
      for shift in range(2 * rings + 1)])
  return mask


def _upsample(values, step: _Step):
  """Trilinear interpolation to the fine lattice, axis by axis."""
  for axis in (1, 2, 3):
    shape = [1] * 4
    shape[axis] = len(step.weight)
    weight = jnp.asarray(step.weight.reshape(shape))
    a = jnp.take(values, step.left, axis=axis)
    b = jnp.take(values, step.left + 1, axis=axis)
    values = a + weight * (b - a)
  return values


def _embed(mask, step: _Step):
  """A coarse-lattice mask on the fine lattice, False at new points."""
  for axis in (1, 2, 3):
    shape = [1] * 4
    shape[axis] = len(step.old)
    mask = jnp.take(mask, step.old_index, axis=axis) & step.old.reshape(
      shape)
  return mask


def _covered(opened, step: _Step):
  """Fine-lattice points inside (or on) an opened coarse cell."""
  for axis in (1, 2, 3):
    opened = (jnp.take(opened, step.c0, axis=axis)
              | jnp.take(opened, step.c1, axis=axis))
  return opened


def _prefix_count(flat, block: int = 128):
  """`(b, m)` bool -> `(b, m)` int32 inclusive running count per row.

  Blocked: a scan of whole rows costs XLA's CPU backend several times the
  scan of short blocks plus one of the block totals (measured 3x).
  """
  b, m = flat.shape
  blocks = jnp.pad(flat, ((0, 0), (0, -m % block))).astype(jnp.int32)
  inner = jnp.cumsum(blocks.reshape(b, -1, block), axis=2)
  totals = inner[:, :, -1]
  before = jnp.cumsum(totals, axis=1) - totals
  return (inner + before[:, :, None]).reshape(b, -1)[:, :m]


def _evaluate(fn, values, todo, coords: np.ndarray, capacity: int,
              chunk_size: int):
  """`fn` at up to `capacity` `todo` points per shape, scattered into
  `values`.

  Args:
    fn: `(b, c, 3) -> (b, c)`, `c = chunk_size`.
    values: `(b, n, n, n)` float32 lattice values.
    todo: `(b, n, n, n)` bool, the points to evaluate.
    coords: `(n,)` float32 lattice coordinates.
    capacity: a multiple of `chunk_size`.
    chunk_size: points per shape and call.

  Returns:
    `(values, evaluated, counts)`: the updated values, the points actually
    evaluated (all of `todo` unless a count exceeds `capacity`) and the
    `(b,)` int32 counts of `todo`.
  """
  b, n = todo.shape[0], todo.shape[1]
  flat = todo.reshape(b, -1)
  counts = flat.sum(axis=1, dtype=jnp.int32)
  rows = jnp.arange(b)[:, None]
  # Compaction: each todo point's slot is its rank among the shape's todo
  # points; points past the capacity have none (dropped, and counted).
  slot = jnp.where(flat, _prefix_count(flat) - 1, capacity)
  index = jnp.zeros((b, capacity), jnp.int32).at[rows, slot].set(
    jnp.broadcast_to(jnp.arange(n ** 3, dtype=jnp.int32), flat.shape),
    mode="drop")
  # Slots past a shape's count scatter nowhere (index n^3, dropped); they
  # still hold a valid point (0), whose value is computed and discarded.
  target = jnp.where(jnp.arange(capacity)[None] < counts[:, None], index,
                     n ** 3)
  table = jnp.asarray(coords)
  width = jnp.minimum(counts.max(), capacity)

  def body(i, flat_values):
    start = i * chunk_size
    idx = jax.lax.dynamic_slice_in_dim(index, start, chunk_size, axis=1)
    points = jnp.stack([table[idx // (n * n)], table[(idx // n) % n],
                        table[idx % n]], axis=-1)
    out = fn(points)
    if out.shape != (b, chunk_size):
      raise ValueError(f"fn must return (b, c) = {(b, chunk_size)} values "
                       f"for (b, c, 3) points, got shape {out.shape}")
    at = jax.lax.dynamic_slice_in_dim(target, start, chunk_size, axis=1)
    return flat_values.at[rows, at].set(out.astype(jnp.float32),
                                        mode="drop")

  flat_values = jax.lax.fori_loop(0, (width + chunk_size - 1) // chunk_size,
                                  body, values.reshape(b, -1))
  evaluated = jnp.zeros((b, n ** 3), bool).at[rows, target].set(
    True, mode="drop").reshape(todo.shape)
  return flat_values.reshape(values.shape), evaluated, counts


def refine(fn: Callable, level, base_values, *, plan: Plan, margin=0.0):
  """Every level of a multiresolution evaluation, traceable under jit.

  Args:
    fn: `(b, c, 3) -> (b, c)` scalar field, `c = plan.chunk_size`, traced
      once (one chunk shape for every level).
    level: the iso-level whose neighbourhood is refined. Python floats
      (with `margin`) give the host path's bounds bit for bit; traced
      scalars work too, the bounds then rounded in float32.
    base_values: `(b, n, n, n)` the field on the base lattice
      (`multiresolution.base_points`, or this module's `base_values`).
    plan: from `make_plan(...)`.
    margin: as `evaluate_multires`'s.

  Returns:
    `(values, evaluated, counts)`: `(b, r, r, r)` float32 values and bool
    mask as `evaluate_multires`'s, and `(b, k)` int32 counts of each finer
    level's points to evaluate (`overflowed` compares them with the
    capacities).
  """
  return _refine(fn, level - margin, level + margin, base_values, plan)


def _refine(fn, lower, upper, base_values, plan: Plan):
  """`refine` between the refinement test's two bounds."""
  n = plan.base_size
  values = jnp.asarray(base_values, jnp.float32)
  if values.ndim != 4 or values.shape[1:] != (n, n, n):
    raise ValueError(f"base_values must have shape (b, {n}, {n}, {n}), got "
                     f"{values.shape}")
  evaluated = None  # the whole base lattice
  counts = []
  for step in plan.steps:
    opened = _dilate(_near_level(values, lower, upper), plan.dilation)
    values = _upsample(values, step)
    if evaluated is None:
      # A host constant: XLA would spend seconds folding the gathers of
      # `_embed` on an all-true mask.
      old = step.old
      evaluated = jnp.broadcast_to(
        old[:, None, None] & old[None, :, None] & old[None, None, :],
        values.shape)
    else:
      evaluated = _embed(evaluated, step)
    todo = _covered(opened, step) & ~evaluated
    values, done, count = _evaluate(fn, values, todo, step.coords,
                                    step.capacity, plan.chunk_size)
    evaluated |= done
    counts.append(count)
  b = values.shape[0]
  counts = (jnp.stack(counts, axis=1) if counts
            else jnp.zeros((b, 0), jnp.int32))
  return values, evaluated, counts


def base_values(fn: Callable, plan: Plan, batch_size: int):
  """`(b, n, n, n)` `fn` at every base lattice point, traceable."""
  n = plan.base_size
  todo = jnp.ones((batch_size, n, n, n), bool)
  values, _, _ = _evaluate(fn, jnp.zeros(todo.shape, jnp.float32), todo,
                           plan.base_coords,
                           _round_up(n ** 3, plan.chunk_size),
                           plan.chunk_size)
  return values


def overflowed(counts, plan: Plan) -> bool:
  """Whether any level of any shape had more points than its capacity.

  Args:
    counts: `(b, k)` host copy of `refine`'s counts.
    plan: the plan they ran with.
  """
  counts = np.asarray(counts)
  return bool((counts > np.asarray(plan.capacities, np.int64)).any())


@functools.lru_cache(maxsize=32)
def _program(fn: Callable, plan: Plan, batch_size: int, given_base: bool):
  """The jitted refinement of one query function (cached per plan)."""
  def program(lower, upper, base):
    if not given_base:
      base = base_values(fn, plan, batch_size)
    return _refine(fn, lower, upper, base, plan)

  return jax.jit(program)


def evaluate_multires_device(fn: Callable, level: float, *,
                             batch_size: int, resolution: int = 128,
                             base_resolution: int = 32,
                             padding: float = 1.5, chunk_size: int = 16384,
                             dilation: int = 1, margin: float = 0.0,
                             base_values: np.ndarray | None = None,
                             capacity: float | tuple = CAPACITY_FRACTION
                             ) -> tuple[multiresolution.MultiresGrid, bool]:
  """`evaluate_multires` of a batched field as one device program.

  The program is cached per `fn` object and plan: pass the same (jitted)
  function each call to compile once per batch size. On an overflow the
  batch is evaluated again by the host path, so the result is always
  whole.

  Args:
    fn: `(b, c, 3) -> (b, c)` scalar field, jax-traceable.
    level: the iso-level whose neighbourhood is refined.
    batch_size: `b`.
    resolution: final voxels per axis `r`.
    base_resolution: cells per axis of the first level.
    padding: cube side `1 + padding`.
    chunk_size: points per shape and call of `fn`.
    dilation: rings of neighbour cells refined around crossed cells.
    margin: as `evaluate_multires`'s.
    base_values: `(b, n, n, n)` `fn` on the base lattice, if known.
    capacity: as `make_plan`'s.

  Returns:
    `(grid, fell_back)`: the `MultiresGrid` (`(b, r, r, r)` values and
    mask) and whether an overflow sent the batch to the host path.
  """
  if not isinstance(batch_size, int | np.integer) or batch_size < 1:
    raise ValueError(f"batch_size must be a positive integer, got "
                     f"{batch_size!r}")
  if not margin >= 0:
    raise ValueError(f"margin must be >= 0, got {margin!r}")
  steps = make_plan(resolution, base_resolution, padding, dilation=dilation,
               chunk_size=chunk_size, capacity=capacity)
  if base_values is not None:
    base_values = np.asarray(base_values, np.float32)
  program = _program(fn, steps, int(batch_size), base_values is not None)
  # The bounds in float64, then float32: the host path's comparison.
  values, evaluated, counts = jax.device_get(program(
    np.float32(level - margin), np.float32(level + margin), base_values))
  if overflowed(counts, steps):
    return multiresolution.evaluate_multires(
      fn, level, resolution=resolution, base_resolution=base_resolution,
      padding=padding, chunk_size=chunk_size, batch_size=batch_size,
      dilation=dilation, margin=margin, base_values=base_values), True
  return multiresolution.MultiresGrid(values, evaluated), False
