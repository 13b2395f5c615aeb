"""The gravity-aligned frame and the net frame (CONVENTIONS.md, "Frames").

Gravity-aligned frame: origin at the camera centre, z up (against gravity),
x the horizontal projection of the camera's optical axis, y = z cross x. It
removes the camera's pitch and roll but keeps its azimuth, so the side of the
object hidden from the camera is always towards +x; this is the official
code's `Rotate(x, pitch)` step (method brief §3.5) stated without Euler
angles.

Net frame: the gravity-aligned frame translated by the bounding-box centre of
the input cloud and divided by its max bounding-box extent. It needs nothing
but the input, so training and inference agree.

Pure numpy (`xnp=np` where the math also runs under jit).
"""

from __future__ import annotations

import numpy as np

# Gravity in the camera frame of an upright camera (image rows pointing
# down): OpenCV's +y.
UPRIGHT_GRAVITY = (0.0, 1.0, 0.0)

# Below this horizontal length of the unit optical axis (the camera is within
# ~0.06 degrees of looking straight up or down) the axis has no usable
# azimuth, and the image's up axis (-y) defines x instead.
_VERTICAL_AXIS_EPS = 1e-3


def _horizontal(v: np.ndarray, up: np.ndarray) -> np.ndarray:
  return v - np.dot(v, up) * up


def camera_to_gravity_from_gravity(gravity_cam=UPRIGHT_GRAVITY) -> np.ndarray:
  """The camera -> gravity-aligned transform from a measured gravity.

  When the optical axis is (nearly) vertical its horizontal projection is
  undefined; then x is the horizontal projection of the image's up axis
  (camera -y) instead: the direction the top of the image points to, which
  is where the optical axis tilts when the camera pitches up from vertical.

  Args:
    gravity_cam: `(3,)` gravity in camera coordinates, pointing down (e.g.
      an IMU reading); any length > 0. The default, camera +y, is an
      upright camera looking horizontally.

  Returns:
    `(4, 4)` float64 rotation taking camera-frame points to the
    gravity-aligned frame (zero translation: both share the origin).

  Raises:
    ValueError: if `gravity_cam` is not a finite non-zero 3-vector.
  """
  g = np.asarray(gravity_cam, dtype=np.float64)
  if g.shape != (3,) or not np.isfinite(g).all():
    raise ValueError(f"gravity_cam must be a finite (3,) vector, got "
                     f"{gravity_cam!r}")
  norm = np.linalg.norm(g)
  if norm < 1e-12:
    raise ValueError("gravity_cam has zero length")
  up = -g / norm
  x = _horizontal(np.array([0.0, 0.0, 1.0]), up)
  if np.linalg.norm(x) < _VERTICAL_AXIS_EPS:
    x = _horizontal(np.array([0.0, -1.0, 0.0]), up)
  x /= np.linalg.norm(x)
  y = np.cross(up, x)
  out = np.eye(4)
  out[:3, :3] = np.stack([x, y, up])
  return out


def camera_to_gravity_from_extrinsic(camera_to_world: np.ndarray
                                     ) -> np.ndarray:
  """The camera -> gravity-aligned transform from a z-up world pose.

  Args:
    camera_to_world: `(4, 4)` rigid pose of the camera in a world frame
      whose z axis points up (the robot frame).

  Returns:
    `(4, 4)` float64 rotation taking camera-frame points to the
    gravity-aligned frame; see `camera_to_gravity_from_gravity` for a
    vertical optical axis.
  """
  camera_to_world = np.asarray(camera_to_world, dtype=np.float64)
  if camera_to_world.shape != (4, 4):
    raise ValueError(f"camera_to_world must be (4, 4), got "
                     f"{camera_to_world.shape}")
  # World down, expressed in camera coordinates: R^T (0, 0, -1).
  gravity_cam = -camera_to_world[2, :3]
  return camera_to_gravity_from_gravity(gravity_cam)


def net_normalisation(points: np.ndarray, mask: np.ndarray | None = None,
                      xnp=np) -> tuple[np.ndarray, np.ndarray]:
  """The net frame's centre and scale: bbox centre and max bbox extent.

  Args:
    points: `(n, 3)` gravity-aligned input points.
    mask: optional `(n,)` bool, True for real points (padding ignored).
    xnp: numpy or jax.numpy; only numpy checks for degenerate input.

  Returns:
    center: `(3,)` bounding-box centre of the real points.
    scale: `()` their max bounding-box extent.

  Raises:
    ValueError: (numpy only) if no real point is given or the real points
      have zero extent.
  """
  if mask is None:
    lo, hi = points.min(axis=0), points.max(axis=0)
  else:
    if xnp is np and not np.any(mask):
      raise ValueError("net_normalisation: mask selects no point")
    lo = xnp.where(mask[:, None], points, xnp.inf).min(axis=0)
    hi = xnp.where(mask[:, None], points, -xnp.inf).max(axis=0)
  scale = (hi - lo).max()
  if xnp is np and not scale > 0:
    raise ValueError(f"net_normalisation: points have zero extent "
                     f"(bbox {lo} .. {hi})")
  return (lo + hi) / 2, scale


def to_net(points: np.ndarray, center: np.ndarray,
           scale: np.ndarray) -> np.ndarray:
  """Gravity-aligned frame -> net frame (numpy or jax arrays).

  Args:
    points: `(..., 3)` gravity-aligned points.
    center: `(3,)` from `net_normalisation`.
    scale: `()` from `net_normalisation`.

  Returns:
    `(..., 3)` net-frame points.
  """
  return (points - center) / scale


def from_net(points: np.ndarray, center: np.ndarray,
             scale: np.ndarray) -> np.ndarray:
  """Net frame -> gravity-aligned frame, the inverse of `to_net`.

  Args:
    points: `(..., 3)` net-frame points.
    center: `(3,)` from `net_normalisation`.
    scale: `()` from `net_normalisation`.

  Returns:
    `(..., 3)` gravity-aligned points.
  """
  return points * scale + center


def resample(points: np.ndarray, num: int, rng: np.random.Generator
             ) -> tuple[np.ndarray, np.ndarray]:
  """Exactly `num` points: a random subset, or all plus masked padding.

  The network's input size is fixed; training (`data.pipeline`) and
  completion (`completion.prepare`) both resample with this, before
  `net_normalisation` of the kept points.

  Args:
    points: `(k, 3)` points, k >= 1.
    num: how many to return.
    rng: random generator.

  Returns:
    points: `(num, 3)` float32; padded rows repeat real points (any value
      would do, they are masked).
    mask: `(num,)` bool, True for real points.
  """
  k = len(points)
  if k == 0:
    raise ValueError("resample: the cloud has no point")
  if k >= num:
    pick = rng.choice(k, size=num, replace=False)
    return points[pick].astype(np.float32), np.ones(num, bool)
  order = np.concatenate([rng.permutation(k), np.zeros(num - k, np.int64)])
  mask = np.arange(num) < k
  return points[order].astype(np.float32), mask
