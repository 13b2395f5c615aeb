"""Tests of jaxsc.io.lens: the Brown-Conrady model, its inverse, and depth
images of distorted cameras lifted onto the true points."""

import json

import numpy as np
import pytest

from jaxsc.geometry import cameras
from jaxsc.io import capture, lens

# A wide depth camera's barrel distortion, and a rational lens.
PLUMB_BOB = lens.make_distortion("plumb_bob",
                                 [-0.28, 0.07, 1e-3, -5e-4, 0.0])
RATIONAL = lens.make_distortion(
  "rational_polynomial", [0.5, -0.1, 1e-3, 2e-3, 0.02, 0.8, 0.05, 0.01])
INVERSE = lens.make_distortion("distortion.inverse_brown_conrady",
                               [0.08, -0.03, 5e-4, -1e-3, 0.01])
INTRINSICS = cameras.Intrinsics(60.0, 62.0, 31.5, 23.25, 64, 48)


def _ideal_points(n=20000, extent=0.55, seed=0):
  return np.random.default_rng(seed).uniform(-extent, extent, (n, 2))


def test_forward_model_matches_opencv_formula():
  # k1 alone: x_d = x (1 + k1 r^2).
  d = lens.make_distortion("plumb_bob", [0.1, 0, 0, 0, 0])
  np.testing.assert_allclose(lens.distort([[0.5, 0.0]], d), [[0.5125, 0.0]])
  # p1, p2 alone: the tangential terms.
  t = lens.make_distortion("plumb_bob", [0, 0, 0.01, 0.02])
  x, y = 0.3, -0.2
  r2 = x * x + y * y
  np.testing.assert_allclose(
    lens.distort([[x, y]], t),
    [[x + 2 * 0.01 * x * y + 0.02 * (r2 + 2 * x * x),
      y + 0.01 * (r2 + 2 * y * y) + 2 * 0.02 * x * y]])


@pytest.mark.parametrize("distortion", [PLUMB_BOB, RATIONAL, INVERSE],
                         ids=["plumb_bob", "rational", "inverse"])
def test_undistort_recovers_the_rays(distortion):
  ideal = _ideal_points()
  observed = lens.distort(ideal, distortion)
  back, converged = lens.undistort(observed, distortion)
  assert converged.all()
  assert np.abs(back - ideal).max() < 1e-6


def test_undistort_agrees_with_opencv_fixed_point_iteration():
  """OpenCV's own inverse (cv::undistortPoints' iteration), written out:
  an independent algorithm, so the Newton solve is not checked by itself."""
  k1, k2, p1, p2, k3 = PLUMB_BOB.coefficients[:5]
  observed = lens.distort(_ideal_points(2000, seed=1), PLUMB_BOB)
  x, y = observed[:, 0].copy(), observed[:, 1].copy()
  for _ in range(500):
    r2 = x * x + y * y
    icdist = 1 / (1 + ((k3 * r2 + k2) * r2 + k1) * r2)
    dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    x, y = (observed[:, 0] - dx) * icdist, (observed[:, 1] - dy) * icdist
  got, _ = lens.undistort(observed, PLUMB_BOB)
  np.testing.assert_allclose(got, np.stack([x, y], -1), atol=1e-9)


def test_points_beyond_the_fold_are_reported_not_kept():
  # Barrel distortion folds back: r_d = r (1 - 0.5 r^2) peaks at r = 0.82.
  d = lens.make_distortion("plumb_bob", [-0.5, 0, 0, 0, 0])
  ideal, ok = lens.undistort([[0.1, 0.0], [0.6, 0.0]], d)
  assert ok.tolist() == [True, False] and np.isnan(ideal[1]).all()
  np.testing.assert_allclose(lens.distort(ideal[:1], d), [[0.1, 0.0]])


def test_model_names_and_coefficient_counts():
  assert lens.make_distortion("plumb_bob", [0.0] * 5) is None
  assert lens.make_distortion("none", [0.1] * 5) is None
  assert lens.make_distortion(None, None) is None
  four = lens.make_distortion("radial-tangential", [0.1, 0.2, 0.3, 0.4])
  assert four.coefficients == (0.1, 0.2, 0.3, 0.4, 0, 0, 0, 0)
  # OpenCV's 14: thin prism and tilt terms only when zero.
  assert lens.make_distortion("rational_polynomial", [0.1] + [0] * 13)
  with pytest.raises(ValueError, match="thin-prism"):
    lens.make_distortion("rational_polynomial", [0.1] * 14)
  with pytest.raises(ValueError, match="'equidistant' is not supported"):
    lens.make_distortion("equidistant", [0.1, 0, 0, 0])


def _undistorted_by_fixed_point(xd, yd, c, iterations=300):
  k1, k2, p1, p2, k3, k4, k5, k6 = np.pad(c, (0, 8 - len(c)))
  x, y = xd.copy(), yd.copy()
  for _ in range(iterations):
    r2 = x * x + y * y
    g = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (
      1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    x = (xd - 2 * p1 * x * y - p2 * (r2 + 2 * x * x)) / g
    y = (yd - p1 * (r2 + 2 * y * y) - 2 * p2 * x * y) / g
  return x, y


def _render_plane(intrinsics, coefficients):
  """Depth of the plane z = 0.8 + 0.3 x - 0.2 y seen by a distorted camera,
  each pixel's ray found by fixed-point iteration; the true points."""
  v, u = np.mgrid[:intrinsics.height, :intrinsics.width].astype(np.float64)
  xd = ((u - intrinsics.cx) / intrinsics.fx).ravel()
  yd = ((v - intrinsics.cy) / intrinsics.fy).ravel()
  x, y = _undistorted_by_fixed_point(xd, yd, np.asarray(coefficients))
  z = 0.8 / (1 - 0.3 * x + 0.2 * y)
  points = np.stack([x * z, y * z, z], -1)
  return z.reshape(intrinsics.shape), points


def test_depth_of_a_distorted_camera_lifts_onto_the_true_points(tmp_path):
  coefficients = [-0.2, 0.05, 1e-3, -1e-3, 0.0]
  depth, truth = _render_plane(INTRINSICS, coefficients)
  np.save(tmp_path / "d.npy", depth)
  k = INTRINSICS
  info = {"width": k.width, "height": k.height,
          "K": k.K.ravel().tolist(), "distortion_model": "plumb_bob"}
  (tmp_path / "with.json").write_text(json.dumps(
    dict(info, D=coefficients)))
  (tmp_path / "without.json").write_text(json.dumps(dict(info, D=[0] * 5)))
  with_lens = capture.load_capture(tmp_path / "d.npy",
                                   intrinsics=str(tmp_path / "with.json"))
  pinhole = capture.load_capture(tmp_path / "d.npy",
                                 intrinsics=str(tmp_path / "without.json"))
  assert with_lens.distortion.model == "plumb_bob"
  assert pinhole.distortion is None
  error = np.linalg.norm(with_lens.points - truth, axis=1)
  pinhole_error = np.linalg.norm(pinhole.points - truth, axis=1)
  # float32 depth: micrometres; ignoring the lens: centimetres at the rim.
  assert error.max() < 1e-5
  assert pinhole_error.max() > 1e-2 and pinhole_error.mean() > 100 * (
    error.mean())
  assert with_lens.warnings == (capture.ASSUMED_UPRIGHT,)


def test_backproject_without_distortion_is_the_pinhole():
  depth = np.random.default_rng(2).uniform(0.5, 1.0, INTRINSICS.shape)
  depth[::3, ::5] = 0
  mask = np.ones(INTRINSICS.shape, bool)
  mask[:4] = False
  points, failed = lens.backproject(depth, INTRINSICS, None, mask)
  np.testing.assert_array_equal(
    points, cameras.backproject(depth, INTRINSICS, mask)[0])
  assert failed == 0
  rays, valid = lens.pixel_rays(INTRINSICS, [[31.5, 23.25]], PLUMB_BOB)
  np.testing.assert_allclose(rays, [[0.0, 0.0, 1.0]], atol=1e-15)
  assert valid.all()
