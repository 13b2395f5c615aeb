"""Tests of jaxsc.geometry.voxels against brute-force numpy references."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from absl.testing import absltest, parameterized
from scipy import spatial

from jaxsc.geometry import voxels

_PADDING = 1.5
_H = 1.25  # (1 + padding) / 2


def _np_centres(r, h=_H):
  axis = -h + (np.arange(r) + 0.5) * 2 * h / r
  return np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)


def _np_voxelize(points, mask, r, h=_H):
  """One point at a time: the cell of each real point inside the cube."""
  grid = np.zeros((points.shape[0], r, r, r), np.float32)
  size = 2 * h / r
  for b in range(points.shape[0]):
    for p, real in zip(points[b], mask[b], strict=True):
      if real and np.all(np.abs(p) <= h):
        i, j, k = np.minimum(np.floor((p + h) / size).astype(int), r - 1)
        grid[b, i, j, k] = 1.0
  return grid


def _random_cloud(seed, b=2, n=300, spread=1.6):
  rng = np.random.default_rng(seed)
  points = rng.uniform(-spread, spread, (b, n, 3)).astype(np.float32)
  mask = rng.random((b, n)) < 0.7
  return points, mask


class VoxelCentresTest(absltest.TestCase):

  def test_matches_numpy(self):
    np.testing.assert_allclose(voxels.voxel_centres(5, _PADDING),
                               _np_centres(5), atol=1e-6)

  def test_rejects_bad_resolution(self):
    with self.assertRaisesRegex(ValueError, "resolution"):
      voxels.voxel_centres(0, _PADDING)
    with self.assertRaisesRegex(ValueError, "padding"):
      voxels.voxel_centres(4, -1.0)


class VoxelizeTest(parameterized.TestCase):

  @parameterized.parameters(4, 7)
  def test_matches_numpy_reference(self, r):
    points, mask = _random_cloud(r)
    got = voxels.voxelize(points, mask, r, _PADDING)
    np.testing.assert_array_equal(got, _np_voxelize(points, mask, r))
    self.assertGreater(float(got.sum()), 5)

  def test_faces_belong_to_boundary_voxels_and_outside_is_ignored(self):
    points = np.array([[[_H, _H, _H], [-_H, -_H, -_H],
                        [_H + 1e-3, 0.0, 0.0], [0.0, -_H - 1e-3, 0.0]]],
                      np.float32)
    got = np.asarray(voxels.voxelize(points, np.ones((1, 4), bool), 4,
                                     _PADDING))
    self.assertEqual(got[0, 3, 3, 3], 1.0)
    self.assertEqual(got[0, 0, 0, 0], 1.0)
    self.assertEqual(got.sum(), 2.0)

  def test_padded_points_change_nothing(self):
    points, mask = _random_cloud(1)
    moved = np.where(mask[..., None], points, 0.3)
    np.testing.assert_array_equal(voxels.voxelize(points, mask, 6, _PADDING),
                                  voxels.voxelize(moved, mask, 6, _PADDING))

  def test_leading_dims_and_jit(self):
    points, mask = _random_cloud(2, b=6, n=50)
    fn = jax.jit(functools.partial(voxels.voxelize, resolution=5,
                                   padding=_PADDING))
    got = fn(points.reshape(2, 3, 50, 3), mask.reshape(2, 3, 50))
    self.assertEqual(got.shape, (2, 3, 5, 5, 5))
    np.testing.assert_array_equal(got.reshape(6, 5, 5, 5),
                                  _np_voxelize(points, mask, 5))

  def test_rejects_bad_shapes(self):
    points, mask = _random_cloud(0)
    with self.assertRaisesRegex(ValueError, "mask must have shape"):
      voxels.voxelize(points, mask[:, :-1], 4, _PADDING)
    with self.assertRaisesRegex(ValueError, "points must be"):
      voxels.voxelize(points[..., :2], mask, 4, _PADDING)


class LookupTest(absltest.TestCase):

  def test_nearest_centre_inside_outside_logit_outside(self):
    rng = np.random.default_rng(3)
    r = 6
    grid = rng.normal(size=(2, r, r, r)).astype(np.float32)
    points = rng.uniform(-1.5, 1.5, (2, 200, 3)).astype(np.float32)
    got = np.asarray(voxels.lookup(grid, points, _PADDING))
    centres = _np_centres(r).reshape(-1, 3)
    for b in range(2):
      dist = np.linalg.norm(points[b][:, None] - centres[None], axis=-1)
      want = grid[b].reshape(-1)[np.argmin(dist, axis=1)]
      inside = np.all(np.abs(points[b]) <= _H, axis=-1)
      self.assertTrue(inside.any() and not inside.all())
      np.testing.assert_array_equal(got[b][inside], want[inside])
      np.testing.assert_array_equal(got[b][~inside], voxels.OUTSIDE_LOGIT)

  def test_rejects_bad_shapes(self):
    grid = np.zeros((2, 4, 4, 4), np.float32)
    with self.assertRaisesRegex(ValueError, "voxels must be"):
      voxels.lookup(grid[:, :3], np.zeros((2, 5, 3)), _PADDING)
    with self.assertRaisesRegex(ValueError, "b = 2"):
      voxels.lookup(grid, np.zeros((3, 5, 3)), _PADDING)


class TargetsTest(parameterized.TestCase):

  # 2 * 120 * 7 pairs: chunks of 7 centres, the last one padded.
  @parameterized.parameters(2 ** 23, 2 * 120 * 7)
  def test_transfer_nearest_matches_kdtree(self, max_pairs):
    rng = np.random.default_rng(4)
    r, m = 5, 120
    points = rng.uniform(-1.3, 1.3, (2, m, 3)).astype(np.float32)
    values = rng.integers(0, 2, (2, m)).astype(np.float32)
    mask = rng.random((2, m)) < 0.8
    got = np.asarray(voxels.transfer_nearest(points, values, r, _PADDING,
                                             mask=mask, max_pairs=max_pairs))
    centres = _np_centres(r).reshape(-1, 3)
    for b in range(2):
      tree = spatial.cKDTree(points[b][mask[b]])
      _, nearest = tree.query(centres)
      want = values[b][mask[b]][nearest].reshape(r, r, r)
      np.testing.assert_array_equal(got[b], want)

  def test_kdtree_version_agrees_with_brute_force(self):
    rng = np.random.default_rng(5)
    points = rng.uniform(-1.3, 1.3, (1, 90, 3)).astype(np.float32)
    values = rng.integers(0, 2, (1, 90)).astype(np.float32)
    brute = voxels.transfer_nearest(points, values, 6, _PADDING)
    np.testing.assert_array_equal(
      voxels.transfer_nearest_kdtree(points[0], values[0], 6, _PADDING),
      brute[0])
    with self.assertRaisesRegex(ValueError, r"points must be \(m, 3\)"):
      voxels.transfer_nearest_kdtree(points, values, 6, _PADDING)

  def test_transfer_nearest_rejects_bad_values(self):
    with self.assertRaisesRegex(ValueError, "values must have shape"):
      voxels.transfer_nearest(np.zeros((2, 5, 3)), np.zeros((2, 4)), 3,
                              _PADDING)

  def test_evaluate_at_centres_of_a_ball(self):
    ball = lambda p: (jnp.linalg.norm(p, axis=-1) < 0.8).astype(jnp.float32)
    got = voxels.evaluate_at_centres(ball, 8, _PADDING)
    want = np.linalg.norm(_np_centres(8), axis=-1) < 0.8
    np.testing.assert_array_equal(got, want.astype(np.float32))
    with self.assertRaisesRegex(ValueError, "occupancy_fn must map"):
      voxels.evaluate_at_centres(lambda p: p, 4, _PADDING)


if __name__ == "__main__":
  absltest.main()
