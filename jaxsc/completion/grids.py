"""A batch of net-frame clouds to both region fields on the output grid.

encode (`fields.prepare`) -> the rule's per-view reference statistic on a
dense 32^3 lattice -> the occupied and the uncertain field on a dense or a
multiresolution grid -> marching cubes and component filtering
(`region_meshes`). Everything here takes a method's `RegionFields` and the
model's params, never a model, so evaluation, benchmarks and `Model` share
one path.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxsc.completion import methods
from jaxsc.completion.settings import (
  CHUNK_SIZE,
  OCCUPIED_MARGIN,
  REFERENCE_RESOLUTION,
  Settings,
  base_resolution,
)
from jaxsc.meshing import (
  components,
  grid,
  marching,
  multires_device,
  multiresolution,
)
from jaxsc.types import PointCloud


@dataclasses.dataclass(frozen=True)
class EncodedViews:
  """A batch of views encoded for one method.

  Attributes:
    fields: the method's `methods.RegionFields`.
    state: what `fields.prepare` returned (feature fields or samples).
    reference: `(b, 1)` per-view mean of the rule's statistic over the
      reference grid (zeros when the rule needs none).
    timings: seconds of each stage.
  """

  fields: methods.RegionFields
  state: object
  reference: np.ndarray
  timings: dict


@dataclasses.dataclass(frozen=True)
class RegionGrids(EncodedViews):
  """Encoded views (`EncodedViews`) with both fields on the output grid.

  Attributes:
    occupied: `(b, r, r, r)` float32 occupied field (net-frame grid).
    uncertain: `(b, r, r, r)` float32 uncertain field.
  """

  occupied: np.ndarray
  uncertain: np.ndarray


def encode_views(params, fields: methods.RegionFields, cloud: PointCloud,
                 settings: Settings, padding: float) -> EncodedViews:
  """Encodes net-frame clouds and means the rule's statistic per view.

  Args:
    params: the model's params.
    fields: the method's fields.
    cloud: `(b, n, 3)` net-frame points with their `(b, n)` mask.
    settings: seeds the stochastic passes.
    padding: the model's padding (its cube's side is `1 + padding`).

  Returns:
    The `EncodedViews` of the `b` clouds.
  """
  batch_size = int(cloud.points.shape[0])
  timings = {}
  clock = time.perf_counter()
  state = fields.prepare(params, cloud, jax.random.key(settings.seed))
  jax.block_until_ready(state)
  timings["encode"] = time.perf_counter() - clock
  clock = time.perf_counter()
  syncs = _Syncs(1)
  reference = _reference(params, fields, state, batch_size, padding, syncs)
  timings["reference"] = time.perf_counter() - clock
  timings["host_syncs"] = syncs.count
  return EncodedViews(fields, state, reference, timings)


def region_grids(params, fields: methods.RegionFields, cloud: PointCloud,
                 settings: Settings, padding: float) -> RegionGrids:
  """Encodes net-frame clouds and evaluates both fields on the grid.

  Args:
    params: the model's params.
    fields: the method's fields.
    cloud: `(b, n, 3)` net-frame points with their `(b, n)` mask.
    settings: resolution, multiresolution or dense, host or device
      refinement (`Settings.device_multires`), seed.
    padding: the model's padding.

  Returns:
    The `RegionGrids` of the `b` clouds; their timings count the batch's
    waits on the device (`host_syncs`).
  """
  encoded = encode_views(params, fields, cloud, settings, padding)
  state, reference = encoded.state, encoded.reference
  batch_size = int(cloud.points.shape[0])
  timings = dict(encoded.timings)
  syncs = _Syncs(timings["host_syncs"])
  clock = time.perf_counter()
  if settings.multires and settings.device_multires:
    return _device_grids(params, encoded, settings, padding, syncs)
  if not settings.multires:
    # Dense grids want both fields at every point: one network pass, on
    # lattice slabs (features sampled once per axis).
    occupied, uncertain = grid.evaluate_grid(
      syncs.counted(lambda lat: fields.both(params, state, lat, reference)),
      resolution=settings.resolution, padding=padding,
      chunk_size=CHUNK_SIZE, batch_size=batch_size, lattice=True)
    timings["grids"] = time.perf_counter() - clock
    timings["host_syncs"] = syncs.count
    return RegionGrids(fields=fields, state=state, reference=reference,
                       timings=timings, occupied=occupied.astype(np.float32),
                       uncertain=uncertain.astype(np.float32))
  base_res = base_resolution(settings.resolution, True)
  # Both fields start from the same coarse lattice: one network pass.
  lattice = multiresolution.base_lattice(settings.resolution, base_res,
                                         padding)
  base = fields.both(params, state, lattice, reference)
  base = [np.asarray(v).reshape(batch_size, *lattice.shape) for v in base]
  syncs.count += 1
  timings["base_grid"] = time.perf_counter() - clock
  clock = time.perf_counter()
  occupied_at, uncertain_at, both_at = _fields_at(params, fields)
  levels = (fields.occupied_level, fields.uncertain_level)
  if fields.one_pass:
    # Each level evaluates the union of both fields' points once.
    occupied, uncertain = _host_refine(
      both_at, encoded, levels, base, settings, padding,
      (OCCUPIED_MARGIN, 0.0), syncs, pack=True)
    timings["both_grids"] = time.perf_counter() - clock
  else:
    (occupied,) = _host_refine(
      occupied_at, encoded, levels[:1], base[:1], settings, padding,
      (OCCUPIED_MARGIN,), syncs, pack=True)
    timings["occupied_grid"] = time.perf_counter() - clock
    clock = time.perf_counter()
    (uncertain,) = _host_refine(
      uncertain_at, encoded, levels[1:], base[1:], settings, padding,
      (0.0,), syncs, pack=True)
    timings["uncertain_grid"] = time.perf_counter() - clock
  timings["host_syncs"] = syncs.count
  return RegionGrids(fields=fields, state=state, reference=reference,
                     timings=timings, occupied=occupied, uncertain=uncertain)


class _Syncs:
  """Counts a batch's host syncs: each chunk a host-side evaluation hands
  `fn` is copied back (one `device_get`), as is each program's result."""

  def __init__(self, count: int = 0):
    self.count = count

  def counted(self, fn):
    def call(*args):
      self.count += 1
      return fn(*args)

    return call


def _fields_at(params, fields: methods.RegionFields):
  """The occupied field, the uncertain field and both together as
  `(state, reference, points) -> (b, c)` (both: a pair of those), for any
  batch's (or selected rows') state and reference."""
  def occupied(state, reference, points):
    del reference
    return fields.occupied(params, state, points)

  def uncertain(state, reference, points):
    return fields.uncertain(params, state, points, reference)

  def both(state, reference, points):
    return fields.both(params, state, points, reference)

  return occupied, uncertain, both


def _host_refine(field, encoded: EncodedViews, levels, base_values,
                 settings: Settings, padding: float, margins,
                 syncs: _Syncs, *, pack: bool) -> list[np.ndarray]:
  """`(b, r, r, r)` host-side multiresolution values of the fields one
  function of `_fields_at` gives (one, or both at `levels` and
  `margins`), of the encoded views; with `pack`, a batch's points fill
  whole rows, each evaluated for the view `RegionFields.select` picks,
  instead of every view being padded to the widest."""
  state, reference = encoded.state, encoded.reference

  def rows(points, views):
    selected, selected_reference = encoded.fields.select(
      state, reference, jnp.asarray(views))
    return field(selected, selected_reference, points)

  grids = multiresolution.evaluate_multires_fields(
    syncs.counted(lambda p: field(state, reference, p)), levels,
    resolution=settings.resolution,
    base_resolution=base_resolution(settings.resolution, True),
    padding=padding, chunk_size=CHUNK_SIZE,
    batch_size=int(base_values[0].shape[0]), margins=margins,
    base_values=base_values,
    row_fn=syncs.counted(rows) if pack else None)
  return [g.values for g in grids]


@functools.lru_cache(maxsize=16)
def _device_program(fields: methods.RegionFields, plan):
  """Both fields' refinement as one jitted program of `(params, state,
  reference, base)`, compiled once per batch shape."""

  def program(params, state, reference, base):
    b, n = reference.shape[0], plan.base_size
    base = [jnp.reshape(v, (b, n, n, n)) for v in base]
    occupied = multires_device.refine(
      lambda p: fields.occupied(params, state, p), fields.occupied_level,
      base[0], plan=plan, margin=OCCUPIED_MARGIN)
    uncertain = multires_device.refine(
      lambda p: fields.uncertain(params, state, p, reference),
      fields.uncertain_level, base[1], plan=plan)
    return {"base": base, "occupied": occupied[0],
            "uncertain": uncertain[0],
            "counts": (occupied[2], uncertain[2])}

  return jax.jit(program)


def _device_grids(params, encoded: EncodedViews, settings: Settings,
                  padding: float, syncs: _Syncs) -> RegionGrids:
  """`region_grids`' multiresolution fields as one device program; a
  field whose refinement overflowed its buffers is refined again on the
  host (`timings["multires_fallbacks"]` counts them)."""
  fields, state, reference = encoded.fields, encoded.state, encoded.reference
  timings = dict(encoded.timings)
  clock = time.perf_counter()
  plan = multires_device.make_plan(
    settings.resolution, base_resolution(settings.resolution, True),
    padding, chunk_size=CHUNK_SIZE, capacity=settings.multires_capacity)
  # The base lattice through the host path's own program (the same values
  # bit for bit), handed on without waiting for it.
  lattice = multiresolution.base_lattice(
    plan.resolution, plan.base_resolution, padding)
  base = fields.both(params, state, lattice, reference)
  out = jax.device_get(_device_program(fields, plan)(
    params, state, jnp.asarray(reference), base))
  syncs.count += 1
  grids, fallbacks = [], 0
  occupied_at, uncertain_at, _ = _fields_at(params, fields)
  for name, counts, base, field, level, margin in (
      ("occupied", out["counts"][0], out["base"][0], occupied_at,
       fields.occupied_level, OCCUPIED_MARGIN),
      ("uncertain", out["counts"][1], out["base"][1], uncertain_at,
       fields.uncertain_level, 0.0)):
    if multires_device.overflowed(counts, plan):
      fallbacks += 1
      grids += _host_refine(field, encoded, (level,), (base,), settings,
                            padding, (margin,), syncs, pack=False)
    else:
      grids.append(out[name])
  timings["grids"] = time.perf_counter() - clock
  timings["multires_fallbacks"] = fallbacks
  timings["host_syncs"] = syncs.count
  return RegionGrids(fields=fields, state=state, reference=reference,
                     timings=timings, occupied=grids[0], uncertain=grids[1])


def _reference(params, fields, state, batch_size: int, padding: float,
               syncs: _Syncs):
  """`(b, 1)` per-view mean of the rule's statistic on a dense grid."""
  if fields.statistic is None:
    return np.zeros((batch_size, 1), np.float32)
  values = grid.evaluate_grid(
    syncs.counted(lambda lat: fields.statistic(params, state, lat)),
    resolution=REFERENCE_RESOLUTION, padding=padding,
    chunk_size=CHUNK_SIZE, batch_size=batch_size, lattice=True)
  return values.reshape(batch_size, -1).mean(axis=1, keepdims=True)


def region_surfaces(occupied: np.ndarray, uncertain: np.ndarray,
                    fields: methods.RegionFields, settings: Settings, *,
                    padding: float, affine=None):
  """The occupied and the uncertain mesh of one view's grids.

  Marching cubes at the fields' levels; the uncertain mesh of a method
  whose description says `filter_uncertain` drops small components, as
  the official code.

  Args:
    occupied: `(r, r, r)` occupied field of one view.
    uncertain: `(r, r, r)` uncertain field.
    fields: the method's fields (their levels).
    settings: the method and the resolution.
    padding: the grid's cube side is `1 + padding`.
    affine: optional `(4, 4)` net frame -> output frame.

  Returns:
    `(occupied_mesh, uncertain_mesh)` as `meshing.mesh.Mesh`es.
  """
  occupied_mesh = marching.extract(
    occupied, fields.occupied_level, padding=padding, affine=affine)
  uncertain_mesh = marching.extract(
    uncertain, fields.uncertain_level, padding=padding, affine=affine)
  if methods.get(settings.method).filter_uncertain:
    uncertain_mesh = components.filter_components(
      uncertain_mesh, min_faces=settings.min_uncertain_faces(),
      min_fraction=0.5)
  return occupied_mesh, uncertain_mesh


def region_meshes(occupied: np.ndarray, uncertain: np.ndarray,
                  fields: methods.RegionFields, settings: Settings, *,
                  padding: float, affine=None):
  """`region_surfaces` as two `trimesh.Trimesh`es (the same arguments)."""
  return tuple(mesh.to_trimesh() for mesh in region_surfaces(
    occupied, uncertain, fields, settings, padding=padding, affine=affine))
