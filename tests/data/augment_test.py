"""Tests of jaxsc.data.augment: Algorithm 1's statistics in closed form."""

import numpy as np
import pytest

from jaxsc.data import augment

_N = 40_000


def _tilted_points(cos_value, n=_N, seed=0):
  """Points spread over a plane at z = 1 whose normal makes `arccos` with
  the z axis; the rays are almost parallel to z over the small patch."""
  rng = np.random.default_rng(seed)
  xy = rng.uniform(-1e-3, 1e-3, size=(n, 2))
  points = np.concatenate([xy, np.ones((n, 1))], axis=1)
  sin_value = np.sqrt(1 - cos_value**2)
  normals = np.broadcast_to((sin_value, 0.0, -cos_value), (n, 3)).copy()
  return points, normals


def _binomial_tol(p, n=_N):
  return 5 * np.sqrt(max(p * (1 - p), 1e-4) / n)


def test_view_cosine_closed_form():
  points = np.array([[0.0, 0.0, 2.0], [3.0, 0.0, 4.0], [1.0, 1.0, 1.0]])
  normals = np.array([[0.0, 0.0, -5.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
  np.testing.assert_allclose(
    augment.view_cosine(points, normals), [1.0, 0.0, 1 / np.sqrt(3)])
  shifted = augment.view_cosine(points + 1.0, normals, camera_center=(1, 1, 1))
  np.testing.assert_allclose(shifted, [1.0, 0.0, 1 / np.sqrt(3)])


@pytest.mark.parametrize("cos_value", [0.1, 0.35, 0.5, 0.7, 0.9])
def test_removal_keeps_with_uniform_threshold_probability(cos_value):
  points, normals = _tilted_points(cos_value)
  cosine = augment.view_cosine(points, normals)
  keep = augment.grazing_keep_mask(cosine, np.random.default_rng(1),
                                   (0.2, 0.8), min_points=1)
  expected = np.clip((cos_value - 0.2) / 0.6, 0.0, 1.0)
  assert keep.mean() == pytest.approx(expected, abs=_binomial_tol(expected))


def test_removal_keeps_the_most_frontal_minimum():
  cosine = np.array([0.05, 0.15, 0.1, 0.0, 0.19])
  keep = augment.grazing_keep_mask(cosine, np.random.default_rng(0),
                                   (0.2, 0.8), min_points=2)
  np.testing.assert_array_equal(keep, [False, True, False, False, True])
  few = augment.grazing_keep_mask(cosine[:1], np.random.default_rng(0),
                                  (0.2, 0.8), min_points=64)
  np.testing.assert_array_equal(few, [True])


@pytest.mark.parametrize("cos_value", [0.3, 0.6])
def test_edge_noise_hits_grazing_share_with_given_sigma(cos_value):
  points, normals = _tilted_points(cos_value)
  cosine = augment.view_cosine(points, normals)
  noisy = augment.add_edge_noise(points, cosine, np.random.default_rng(2),
                                 sigma=0.01, threshold_range=(0.2, 0.8))
  moved = np.any(noisy != points, axis=-1)
  expected = np.clip((0.8 - cos_value) / 0.6, 0.0, 1.0)
  assert moved.mean() == pytest.approx(expected, abs=_binomial_tol(expected))
  offsets = (noisy - points)[moved]
  assert offsets.std() == pytest.approx(0.01, rel=0.03)
  assert np.abs(offsets.mean(axis=0)).max() < 5 * 0.01 / np.sqrt(len(offsets))


def test_gaussian_noise_sigma_is_relative_to_input_extent():
  points, normals = _tilted_points(1.0)
  points = points * np.array([100.0, 50.0, 1.0])  # extent 0.2 along x
  scale = augment.extent(points)
  assert scale == pytest.approx(np.ptp(points[:, 0]))
  config = augment.AugmentConfig(edge_noise=None, remove_grazing=False)
  noisy = augment.augment(points, normals, np.random.default_rng(3), config)
  assert noisy.dtype == np.float32 and noisy.shape == points.shape
  offsets = noisy - points
  np.testing.assert_allclose(offsets.std(axis=0), 0.005 * scale, rtol=0.03)


def test_augment_removes_grazing_points_in_order():
  rng = np.random.default_rng(4)
  n = 2000
  points = np.concatenate([rng.uniform(-0.1, 0.1, (n, 2)), np.ones((n, 1))],
                          axis=1)
  frontal = np.arange(n) % 2 == 0
  normals = np.where(frontal[:, None], (0.0, 0.0, -1.0), (1.0, 0.0, -0.05))
  config = augment.AugmentConfig(noise=None, edge_noise=None)
  out = augment.augment(points, normals, rng, config)
  # |s| = 1 always survives; |s| ~ 0.05 < 0.2 never does; order kept.
  np.testing.assert_allclose(out, points[frontal], rtol=1e-6)


def test_augment_never_empties_a_view():
  points, normals = _tilted_points(0.0, n=500)
  out = augment.augment(points, normals, np.random.default_rng(5))
  assert len(out) == augment.AugmentConfig().min_points


def test_disabled_augment_is_identity_and_errors():
  points, normals = _tilted_points(0.3, n=100)
  config = augment.AugmentConfig(noise=None, edge_noise=None,
                                 remove_grazing=False)
  out = augment.augment(points, normals, np.random.default_rng(0), config)
  np.testing.assert_allclose(out, points, rtol=1e-7)
  with pytest.raises(ValueError, match="normals"):
    augment.augment(points, normals[:5], np.random.default_rng(0))
  with pytest.raises(ValueError, match="removal_range"):
    augment.AugmentConfig(removal_range=(0.9, 0.1))
  with pytest.raises(ValueError, match="min_points"):
    augment.AugmentConfig(min_points=0)
