"""Space a depth camera saw as free, from its points and its centre alone.

A depth camera that measured a point at range `r` along a ray saw the ray
free up to `r`. The uncertain region is where an unseen part may be, so it
cannot lie there: the ground-truth labels subtract exactly that space
(`data.uncertain`), and `seen_free` lets a prediction do the same at
inference, from nothing but the input cloud and the camera's centre (no
depth image, no intrinsics: a cloud from any source works).

`RangeImage` bins the points' directions from the centre on a tangent
plane (a virtual pinhole camera looking at the cloud's mean direction),
keeping the nearest range per bin. A query point is seen free when its
bin, and every bin around it (`spread`), holds a point farther along than
the query by more than `margin`. Bins without points say nothing, so the
test errs towards "not seen": space beside the silhouette, behind it, or
between sparse points is never carved. Works in any frame and unit, the
net frame included (the camera centre is `-center / scale` there).
"""

from __future__ import annotations

import dataclasses

import numpy as np

# Points per bin the bin size aims at: enough that bins inside the
# silhouette are rarely empty.
POINTS_PER_BIN = 8.0


@dataclasses.dataclass(frozen=True)
class RangeImage:
  """The nearest observed range per direction bin, seen from a centre.

  Attributes:
    origin: `(3,)` the camera's centre.
    axes: `(3, 3)` rows u, v, forward: the tangent plane's frame.
    lo: `(2,)` tangent coordinates of bin (0, 0)'s corner.
    size: a bin's side in tangent coordinates (about radians).
    ranges: `(h, w)` float64 smallest range per bin, inf where no point
      landed.
  """

  origin: np.ndarray
  axes: np.ndarray
  lo: np.ndarray
  size: float
  ranges: np.ndarray

  def bins(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                               np.ndarray]:
    """`(m, 3)` points -> their `(m, 2)` int bins, `(m,)` ranges and
    `(m,)` bool in front of the camera."""
    offset = np.asarray(points, np.float64) - self.origin
    local = offset @ self.axes.T
    ahead = local[:, 2] > 1e-12
    depth = np.where(ahead, local[:, 2], 1.0)
    tangent = local[:, :2] / depth[:, None]
    index = np.floor((tangent - self.lo) / self.size).astype(np.int64)
    return index, np.linalg.norm(offset, axis=1), ahead


  def lookup(self, index: np.ndarray, ahead: np.ndarray) -> np.ndarray:
    """`(m,)` the nearest range of bins `(m, 2)`; inf for bins outside the
    image, without points, or of points behind the camera (`ahead`
    False)."""
    h, w = self.ranges.shape
    i, j = index[:, 0], index[:, 1]
    ok = ahead & (i >= 0) & (i < h) & (j >= 0) & (j < w)
    out = np.full(len(index), np.inf)
    out[ok] = self.ranges[i[ok], j[ok]]
    return out


def _frame(forward: np.ndarray) -> np.ndarray:
  """Rows u, v, forward: any right-handed frame around `forward`."""
  helper = np.eye(3)[int(np.argmin(np.abs(forward)))]
  u = np.cross(helper, forward)
  u /= np.linalg.norm(u)
  return np.stack([u, np.cross(forward, u), forward])


def range_image(points: np.ndarray, origin, *,
                size: float | None = None) -> RangeImage:
  """Bins a cloud's directions from the camera's centre (module docstring).

  Args:
    points: `(n, 3)` observed points, `n >= 1`, all in front of `origin`
      (within 80 degrees of their mean direction).
    origin: `(3,)` the camera's centre, same frame.
    size: a bin's side in tangent units; default from the cloud's
      angular extent, `POINTS_PER_BIN` points per bin on average.

  Returns:
    The `RangeImage`.

  Raises:
    ValueError: for no points, a point at the origin or points spread
      over more than 80 degrees from their mean direction.
  """
  points = np.asarray(points, np.float64).reshape(-1, 3)
  origin = np.asarray(origin, np.float64).reshape(3)
  if len(points) == 0:
    raise ValueError("range_image needs at least one point")
  offset = points - origin
  distance = np.linalg.norm(offset, axis=1)
  if not (distance > 1e-12).all():
    raise ValueError("a point lies at the camera's centre")
  directions = offset / distance[:, None]
  forward = directions.mean(axis=0)
  norm = np.linalg.norm(forward)
  forward = forward / max(norm, 1e-12)
  if norm < 1e-6 or (directions @ forward).min() < np.cos(np.deg2rad(80.0)):
    raise ValueError("the points spread over more than 80 degrees from "
                     "their mean direction: not one camera's view")
  axes = _frame(forward)
  local = offset @ axes.T
  tangent = local[:, :2] / local[:, 2:3]
  lo, hi = tangent.min(axis=0), tangent.max(axis=0)
  if size is None:
    area = max(float(np.prod(np.maximum(hi - lo, 1e-9))), 1e-12)
    size = float(np.sqrt(area * POINTS_PER_BIN / len(points)))
  shape = np.floor((hi - lo) / size).astype(np.int64) + 1
  index = np.floor((tangent - lo) / size).astype(np.int64)
  ranges = np.full(int(shape[0] * shape[1]), np.inf)
  np.minimum.at(ranges, index[:, 0] * shape[1] + index[:, 1], distance)
  return RangeImage(origin, axes, lo, size, ranges.reshape(shape))


def seen_free(image: RangeImage, queries: np.ndarray, margin: float,
              spread: int = 1) -> np.ndarray:
  """`(m,)` bool: queries the camera saw as free (module docstring).

  Args:
    image: from `range_image`.
    queries: `(m, 3)` points, same frame.
    margin: a query must lie this much nearer than the observed range of
      its bin and of every bin within `spread`: noise and the surface's
      own thickness stay uncarved.
    spread: bins around a query's own that must all hold a point (so
      silhouette edges and holes stay uncarved) and all have seen farther
      (so a depth edge counts its nearer side).

  Returns:
    True where the query lies in front of what the camera measured.
  """
  queries = np.asarray(queries, np.float64).reshape(-1, 3)
  index, distance, ahead = image.bins(queries)
  nearest = np.full(len(queries), np.inf)
  seen = ahead.copy()
  for du in range(-spread, spread + 1):
    for dv in range(-spread, spread + 1):
      value = image.lookup(index + (du, dv), ahead)
      seen &= np.isfinite(value)
      nearest = np.minimum(nearest, value)
  return seen & (distance < nearest - margin)


def seen_solid(image: RangeImage, queries: np.ndarray, thickness: float,
               margin: float = 0.0) -> np.ndarray:
  """`(m,)` bool: queries just behind what the camera measured.

  The complement of `seen_free` along a ray: a query whose own bin holds a
  point and that lies from `margin` in front of the bin's nearest range
  to `thickness` behind it, that is inside the seen surface to the depth
  of a thin part. Bins without points say nothing.

  Args:
    image: from `range_image`.
    queries: `(m, 3)` points, same frame.
    thickness: how far behind the measured surface, along the ray.
    margin: how far in front of it (the points' noise).

  Returns:
    True where the query lies in the seen shell.
  """
  queries = np.asarray(queries, np.float64).reshape(-1, 3)
  index, distance, ahead = image.bins(queries)
  nearest = image.lookup(index, ahead)
  return (np.isfinite(nearest) & (distance >= nearest - margin)
          & (distance <= nearest + thickness))
