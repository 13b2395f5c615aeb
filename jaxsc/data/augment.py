"""Algorithm 1's online noise on a rendered point cloud (lines 5-10).

A depth sensor loses and blurs surfaces seen at grazing angles. Per point,
with s the cosine between its normal and its viewing ray:

1. remove it when |s| < u, u ~ U(removal_range) drawn per point;
2. add N(0, edge_noise^2) when |s| < u', a fresh u' ~ U(edge_range);
3. add N(0, noise^2) to every point.

Choices, and why (method brief §3.4, §8.4, §10.2):
- Thresholds U(0.2, 0.8), the official code's, not the paper's U(0, 1):
  U(0, 1) removes points in proportion to 1 - |s| over the whole surface,
  thinning even fairly frontal regions, while U(0.2, 0.8) always keeps
  |s| >= 0.8 and always drops |s| < 0.2.
- The code's order (removal, edge noise, Gaussian noise), not the paper's
  (noise first); the noise is isotropic, so only the removal order matters,
  and removal depends on normals only.
- Both sigmas are relative to the max bbox extent of the input cloud, not
  metres: objects span 5-15 cm, so a fixed metric sigma would mean 3x
  different noise across sizes. The code's Gaussian sigma is relative to the
  input extent already (0.005); its edge sigma 0.01 is absolute in the
  unit-size object frame, i.e. 0.01 object extents, and the input extent is
  the closest quantity that needs no ground truth.
- The cosine uses each point's viewing ray (the paper's camera position;
  the code's optical axis differs at the image border only).
- At least `min_points` points survive (the most frontal ones), so a view
  is never emptied.

Pure numpy functions of explicit arguments and a `np.random.Generator`.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
  """Algorithm 1's noise; `None` or False switches a step off.

  Attributes:
    noise: Gaussian sigma for every point, in input extents.
    edge_noise: extra Gaussian sigma at grazing angles, in input extents.
    remove_grazing: whether to remove points at grazing angles.
    removal_range: the per-point removal threshold's uniform range on |s|.
    edge_range: the per-point edge-noise threshold's uniform range on |s|.
    min_points: removal keeps at least this many points (all, if fewer).
  """

  noise: float | None = 0.005
  edge_noise: float | None = 0.01
  remove_grazing: bool = True
  removal_range: tuple[float, float] = (0.2, 0.8)
  edge_range: tuple[float, float] = (0.2, 0.8)
  min_points: int = 64

  def __post_init__(self):
    for name in ("removal_range", "edge_range"):
      lo, hi = getattr(self, name)
      if not 0.0 <= lo <= hi <= 1.0:
        raise ValueError(f"AugmentConfig.{name} must satisfy 0 <= low <= "
                         f"high <= 1, got {(lo, hi)}")
    for name in ("noise", "edge_noise"):
      value = getattr(self, name)
      if value is not None and value < 0:
        raise ValueError(f"AugmentConfig.{name} must be >= 0, got {value}")
    if self.min_points < 1:
      raise ValueError(f"AugmentConfig.min_points must be >= 1, got "
                       f"{self.min_points}")


def view_cosine(points: np.ndarray, normals: np.ndarray,
                camera_center=(0.0, 0.0, 0.0)) -> np.ndarray:
  """|cos| of the angle between each normal and its viewing ray.

  Args:
    points: `(k, 3)` points.
    normals: `(k, 3)` normals (any length > 0).
    camera_center: `(3,)` camera centre in the points' frame (the origin
      for camera-frame points).

  Returns:
    `(k,)` float values in [0, 1]; 1 = seen head-on.
  """
  rays = np.asarray(points, np.float64) - np.asarray(camera_center)
  dot = np.abs(np.einsum("ij,ij->i", rays, normals))
  norms = np.linalg.norm(rays, axis=-1) * np.linalg.norm(normals, axis=-1)
  return np.clip(dot / np.maximum(norms, 1e-12), 0.0, 1.0)


def grazing_keep_mask(cosine: np.ndarray, rng: np.random.Generator,
                      threshold_range: tuple[float, float],
                      min_points: int) -> np.ndarray:
  """Which points survive removal at grazing angles.

  Args:
    cosine: `(k,)` |cos| from `view_cosine`.
    rng: random generator.
    threshold_range: a point survives iff |s| >= u, u ~ U(range).
    min_points: if fewer survive, the `min_points` largest |s| are kept.

  Returns:
    `(k,)` bool keep mask.
  """
  keep = cosine >= rng.uniform(*threshold_range, size=cosine.shape)
  if keep.sum() < min(min_points, len(cosine)):
    keep = np.zeros_like(keep)
    keep[np.argsort(-cosine, kind="stable")[:min_points]] = True
  return keep


def add_edge_noise(points: np.ndarray, cosine: np.ndarray,
                   rng: np.random.Generator, sigma: float,
                   threshold_range: tuple[float, float]) -> np.ndarray:
  """Adds N(0, sigma^2) to points with |s| < u, u ~ U(range) per point.

  Args:
    points: `(k, 3)` points.
    cosine: `(k,)` |cos| from `view_cosine`.
    rng: random generator.
    sigma: noise standard deviation, in the points' units.
    threshold_range: the per-point threshold's uniform range.

  Returns:
    `(k, 3)` noisy points (a new array).
  """
  grazing = cosine < rng.uniform(*threshold_range, size=cosine.shape)
  noise = rng.normal(scale=sigma, size=points.shape)
  return points + noise * grazing[:, None]


def add_gaussian_noise(points: np.ndarray, rng: np.random.Generator,
                       sigma: float) -> np.ndarray:
  """Adds N(0, sigma^2) to every coordinate.

  Args:
    points: `(k, 3)` points.
    rng: random generator.
    sigma: standard deviation, in the points' units.

  Returns:
    `(k, 3)` noisy points (a new array).
  """
  return points + rng.normal(scale=sigma, size=points.shape)


def extent(points: np.ndarray) -> float:
  """Max bounding-box extent of `(k, 3)` points (0 for fewer than 2)."""
  if len(points) < 2:
    return 0.0
  return float(np.ptp(points, axis=0).max())


def augment(points: np.ndarray, normals: np.ndarray,
            rng: np.random.Generator,
            config: AugmentConfig = AugmentConfig(),
            camera_center=(0.0, 0.0, 0.0)) -> np.ndarray:
  """Algorithm 1's noise: grazing removal, edge noise, Gaussian noise.

  Args:
    points: `(k, 3)` rendered points (e.g. `View.points_cam`).
    normals: `(k, 3)` their normals, same frame.
    rng: random generator.
    config: the noise settings.
    camera_center: `(3,)` camera centre in that frame.

  Returns:
    `(k', 3)` float32 augmented points, `min(k, config.min_points) <= k' <=
    k`, in the input order.
  """
  points = np.asarray(points, np.float64)
  if points.ndim != 2 or points.shape[-1] != 3:
    raise ValueError(f"augment: points must be (k, 3), got {points.shape}")
  if normals.shape != points.shape:
    raise ValueError(f"augment: normals {normals.shape} must match points "
                     f"{points.shape}")
  scale = extent(points)
  cosine = view_cosine(points, normals, camera_center)
  if config.remove_grazing:
    keep = grazing_keep_mask(cosine, rng, config.removal_range,
                             config.min_points)
    points, cosine = points[keep], cosine[keep]
  if config.edge_noise:
    points = add_edge_noise(points, cosine, rng, config.edge_noise * scale,
                            config.edge_range)
  if config.noise:
    points = add_gaussian_noise(points, rng, config.noise * scale)
  return points.astype(np.float32)
