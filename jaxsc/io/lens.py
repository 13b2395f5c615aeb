"""Lens distortion of a depth camera: the Brown-Conrady model and its inverse.

A distorted camera maps the ideal (pinhole) normalised image point
`(x, y) = (X / Z, Y / Z)` to the observed one `(xd, yd)` by OpenCV's
model, whose coefficients arrive in OpenCV's order `k1 k2 p1 p2 [k3 [k4 k5
k6]]` (ROS `plumb_bob` and `rational_polynomial`, Kalibr
`radial-tangential`, RealSense `brown_conrady`):

  r2 = x^2 + y^2
  g  = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
  xd = x g + 2 p1 x y + p2 (r2 + 2 x^2)
  yd = y g + p1 (r2 + 2 y^2) + 2 p2 x y

and the pixel is `(fx xd + cx, fy yd + cy)`. A depth pixel `(u, v)` holding
z-depth `d` is the point `d * (x, y, 1)` where `(x, y)` is the undistorted
point of `((u - cx) / fx, (v - cy) / fy)`: the inverse of the model, solved
by Newton's method for every pixel at once. RealSense's
`inverse_brown_conrady` stores the inverse directly: its coefficients map
observed points to ideal ones by the same formula.

Fisheye / equidistant, Kannala-Brandt, F-theta and RealSense's
`modified_brown_conrady` are refused (`UNSUPPORTED`) rather than ignored.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxsc.geometry import cameras

# Model names (lower case, RealSense's "distortion." prefix removed) and
# whether their coefficients describe the forward (ideal -> observed) map.
FORWARD_MODELS = ("plumb_bob", "rational_polynomial", "radial-tangential",
                  "radtan", "brown_conrady", "opencv", "pinhole")
INVERSE_MODELS = ("inverse_brown_conrady",)
NO_DISTORTION = ("none", "", "no_distortion")
UNSUPPORTED = ("equidistant", "fisheye", "kannala_brandt", "kannala_brandt4",
               "ftheta", "modified_brown_conrady", "omni", "double_sphere")
NUM_COEFFICIENTS = 8
# Newton converges quadratically from the observed point for any lens a
# depth camera has; points it cannot invert (beyond the fold of a strongly
# barrel-distorted model) are reported, not silently kept.
_ITERATIONS = 20
_TOLERANCE = 1e-12


@dataclasses.dataclass(frozen=True)
class Distortion:
  """Lens distortion coefficients in OpenCV's order.

  Attributes:
    model: the model's name as given (e.g. "plumb_bob").
    coefficients: `(8,)` k1 k2 p1 p2 k3 k4 k5 k6, zero-padded.
    inverse: True if the coefficients map observed points to ideal ones
      (RealSense `inverse_brown_conrady`).
  """

  model: str
  coefficients: tuple[float, ...]
  inverse: bool = False

  def __post_init__(self):
    if len(self.coefficients) != NUM_COEFFICIENTS:
      raise ValueError(f"Distortion: expected {NUM_COEFFICIENTS} "
                       f"coefficients, got {len(self.coefficients)}")


def model_name(model) -> str:
  """A distortion model's name, lower case, without RealSense's prefix."""
  name = str(model).strip().lower()
  return name.removeprefix("distortion.").removeprefix("rs2_distortion_")


def make_distortion(model, coefficients) -> Distortion | None:
  """The distortion of a model name and its coefficients.

  Args:
    model: the model's name (None: OpenCV's, as ROS files without a name).
    coefficients: up to 8 numbers k1 k2 p1 p2 k3 k4 k5 k6; more (thin
      prism, tilt) only if those are zero.

  Returns:
    The distortion, or None if there is none (model "none", no or all-zero
    coefficients, whatever the model).

  Raises:
    ValueError: for an unsupported model or unusable coefficients; the
      message names the model.
  """
  values = np.asarray(coefficients if coefficients is not None else [],
                      np.float64).ravel()
  name = "plumb_bob" if model is None else model_name(model)
  if name in NO_DISTORTION or not np.any(values):
    return None
  if name in UNSUPPORTED or name not in FORWARD_MODELS + INVERSE_MODELS:
    raise ValueError(f"lens distortion model {str(model)!r} is not "
                     f"supported (supported: plumb_bob, "
                     f"rational_polynomial, radial-tangential, "
                     f"brown_conrady, inverse_brown_conrady); undistort the "
                     f"depth image first, or give zero coefficients if it "
                     f"is already undistorted")
  if values.size < 4:
    raise ValueError(f"{name} distortion needs at least 4 coefficients "
                     f"(k1 k2 p1 p2), got {values.size}")
  if values.size > NUM_COEFFICIENTS and np.any(values[NUM_COEFFICIENTS:]):
    raise ValueError(f"{name} distortion with thin-prism or tilt terms "
                     f"(coefficients after the 8th) is not supported")
  padded = np.zeros(NUM_COEFFICIENTS)
  count = min(values.size, NUM_COEFFICIENTS)
  padded[:count] = values[:count]
  return Distortion(model=str(model), coefficients=tuple(padded.tolist()),
                    inverse=name in INVERSE_MODELS)


def _brown_conrady(xy: np.ndarray, c: np.ndarray, jacobian: bool = False):
  """OpenCV's forward model of `(k, 2)` points, and its `(k, 2, 2)`
  Jacobian if asked."""
  k1, k2, p1, p2, k3, k4, k5, k6 = c
  x, y = xy[:, 0], xy[:, 1]
  r2 = x * x + y * y
  a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
  b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
  g = a / b
  out = np.stack([x * g + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                  y * g + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=-1)
  if not jacobian:
    return out
  da = k1 + r2 * (2 * k2 + 3 * k3 * r2)
  db = k4 + r2 * (2 * k5 + 3 * k6 * r2)
  dg = (da * b - a * db) / (b * b)  # d g / d r2
  jac = np.empty(xy.shape[:1] + (2, 2))
  jac[:, 0, 0] = g + 2 * x * x * dg + 2 * p1 * y + 6 * p2 * x
  jac[:, 0, 1] = 2 * x * y * dg + 2 * p1 * x + 2 * p2 * y
  jac[:, 1, 0] = 2 * x * y * dg + 2 * p1 * x + 2 * p2 * y
  jac[:, 1, 1] = g + 2 * y * y * dg + 6 * p1 * y + 2 * p2 * x
  return out, jac


def distort(xy: np.ndarray, distortion: Distortion) -> np.ndarray:
  """Ideal normalised image points to observed (distorted) ones.

  Args:
    xy: `(k, 2)` ideal points `(X / Z, Y / Z)`.
    distortion: the lens.

  Returns:
    `(k, 2)` float64 observed normalised points.
  """
  xy = np.asarray(xy, np.float64).reshape(-1, 2)
  c = np.asarray(distortion.coefficients)
  if distortion.inverse:
    return _solve(xy, c)[0]
  return _brown_conrady(xy, c)


def undistort(xy: np.ndarray, distortion: Distortion
              ) -> tuple[np.ndarray, np.ndarray]:
  """Observed normalised image points to ideal ones (the model's inverse).

  Args:
    xy: `(k, 2)` observed points `((u - cx) / fx, (v - cy) / fy)`.
    distortion: the lens.

  Returns:
    ideal: `(k, 2)` float64 ideal points; NaN where the model has no
      inverse near the point.
    converged: `(k,)` bool, False where it was not found.
  """
  xy = np.asarray(xy, np.float64).reshape(-1, 2)
  c = np.asarray(distortion.coefficients)
  if distortion.inverse:
    return _brown_conrady(xy, c), np.ones(len(xy), bool)
  return _solve(xy, c)


def _solve(target: np.ndarray, c: np.ndarray):
  """Newton's method for `_brown_conrady(x) = target`, from `target`."""
  x = target.copy()
  for _ in range(_ITERATIONS):
    value, jac = _brown_conrady(x, c, jacobian=True)
    residual = value - target
    if np.nanmax(np.abs(residual), initial=0.0) < _TOLERANCE:
      break
    det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
      step = np.stack([jac[:, 1, 1] * residual[:, 0]
                       - jac[:, 0, 1] * residual[:, 1],
                       jac[:, 0, 0] * residual[:, 1]
                       - jac[:, 1, 0] * residual[:, 0]], axis=-1) / det[:,
                                                                         None]
    x = x - step
  with np.errstate(invalid="ignore", over="ignore"):
    error = np.abs(_brown_conrady(x, c) - target).max(axis=-1)
  # A sign change of the Jacobian means Newton crossed the model's fold:
  # a second, spurious preimage, as wrong as no answer.
  det = np.linalg.det(_brown_conrady(np.nan_to_num(x), c, True)[1])
  converged = np.isfinite(error) & (error < 1e-9) & (det > 0)
  x[~converged] = np.nan
  return x, converged


def pixel_rays(intrinsics: cameras.Intrinsics, pixels: np.ndarray,
               distortion: Distortion | None
               ) -> tuple[np.ndarray, np.ndarray]:
  """Camera-frame rays with unit z of the pixels of a distorted camera.

  Args:
    intrinsics: the camera's pinhole part.
    pixels: `(k, 2)` (u, v) pixel coordinates.
    distortion: its lens, or None for a pinhole camera.

  Returns:
    rays: `(k, 3)` float64 rays `(x, y, 1)`: a point at z-depth d lies at
      `d * ray`; NaN rows where the lens model cannot be inverted.
    valid: `(k,)` bool, False for those rows.
  """
  rays = cameras.pixel_rays(intrinsics, pixels)
  if distortion is None:
    return rays, np.ones(len(rays), bool)
  ideal, valid = undistort(rays[:, :2], distortion)
  rays[:, :2] = ideal
  rays[~valid] = np.nan
  return rays, valid


def backproject(depth: np.ndarray, intrinsics: cameras.Intrinsics,
                distortion: Distortion | None,
                mask: np.ndarray | None = None
                ) -> tuple[np.ndarray, int]:
  """Lifts a z-depth image of a distorted camera to camera-frame points.

  Args:
    depth: `(h, w)` z-depth in metres, 0 (or non-finite) = no measurement.
    intrinsics: the camera's pinhole part, of size `(w, h)`.
    distortion: its lens, or None (then exactly `cameras.backproject`).
    mask: optional `(h, w)` bool; only True pixels are lifted.

  Returns:
    points: `(k, 3)` float32 camera-frame points in row-major pixel order;
      NaN rows where the lens model could not be inverted.
    failed: how many pixels those are.
  """
  points, pixels = cameras.backproject(depth, intrinsics, mask)
  if distortion is None:
    return points, 0
  rays, valid = pixel_rays(intrinsics, pixels, distortion)
  z = np.asarray(depth)[pixels[:, 1], pixels[:, 0]][:, None]
  return (rays * z).astype(np.float32), int((~valid).sum())
