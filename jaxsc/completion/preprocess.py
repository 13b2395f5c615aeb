"""Cleaning a real point cloud before completion, all in numpy.

A real capture holds more than the object: invalid pixels (NaN, inf), the
table it stands on, other objects and stray points. The steps, in order:

1. drop non-finite points (with a warning);
2. crop to an axis-aligned box;
3. remove the table plane (RANSAC; keeps points more than twice the
   inlier distance on the camera's side of the plane, as the official
   `--remove_plane` does);
4. keep the largest cluster (26-connected voxels of side `cluster_gap`: a
   DBSCAN-like grouping that needs no neighbour lists);
5. remove statistical outliers (mean distance to the k nearest neighbours
   above the cloud's mean plus `outlier_std` standard deviations);
6. check that enough points remain and that their size fits a mug at the
   given units, else say which unit flag would.

Lengths are metres unless a docstring says otherwise; points `(n, 3)`.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from jaxsc.geometry import graphs
from jaxsc.io.errors import InputError

# A mug is 5-15 cm (the training range); clouds outside the wide range are
# refused, outside the narrow one completed with a warning.
PLAUSIBLE_EXTENT = (0.03, 0.5)
POSSIBLE_EXTENT = (0.01, 5.0)
_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}


@dataclasses.dataclass(frozen=True)
class Cleanup:
  """Which cleanup steps run, and their parameters (metres).

  Attributes:
    crop: `(lo (3,), hi (3,))` box in the frame of the points `clean` is
      given for cropping, or None.
    remove_plane: remove the dominant plane (the table).
    plane_distance: RANSAC inlier distance (official: 6 mm).
    plane_iterations: RANSAC hypotheses.
    max_plane_tilt_deg: with a known gravity, the plane's normal must lie
      within this angle of vertical, so a mug's flat side is never taken.
    cluster: keep only the largest cluster.
    cluster_gap: voxel side of the clustering; gaps wider than about this
      split clusters.
    remove_outliers: statistical outlier removal.
    outlier_neighbors: k of the outlier test.
    outlier_std: standard deviations above the mean k-NN distance.
    min_points: fewest points a cloud may have after cleanup.
  """

  crop: tuple | None = None
  remove_plane: bool = False
  plane_distance: float = 0.006
  plane_iterations: int = 1000
  max_plane_tilt_deg: float = 30.0
  cluster: bool = False
  cluster_gap: float = 0.01
  remove_outliers: bool = False
  outlier_neighbors: int = 20
  outlier_std: float = 3.0
  min_points: int = 50

  def __post_init__(self):
    for name in ("plane_distance", "cluster_gap", "outlier_std"):
      if not getattr(self, name) > 0:
        raise ValueError(f"Cleanup.{name} must be > 0, got "
                         f"{getattr(self, name)}")
    for name in ("plane_iterations", "outlier_neighbors", "min_points"):
      if getattr(self, name) < 1:
        raise ValueError(f"Cleanup.{name} must be >= 1, got "
                         f"{getattr(self, name)}")
    if self.crop is not None:
      lo, hi = (np.asarray(v, np.float64) for v in self.crop)
      if lo.shape != (3,) or hi.shape != (3,) or not (lo < hi).all():
        raise ValueError(f"Cleanup.crop must be (lo (3,), hi (3,)) with lo "
                         f"< hi, got {self.crop}")


@dataclasses.dataclass(frozen=True)
class Cleaned:
  """The outcome of `clean`.

  Attributes:
    points: `(k, 3)` float64 kept points, in the input frame.
    counts: points left after each step that ran, in order.
    warnings: one-line notes for the user.
    plane: `(4,)` plane `n . p + d = 0` in the gravity-aligned frame (n
      towards the camera), or None.
  """

  points: np.ndarray
  counts: dict
  warnings: tuple[str, ...]
  plane: np.ndarray | None = None


def drop_nonfinite(points: np.ndarray) -> tuple[np.ndarray, int]:
  """Drops rows with NaN or infinite coordinates.

  Args:
    points: `(n, 3)` points.

  Returns:
    `(points (k, 3), n - k)`.
  """
  keep = np.isfinite(points).all(axis=1)
  return points[keep], int((~keep).sum())


def crop_box(points: np.ndarray, lo, hi) -> np.ndarray:
  """Which points lie inside an axis-aligned box.

  Args:
    points: `(n, 3)` points.
    lo: `(3,)` lower corner.
    hi: `(3,)` upper corner.

  Returns:
    `(n,)` bool keep mask.
  """
  lo, hi = np.asarray(lo), np.asarray(hi)
  return ((points >= lo[None, :]) & (points <= hi[None, :])).all(axis=1)


def fit_plane(points: np.ndarray, distance: float, iterations: int,
              rng: np.random.Generator, up=None, max_tilt_deg: float = 90.0,
              sample: int = 4096) -> np.ndarray | None:
  """The plane with most inliers, by RANSAC, refined by least squares.

  All hypotheses are scored at once on a random subset of `sample` points,
  which ranks planes as the full cloud would at a fraction of the cost.

  Args:
    points: `(n, 3)` points.
    distance: inlier distance.
    iterations: number of 3-point hypotheses.
    rng: random generator.
    up: `(3,)` unit up direction, or None for any orientation.
    max_tilt_deg: with `up`, the largest angle between normal and up.
    sample: points the hypotheses are scored on.

  Returns:
    `(4,)` plane `(nx, ny, nz, d)` with unit normal, `n . p + d = 0`, or
    None if no hypothesis is valid.
  """
  n = len(points)
  if n < 3:
    return None
  triples = points[rng.integers(0, n, size=(iterations, 3))]
  normals = np.cross(triples[:, 1] - triples[:, 0],
                     triples[:, 2] - triples[:, 0])
  length = np.linalg.norm(normals, axis=1)
  valid = length > 1e-12
  normals = normals / np.maximum(length, 1e-12)[:, None]
  if up is not None:
    valid &= np.abs(normals @ up) >= np.cos(np.deg2rad(max_tilt_deg))
  if not valid.any():
    return None
  normals = normals[valid]
  offsets = -np.sum(normals * triples[valid, 0], axis=1)
  scored = points[rng.choice(n, min(n, sample), replace=False)]
  counts = (np.abs(scored @ normals.T + offsets[None, :]) <= distance).sum(0)
  best = np.argmax(counts)
  plane = np.append(normals[best], offsets[best])
  return _refine_plane(points, plane, distance, up, max_tilt_deg)


def _refine_plane(points, plane, distance, up, max_tilt_deg) -> np.ndarray:
  """Least-squares plane through the inliers of `plane`."""
  inliers = points[np.abs(points @ plane[:3] + plane[3]) <= distance]
  if len(inliers) < 3:
    return plane
  centre = inliers.mean(axis=0)
  normal = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
  if up is not None and abs(normal @ up) < np.cos(np.deg2rad(max_tilt_deg)):
    return plane
  return np.append(normal, -normal @ centre)


def above_plane(points: np.ndarray, plane: np.ndarray, viewpoint,
                margin: float) -> np.ndarray:
  """`(n,)` bool: points more than `margin` from the plane, viewpoint side.

  Args:
    points: `(n, 3)` points.
    plane: `(4,)` from `fit_plane`.
    viewpoint: `(3,)` the camera centre, which sees the object from the
      table's upper side.
    margin: distance a kept point must clear.

  Returns:
    The keep mask.
  """
  side = np.sign(plane[:3] @ np.asarray(viewpoint) + plane[3]) or 1.0
  return side * (points @ plane[:3] + plane[3]) > margin


def cluster_labels(points: np.ndarray, gap: float) -> np.ndarray:
  """Connected components of the points' occupied voxels (26-neighbours).

  Args:
    points: `(n, 3)` points, `n >= 1`.
    gap: voxel side.

  Returns:
    `(n,)` int component label of each point.
  """
  cells = np.floor(points / gap).astype(np.int64)
  cells -= cells.min(axis=0) - 1
  span = cells.max(axis=0) + 2
  if np.prod(span.astype(np.float64)) > 2.0 ** 62:
    raise ValueError(f"the cloud spans too many {gap} m cells to cluster; "
                     "crop it first")
  uniq, inverse = np.unique(cells, axis=0, return_inverse=True)
  codes = _encode(uniq, span)
  order = np.argsort(codes)
  codes = codes[order]
  rows, cols = [], []
  # Half of the 26 offsets: the graph is undirected.
  for offset in itertools.product((-1, 0, 1), repeat=3):
    if offset <= (0, 0, 0):
      continue
    target = _encode(uniq + np.asarray(offset), span)
    pos = np.minimum(np.searchsorted(codes, target), len(codes) - 1)
    hit = codes[pos] == target
    rows.append(np.flatnonzero(hit))
    cols.append(order[pos[hit]])
  rows, cols = np.concatenate(rows), np.concatenate(cols)
  labels = graphs.connected_components(len(uniq), np.stack([rows, cols], 1))
  return labels[inverse.ravel()]


def _encode(cells: np.ndarray, span: np.ndarray) -> np.ndarray:
  return (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]


def largest_cluster(points: np.ndarray, gap: float) -> np.ndarray:
  """The points of the cluster with most points (`cluster_labels`).

  Args:
    points: `(n, 3)` points, `n >= 1`.
    gap: voxel side of the clustering.

  Returns:
    `(n,)` bool keep mask.
  """
  labels = cluster_labels(points, gap)
  return labels == np.argmax(np.bincount(labels))


def statistical_inliers(points: np.ndarray, neighbors: int,
                        std_ratio: float) -> np.ndarray:
  """`(n,)` bool: points whose mean k-NN distance is not unusually large.

  Args:
    points: `(n, 3)` points.
    neighbors: k.
    std_ratio: a point is an outlier above `mean + std_ratio * std` of the
      mean k-NN distances.

  Returns:
    The keep mask.
  """
  k = min(neighbors, len(points) - 1)
  if k < 1:
    return np.ones(len(points), bool)
  # Imported here: scipy is 0.4 s of start-up that a run without
  # --remove_outliers does not need.
  import scipy.spatial

  dist, _ = scipy.spatial.cKDTree(points).query(points, k=k + 1)
  mean = dist[:, 1:].mean(axis=1)
  return mean <= mean.mean() + std_ratio * mean.std()


def check_scale(points: np.ndarray, units: str, source: str,
                kind: str = "cloud") -> list[str]:
  """Checks that the cloud's size fits a mug; suggests a unit flag if not.

  Args:
    points: `(n, 3)` points in metres.
    units: the unit the caller's values were read in.
    source: the input's name.
    kind: "cloud" or "depth" (depth PNGs are millimetres by format).

  Returns:
    Warnings for a plausible but unusual size.

  Raises:
    InputError: if the size is impossible for a mug at these units.
  """
  extent = float(np.ptp(points, axis=0).max())
  lo, hi = POSSIBLE_EXTENT
  if lo <= extent <= hi:
    if PLAUSIBLE_EXTENT[0] <= extent <= PLAUSIBLE_EXTENT[1]:
      return []
    return [f"the cloud spans {extent:.3g} m, unusual for a mug (5-15 cm); "
            f"crop it (--crop, --remove_plane, --cluster) or check --units"]
  raw = extent / _UNITS[units]
  fits = [u for u, s in _UNITS.items()
          if PLAUSIBLE_EXTENT[0] <= raw * s <= PLAUSIBLE_EXTENT[1]]
  size = "small" if extent < lo else "large"
  hint = (f"; if its values are in {fits[0]}, pass --units {fits[0]}"
          if fits and fits[0] != units and kind == "cloud" else "")
  raise InputError(source, f"the cloud spans {extent:.3g} m at --units "
                   f"{units}: far too {size} to be a mug{hint}")


def clean(points: np.ndarray, cleanup: Cleanup, *, source: str,
          units: str = "m", kind: str = "cloud", camera_to_gravity=None,
          gravity_known: bool = False, crop_transform=None,
          rng: np.random.Generator | None = None) -> Cleaned:
  """Runs the cleanup steps on a camera-frame cloud (module docstring).

  Args:
    points: `(n, 3)` camera-frame points in metres.
    cleanup: the steps.
    source: the input's name for errors and warnings.
    units: the caller's unit, for the scale check's hint.
    kind: "cloud" or "depth".
    camera_to_gravity: `(4, 4)` rotation to the gravity-aligned frame, in
      which the table plane is fitted (identity if None).
    gravity_known: whether that frame was measured (then the plane must be
      near horizontal) or assumed.
    crop_transform: `(4, 4)` map from the camera frame to the frame of
      `cleanup.crop` (identity if None).
    rng: random generator of the RANSAC (seed 0 if None).

  Returns:
    The `Cleaned` cloud.

  Raises:
    InputError: for an empty cloud, too few points or an impossible size.
  """
  rng = np.random.default_rng(0) if rng is None else rng
  points = np.asarray(points, np.float64)
  if points.ndim != 2 or points.shape[1] != 3:
    raise InputError(source, f"expected (n, 3) points, got {points.shape}")
  if len(points) == 0:
    raise InputError(source, "the point cloud is empty")
  warnings, counts = [], {"input": len(points)}
  points, dropped = drop_nonfinite(points)
  if dropped:
    warnings.append(f"dropped {dropped} of {counts['input']} points with "
                    "NaN or infinite coordinates")
  counts["finite"] = len(points)
  _require(points, cleanup.min_points, source, "finite points")
  plane = None
  if cleanup.crop is not None:
    frame = points if crop_transform is None else _apply(crop_transform,
                                                         points)
    points = points[crop_box(frame, *cleanup.crop)]
    counts["crop"] = len(points)
    _require(points, cleanup.min_points, source, "points inside the crop box")
  if cleanup.remove_plane:
    before = points
    points, plane, note = _remove_plane(points, cleanup, camera_to_gravity,
                                        gravity_known, rng)
    counts["plane"] = len(points)
    if gravity_known:  # the removed table says which way is up
      warnings.extend(check_gravity(before, camera_to_gravity, cleanup,
                                    plane=plane, fitted=True))
    warnings.extend(note)
    _require(points, cleanup.min_points, source, "points above the plane")
  elif gravity_known:
    warnings.extend(check_gravity(points, camera_to_gravity, cleanup))
  if cleanup.cluster:
    points = points[largest_cluster(points, cleanup.cluster_gap)]
    counts["cluster"] = len(points)
  if cleanup.remove_outliers:
    points = points[statistical_inliers(points, cleanup.outlier_neighbors,
                                        cleanup.outlier_std)]
    counts["outliers"] = len(points)
  _require(points, cleanup.min_points, source, "points after cleanup")
  warnings.extend(check_scale(points, units, source, kind))
  return Cleaned(points, counts, tuple(warnings), plane)


def _apply(transform, points):
  transform = np.asarray(transform, np.float64)
  return points @ transform[:3, :3].T + transform[:3, 3]


def _require(points, minimum: int, source: str, what: str) -> None:
  if len(points) < minimum:
    raise InputError(source, f"only {len(points)} {what}; at least "
                     f"{minimum} are needed")


# A table for the gravity check: at least this share of the points within
# the inlier distance of one near-horizontal plane.
TABLE_FRACTION = 0.2
FLIPPED_GRAVITY = (
  "the table plane under the object lies above it in the given "
  "orientation: gravity looks upside down (--gravity points DOWN, towards "
  "the floor; an accelerometer reads +g UP: give a raw reading as "
  "--accelerometer; --extrinsic / --pose are camera_to_world in a z-up "
  "world)")


def check_gravity(points: np.ndarray, camera_to_gravity, cleanup: Cleanup,
                  *, plane: np.ndarray | None = None,
                  fitted: bool = False) -> list[str]:
  """A warning when a supplied gravity points against the evident up.

  A camera looks at an object on a table from the table's upper side, so
  a dominant plane (`TABLE_FRACTION` of the points, within
  `cleanup.max_plane_tilt_deg` of horizontal either way up) with the camera
  and most other points on one side says which way is up. If that side is
  down in the gravity-aligned frame, the given orientation is upside down.
  Clouds without such a plane (an object cropped from its table) say
  nothing.

  Args:
    points: `(n, 3)` camera-frame points, metres.
    camera_to_gravity: `(4, 4)` from the supplied orientation.
    cleanup: the plane's inlier distance and tilt.
    plane: with `fitted`, the table `--remove_plane` already fitted in the
      gravity-aligned frame (`fit_plane`'s form; None: it found none).
    fitted: use `plane` instead of fitting one here.

  Returns:
    `[FLIPPED_GRAVITY]` or `[]`.
  """
  gravity_points = _apply(camera_to_gravity, points)
  if not fitted:
    # Its own generator: a check must not change what the caller's draws
    # (the resampling after cleanup) give.
    plane = fit_plane(gravity_points, cleanup.plane_distance,
                      cleanup.plane_iterations // 4,
                      np.random.default_rng(0), up=np.array([0.0, 0.0, 1.0]),
                      max_tilt_deg=cleanup.max_plane_tilt_deg)
  if plane is None:
    return []
  distance = gravity_points @ plane[:3] + plane[3]
  on_plane = np.abs(distance) <= cleanup.plane_distance
  if on_plane.mean() < TABLE_FRACTION or plane[3] == 0.0:
    return []
  # The camera centre (the origin) fixes the table's upper side.
  up = np.sign(plane[3]) * plane[:3]
  above = np.sign(plane[3]) * distance[~on_plane] > 0.0
  if up[2] < 0.0 and above.mean() >= 0.8:
    return [FLIPPED_GRAVITY]
  return []


def _remove_plane(points, cleanup, camera_to_gravity, gravity_known, rng):
  """Points above the table plane, the plane, and any warning."""
  rotation = (np.eye(4) if camera_to_gravity is None
              else np.asarray(camera_to_gravity, np.float64))
  gravity_points = _apply(rotation, points)
  up = np.array([0.0, 0.0, 1.0]) if gravity_known else None
  plane = fit_plane(gravity_points, cleanup.plane_distance,
                    cleanup.plane_iterations, rng, up=up,
                    max_tilt_deg=cleanup.max_plane_tilt_deg)
  if plane is None:
    return points, None, ["--remove_plane found no plane; nothing removed"]
  # The camera centre is the gravity frame's origin.
  keep = above_plane(gravity_points, plane, np.zeros(3),
                     2.0 * cleanup.plane_distance)
  return points[keep], plane, []
