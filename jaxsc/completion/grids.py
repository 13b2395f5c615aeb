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
import time

import jax
import numpy as np

from jaxsc.completion import methods
from jaxsc.completion.settings import (
  CHUNK_SIZE,
  OCCUPIED_MARGIN,
  REFERENCE_RESOLUTION,
  Settings,
  base_resolution,
)
from jaxsc.meshing import components, grid, marching, multiresolution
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
  reference = _reference(params, fields, state, batch_size, padding)
  timings["reference"] = time.perf_counter() - clock
  return EncodedViews(fields, state, reference, timings)


def region_grids(params, fields: methods.RegionFields, cloud: PointCloud,
                 settings: Settings, padding: float) -> RegionGrids:
  """Encodes net-frame clouds and evaluates both fields on the grid.

  Args:
    params: the model's params.
    fields: the method's fields.
    cloud: `(b, n, 3)` net-frame points with their `(b, n)` mask.
    settings: resolution, multiresolution or dense, seed.
    padding: the model's padding.

  Returns:
    The `RegionGrids` of the `b` clouds.
  """
  encoded = encode_views(params, fields, cloud, settings, padding)
  state, reference = encoded.state, encoded.reference
  batch_size = int(cloud.points.shape[0])
  timings = dict(encoded.timings)
  clock = time.perf_counter()
  if not settings.multires:
    # Dense grids want both fields at every point: one network pass, on
    # lattice slabs (features sampled once per axis).
    occupied, uncertain = grid.evaluate_grid(
      lambda lat: fields.both(params, state, lat, reference),
      resolution=settings.resolution, padding=padding,
      chunk_size=CHUNK_SIZE, batch_size=batch_size, lattice=True)
    timings["grids"] = time.perf_counter() - clock
    return RegionGrids(fields=fields, state=state, reference=reference,
                       timings=timings, occupied=occupied.astype(np.float32),
                       uncertain=uncertain.astype(np.float32))
  base_res = base_resolution(settings.resolution, True)
  # Both fields start from the same coarse lattice: one network pass.
  lattice = multiresolution.base_lattice(settings.resolution, base_res,
                                         padding)
  base = fields.both(params, state, lattice, reference)
  base = [np.asarray(v).reshape(batch_size, *lattice.shape) for v in base]
  timings["base_grid"] = time.perf_counter() - clock

  def refine(fn, level, base_values, margin=0.0):
    return multiresolution.evaluate_multires(
      fn, level, resolution=settings.resolution, base_resolution=base_res,
      padding=padding, chunk_size=CHUNK_SIZE, batch_size=batch_size,
      margin=margin, base_values=base_values).values

  clock = time.perf_counter()
  occupied = refine(lambda p: fields.occupied(params, state, p),
                    fields.occupied_level, base[0], margin=OCCUPIED_MARGIN)
  timings["occupied_grid"] = time.perf_counter() - clock
  clock = time.perf_counter()
  uncertain = refine(lambda p: fields.uncertain(params, state, p, reference),
                     fields.uncertain_level, base[1])
  timings["uncertain_grid"] = time.perf_counter() - clock
  return RegionGrids(fields=fields, state=state, reference=reference,
                     timings=timings, occupied=occupied, uncertain=uncertain)


def _reference(params, fields, state, batch_size: int, padding: float):
  """`(b, 1)` per-view mean of the rule's statistic on a dense grid."""
  if fields.statistic is None:
    return np.zeros((batch_size, 1), np.float32)
  values = grid.evaluate_grid(
    lambda lat: fields.statistic(params, state, lat),
    resolution=REFERENCE_RESOLUTION, padding=padding,
    chunk_size=CHUNK_SIZE, batch_size=batch_size, lattice=True)
  return values.reshape(batch_size, -1).mean(axis=1, keepdims=True)


def region_meshes(occupied: np.ndarray, uncertain: np.ndarray,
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
    `(occupied_mesh, uncertain_mesh)` trimeshes.
  """
  occupied_mesh = marching.extract_mesh(
    occupied, fields.occupied_level, padding=padding, affine=affine)
  uncertain_mesh = marching.extract_mesh(
    uncertain, fields.uncertain_level, padding=padding, affine=affine)
  if methods.get(settings.method).filter_uncertain:
    uncertain_mesh = components.filter_components(
      uncertain_mesh, min_faces=settings.min_uncertain_faces(),
      min_fraction=0.5)
  return occupied_mesh, uncertain_mesh
