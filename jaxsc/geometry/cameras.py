"""Pinhole cameras: intrinsics, extrinsics, projection and back-projection.

Camera frame: OpenCV axes (x right, y down, z forward), metres. Pixel
(u, v) = (column, row) with pixel centres at integer coordinates, so the ray
of pixel (u, v) is `((u - cx) / fx, (v - cy) / fy, 1)`. Depth images hold
z-depth (not ray length), 0 = no measurement. Extrinsics are 4x4
`world_to_camera` matrices unless named otherwise (CONVENTIONS.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Intrinsics:
  """A pinhole camera without distortion.

  Attributes:
    fx, fy: focal lengths in pixels.
    cx, cy: principal point in pixels (pixel centres at integers).
    width, height: image size in pixels.
  """

  fx: float
  fy: float
  cx: float
  cy: float
  width: int
  height: int

  def __post_init__(self):
    if not (self.fx > 0 and self.fy > 0):
      raise ValueError(f"Intrinsics: focal lengths must be > 0, got "
                       f"fx={self.fx}, fy={self.fy}")
    if self.width < 1 or self.height < 1:
      raise ValueError(f"Intrinsics: image size must be >= 1, got "
                       f"{self.width}x{self.height}")

  @property
  def K(self) -> np.ndarray:  # noqa: N802 - the textbook name
    """The `(3, 3)` float64 calibration matrix."""
    return np.array([[self.fx, 0.0, self.cx],
                     [0.0, self.fy, self.cy],
                     [0.0, 0.0, 1.0]])

  @property
  def shape(self) -> tuple[int, int]:
    """`(height, width)`, the shape of an image of this camera."""
    return (self.height, self.width)

  @classmethod
  def from_K(cls, K: np.ndarray, width: int, height: int) -> Intrinsics:  # noqa: N803
    """Builds intrinsics from a `(3, 3)` calibration matrix.

    Args:
      K: `(3, 3)` matrix `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
      width, height: image size in pixels.

    Returns:
      The intrinsics.
    """
    K = np.asarray(K, dtype=np.float64)  # noqa: N806
    if K.shape != (3, 3):
      raise ValueError(f"from_K: K must be (3, 3), got {K.shape}")
    if abs(K[0, 1]) > 1e-9 or not np.allclose(K[2], (0.0, 0.0, 1.0)):
      raise ValueError(f"from_K: K must have zero skew and last row "
                       f"(0, 0, 1), got\n{K}")
    return cls(fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]),
               cy=float(K[1, 2]), width=int(width), height=int(height))

  def scaled(self, factor: float) -> Intrinsics:
    """The same camera with the image resampled by `factor`.

    Pixel centres sit at integer coordinates, so the principal point maps
    as `(c + 0.5) * factor - 0.5`; the field of view is kept.

    Args:
      factor: > 0; e.g. 0.25 renders a 160x120 image of a 640x480 camera.

    Returns:
      The rescaled intrinsics.
    """
    if factor <= 0:
      raise ValueError(f"scaled: factor must be > 0, got {factor}")
    width = max(1, round(self.width * factor))
    height = max(1, round(self.height * factor))
    sx, sy = width / self.width, height / self.height
    return Intrinsics(fx=self.fx * sx, fy=self.fy * sy,
                      cx=(self.cx + 0.5) * sx - 0.5,
                      cy=(self.cy + 0.5) * sy - 0.5,
                      width=width, height=height)


# The Kinect-like camera of the official inference defaults (method brief
# §3.2); the paper's renders most likely used it too.
KINECT = Intrinsics(fx=582.6989, fy=582.6989, cx=320.7906, cy=245.2647,
                    width=640, height=480)


def apply_transform(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
  """Applies a 4x4 affine transform to points (numpy or jax arrays).

  Args:
    transform: `(4, 4)` matrix whose last row is (0, 0, 0, 1).
    points: `(..., 3)` points.

  Returns:
    `(..., 3)` transformed points.
  """
  return points @ transform[:3, :3].T + transform[:3, 3]


def apply_rotation(transform: np.ndarray, vectors: np.ndarray) -> np.ndarray:
  """Applies only the linear part of a 4x4 transform (directions).

  Args:
    transform: `(4, 4)` or `(3, 3)` matrix.
    vectors: `(..., 3)` directions.

  Returns:
    `(..., 3)` transformed directions (not renormalised).
  """
  return vectors @ transform[:3, :3].T


def invert_rigid(transform: np.ndarray) -> np.ndarray:
  """Inverts a rigid 4x4 transform `[R t; 0 1]` as `[R^T -R^T t; 0 1]`.

  Args:
    transform: `(4, 4)` rigid transform (R orthonormal).

  Returns:
    `(4, 4)` float64 inverse.
  """
  transform = np.asarray(transform, dtype=np.float64)
  if transform.shape != (4, 4):
    raise ValueError(f"invert_rigid: transform must be (4, 4), got "
                     f"{transform.shape}")
  rot = transform[:3, :3]
  out = np.eye(4)
  out[:3, :3] = rot.T
  out[:3, 3] = -rot.T @ transform[:3, 3]
  return out


def camera_center(world_to_camera: np.ndarray) -> np.ndarray:
  """The camera's optical centre in world coordinates.

  Args:
    world_to_camera: `(4, 4)` rigid extrinsic.

  Returns:
    `(3,)` float64 centre `-R^T t`.
  """
  return invert_rigid(world_to_camera)[:3, 3]


def _unit(v: np.ndarray, name: str) -> np.ndarray:
  norm = np.linalg.norm(v)
  if norm < 1e-12:
    raise ValueError(f"look_at: {name} has zero length")
  return v / norm


def look_at(eye, target, up=(0.0, 0.0, 1.0), roll: float = 0.0) -> np.ndarray:
  """The OpenCV extrinsic of a camera at `eye` looking at `target`.

  The image's "up" (-y) points as closely as possible along `up`; then the
  camera turns by `roll` about its optical axis.

  Args:
    eye: `(3,)` camera centre in world coordinates.
    target: `(3,)` point on the optical axis.
    up: `(3,)` world direction that appears upwards in the image.
    roll: radians; positive turns the camera clockwise as seen from behind
      it, so the scene turns counter-clockwise in the image.

  Returns:
    `(4, 4)` float64 `world_to_camera`.

  Raises:
    ValueError: if eye == target or the optical axis is parallel to `up`.
  """
  eye = np.asarray(eye, dtype=np.float64)
  forward = _unit(np.asarray(target, dtype=np.float64) - eye, "target - eye")
  right = np.cross(forward, np.asarray(up, dtype=np.float64))
  if np.linalg.norm(right) < 1e-9:
    raise ValueError(f"look_at: the optical axis {forward} is parallel to "
                     f"up={tuple(up)}; pass another up vector")
  right = _unit(right, "forward x up")
  down = np.cross(forward, right)
  c, s = np.cos(roll), np.sin(roll)
  right, down = c * right + s * down, -s * right + c * down
  world_to_camera = np.eye(4)
  world_to_camera[:3, :3] = np.stack([right, down, forward])
  world_to_camera[:3, 3] = -world_to_camera[:3, :3] @ eye
  return world_to_camera


def pixel_rays(intrinsics: Intrinsics, pixels: np.ndarray) -> np.ndarray:
  """Camera-frame rays with unit z of pixels.

  Args:
    intrinsics: the camera.
    pixels: `(k, 2)` (u, v) pixel coordinates.

  Returns:
    `(k, 3)` float64 rays `((u - cx) / fx, (v - cy) / fy, 1)`: a point at
    z-depth d lies at `d * ray`.
  """
  pixels = np.asarray(pixels, dtype=np.float64)
  x = (pixels[:, 0] - intrinsics.cx) / intrinsics.fx
  y = (pixels[:, 1] - intrinsics.cy) / intrinsics.fy
  return np.stack([x, y, np.ones_like(x)], axis=-1)


def backproject(depth: np.ndarray, intrinsics: Intrinsics,
                mask: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
  """Lifts a z-depth image to camera-frame points.

  Args:
    depth: `(h, w)` z-depth in metres, 0 (or non-finite) = no measurement.
    intrinsics: the camera, of size `(w, h)`.
    mask: optional `(h, w)` bool; only True pixels are lifted.

  Returns:
    points: `(k, 3)` float32 camera-frame points, in row-major pixel order.
    pixels: `(k, 2)` int32 (u, v) of each point.
  """
  depth = np.asarray(depth)
  if depth.shape != intrinsics.shape:
    raise ValueError(f"backproject: depth has shape {depth.shape} but the "
                     f"intrinsics are {intrinsics.shape} (h, w)")
  valid = np.isfinite(depth) & (depth > 0)
  if mask is not None:
    if mask.shape != depth.shape:
      raise ValueError(f"backproject: mask shape {mask.shape} != depth "
                       f"shape {depth.shape}")
    valid &= mask
  v, u = np.nonzero(valid)
  pixels = np.stack([u, v], axis=-1).astype(np.int32)
  points = pixel_rays(intrinsics, pixels) * depth[v, u][:, None]
  return points.astype(np.float32), pixels


def project(points: np.ndarray, intrinsics: Intrinsics,
            xnp=np) -> tuple[np.ndarray, np.ndarray]:
  """Projects camera-frame points to pixel coordinates.

  Args:
    points: `(k, 3)` camera-frame points.
    intrinsics: the camera.
    xnp: numpy or jax.numpy.

  Returns:
    uv: `(k, 2)` (u, v) pixel coordinates; NaN for points with z <= 0.
    z: `(k,)` z-depth of each point.
  """
  z = points[..., 2]
  in_front = z > 0
  safe_z = xnp.where(in_front, z, 1.0)
  u = intrinsics.fx * points[..., 0] / safe_z + intrinsics.cx
  v = intrinsics.fy * points[..., 1] / safe_z + intrinsics.cy
  uv = xnp.stack([u, v], axis=-1)
  return xnp.where(in_front[..., None], uv, xnp.nan), z


def depth_from_points(points: np.ndarray,
                      intrinsics: Intrinsics) -> np.ndarray:
  """Splats camera-frame points to a z-buffered depth image.

  Each point lands on its nearest pixel; where several land on one pixel,
  the nearest (smallest z) wins. Points behind the camera or outside the
  image are dropped.

  Args:
    points: `(k, 3)` camera-frame points.
    intrinsics: the camera.

  Returns:
    `(h, w)` float32 z-depth, 0 where no point landed.
  """
  uv, z = project(np.asarray(points, dtype=np.float64), intrinsics)
  with np.errstate(invalid="ignore"):
    pix = np.rint(uv)
  h, w = intrinsics.shape
  ok = (np.isfinite(pix).all(axis=-1) & (pix[:, 0] >= 0) & (pix[:, 0] < w)
        & (pix[:, 1] >= 0) & (pix[:, 1] < h))
  flat = pix[ok, 1].astype(np.int64) * w + pix[ok, 0].astype(np.int64)
  depth = np.full(h * w, np.inf)
  np.minimum.at(depth, flat, z[ok])
  depth[np.isinf(depth)] = 0.0
  return depth.reshape(h, w).astype(np.float32)
