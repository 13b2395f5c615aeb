"""Occupancy of an object's query points under every turn of its axis.

Turning an object about its symmetry axis by a multiple of the pose step
moves a query point's occupancy along a circle (radius, height fixed). For
the uncertain regions of all views of one object it suffices to know, once
per object, the occupancy of every point that some turn can change, for
every turn (`ObjectOrbit`): each view then only combines bit rows.

Points are `(..., 3)` in the canonical object frame.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.ndimage
import scipy.spatial
import trimesh

from jaxsc.shapes.occupancy import OccupancyOracle
from jaxsc.shapes.shape import Shape


def cylindrical(points: np.ndarray, axis_point: np.ndarray,
                axis_dir: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Distance from an axis and height along it.

  Args:
    points: `(m, 3)` points.
    axis_point: `(3,)` a point on the axis.
    axis_dir: `(3,)` axis direction (any length > 0).

  Returns:
    radius: `(m,)` distance from the axis.
    height: `(m,)` signed coordinate along the axis from `axis_point`.
  """
  direction = np.asarray(axis_dir, np.float64)
  direction = direction / np.linalg.norm(direction)
  rel = np.asarray(points, np.float64) - np.asarray(axis_point, np.float64)
  height = rel @ direction
  radius = np.linalg.norm(rel - height[:, None] * direction, axis=-1)
  return radius, height


class ObjectOrbit:
  """Occupancy of an object's query points under every turn of its axis.

  Only points inside the swept envelope (the solid of revolution of the
  object's radial profile) can be occupied by any pose; of those, only
  points whose occupancy changes with the angle can ever be uncertain. They
  are kept with their `(k, v)` occupancy rows.

  Exact tests near the surface are slow, and near-surface queries are all
  near it, so the uniform `probe` points go first: where in the meridian
  plane (radius, height) their occupancy varies marks the band of the
  non-symmetric parts, and the other points are only tested inside it.

  Args:
    shape: the object, canonical frame.
    queries: `(m, 3)` canonical query points.
    angles: `(k,)` pose angles, radians.
    probe: `(m,)` bool, the uniformly spread points (None: all).
    oracle: its occupancy oracle (built here if None).
    envelope_margin: radial slack of the swept envelope.

  Attributes:
    angles: `(k,)` pose angles, radians.
    varying: `(v,)` int64 indices of points whose occupancy changes.
    rows: `(k, v)` bool, occupancy of `varying` in the pose of each angle.
    body: `(b, 3)` canonical points occupied in every pose.
  """

  def __init__(self, shape: Shape, queries: np.ndarray, angles: np.ndarray,
               probe: np.ndarray | None = None,
               oracle: OccupancyOracle | None = None,
               envelope_margin: float = 0.02):
    oracle = oracle or OccupancyOracle(shape.mesh)
    self.angles = np.asarray(angles, np.float64)
    queries = np.asarray(queries, np.float64)
    turn = functools.partial(oracle.contains_rotated, angles=self.angles,
                             axis_point=shape.axis_point,
                             axis_dir=shape.axis_dir)
    envelope = _in_envelope(shape, queries, envelope_margin)
    probe = np.ones(len(queries), bool) if probe is None else probe
    first = np.flatnonzero(envelope & probe)
    first_rows = turn(queries[first])
    band = _meridian_band(shape, queries[first[_varies(first_rows)
                                              & _few_flips(first_rows)]])
    rest = np.flatnonzero(envelope & ~probe)
    in_band = band(queries[rest])
    second = rest[in_band]
    index = np.concatenate([first, second])
    rows = np.concatenate([first_rows, turn(queries[second])], axis=1)
    change, always = _varies(rows) & _few_flips(rows), rows.all(axis=0)
    self.varying = index[change]
    self.rows = rows[:, change]
    # Outside the band every pose occupies a point alike.
    same = rest[~in_band]
    body = np.concatenate([index[always],
                           same[oracle.contains(queries[same])]])
    self.body = queries[np.sort(body)]
    self._body_tree = scipy.spatial.cKDTree(self.body) if len(
      self.body) else None

  def distance_to_body(self, points: np.ndarray,
                       extra_body: np.ndarray) -> np.ndarray:
    """Distance of points to the nearest always-occupied query point.

    Args:
      points: `(p, 3)` canonical points.
      extra_body: `(e, 3)` points occupied in every consistent pose
        besides `body` (varying points that a view's poses all fill).

    Returns:
      `(p,)` float64 distances (inf if there is no body point).
    """
    out = np.full(len(points), np.inf)
    if len(points) == 0:
      return out
    if self._body_tree is not None:
      out = self._body_tree.query(points, k=1)[0]
    if len(extra_body):
      extra = scipy.spatial.cKDTree(extra_body).query(points, k=1)[0]
      out = np.minimum(out, extra)
    return out


def _varies(rows: np.ndarray) -> np.ndarray:
  """`(v,)` bool: columns of `(k, v)` pose occupancies that change."""
  return rows.any(axis=0) & ~rows.all(axis=0)


# A point inside the object for more than this many separate arcs of the
# turn (two flips per arc) lies in a sliver where a polygonal body of
# revolution differs from its turned copy (e.g. 64 segments against 5 degree
# steps flip 16 times), not where a part may hide: mugs have one handle.
_MAX_FLIPS = 4


def _few_flips(rows: np.ndarray) -> np.ndarray:
  """`(v,)` bool: columns of `(k, v)` pose occupancies, cyclic in k, that
  change value at most `_MAX_FLIPS` times around the turn."""
  return (rows != np.roll(rows, 1, axis=0)).sum(axis=0) <= _MAX_FLIPS


# The meridian band: cells of this size in (radius, height), dilated by
# this many cells: more than the inner cube's ~0.028 probe spacing, so the
# band closes over the gaps between probes.
_BAND_CELL = 0.01
_BAND_DILATION = 4


def _meridian_band(shape: Shape, varying: np.ndarray):
  """A test of whether points lie where probes' occupancy varied.

  Args:
    shape: the object (for its axis).
    varying: `(p, 3)` probe points whose pose occupancy changes.

  Returns:
    A function `(q, 3) -> (q,)` bool.
  """
  if len(varying) == 0:
    return lambda points: np.zeros(len(points), bool)
  r, h = cylindrical(varying, shape.axis_point, shape.axis_dir)
  pad = (_BAND_DILATION + 1) * _BAND_CELL
  h0 = h.min() - pad
  shape_2d = (int(np.ceil((r.max() + pad) / _BAND_CELL)) + 1,
              int(np.ceil((h.max() + pad - h0) / _BAND_CELL)) + 1)
  grid = np.zeros(shape_2d, bool)
  grid[(r / _BAND_CELL).astype(int), ((h - h0) / _BAND_CELL).astype(int)] = 1
  grid = scipy.ndimage.binary_dilation(grid, iterations=_BAND_DILATION)

  def contains(points: np.ndarray) -> np.ndarray:
    rq, hq = cylindrical(points, shape.axis_point, shape.axis_dir)
    i = (rq / _BAND_CELL).astype(int)
    j = np.floor((hq - h0) / _BAND_CELL).astype(int)
    ok = (i < shape_2d[0]) & (j >= 0) & (j < shape_2d[1])
    out = np.zeros(len(points), bool)
    out[ok] = grid[i[ok], j[ok]]
    return out

  return contains


def _in_envelope(shape: Shape, points: np.ndarray,
                 margin: float) -> np.ndarray:
  """Whether points lie within the object's radial profile, per height.

  The profile is the largest distance from the axis of the mesh's vertices
  and dense surface samples per height bin (dilated by one bin), plus
  `margin`: a generous bound of where any pose can be occupied.
  """
  mesh = shape.mesh
  surface = np.concatenate([
    mesh.vertices, trimesh.sample.sample_surface(mesh, 50_000, seed=0)[0]])
  r_s, h_s = cylindrical(surface, shape.axis_point, shape.axis_dir)
  r_q, h_q = cylindrical(points, shape.axis_point, shape.axis_dir)
  lo, hi = h_s.min() - margin, h_s.max() + margin
  bins = 128
  edges = np.linspace(lo, hi, bins + 1)
  which = np.clip(np.searchsorted(edges, h_s) - 1, 0, bins - 1)
  profile = np.zeros(bins)
  np.maximum.at(profile, which, r_s)
  profile = scipy.ndimage.maximum_filter1d(profile, size=3)
  inside = (h_q >= lo) & (h_q <= hi)
  q_bin = np.clip(np.searchsorted(edges, h_q) - 1, 0, bins - 1)
  return inside & (r_q <= profile[q_bin] + margin)
