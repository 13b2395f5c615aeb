"""Tests of the voxel-centre grid and its dense evaluation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import absltest

from jaxsc.meshing import grid


def _meshgrid(resolution, padding):
  half = (1 + padding) / 2
  centres = -half + (np.arange(resolution) + 0.5) * 2 * half / resolution
  return np.stack(np.meshgrid(centres, centres, centres, indexing="ij"), -1)


class VoxelGridTest(absltest.TestCase):

  def test_axis_holds_the_voxel_centres_of_the_padded_cube(self):
    axis = grid.VoxelGrid(128, 1.5).axis()
    self.assertAlmostEqual(axis[0], -1.25 + 2.5 / 256, places=6)
    self.assertAlmostEqual(axis[-1], 1.25 - 2.5 / 256, places=6)
    np.testing.assert_allclose(np.diff(axis), 2.5 / 128, rtol=1e-5)

  def test_flat_index_is_x_slowest(self):
    g = grid.VoxelGrid(5, 0.5)
    flat = np.arange(g.num_points)
    np.testing.assert_allclose(g.points(flat),
                               _meshgrid(5, 0.5).reshape(-1, 3), atol=1e-6)

  def test_rejects_bad_parameters(self):
    with pytest.raises(ValueError, match="resolution"):
      grid.VoxelGrid(1, 1.5)
    with pytest.raises(ValueError, match="padding"):
      grid.VoxelGrid(8, -1.0)


class EvaluateGridTest(absltest.TestCase):

  def test_matches_numpy_on_the_meshgrid(self):
    fn = jax.jit(lambda p: (jnp.sum(p * p, -1), p[:, 0]))
    radius2, x = grid.evaluate_grid(fn, resolution=9, padding=0.1,
                                    chunk_size=100)
    reference = _meshgrid(9, 0.1)
    np.testing.assert_allclose(radius2, np.sum(reference**2, -1), rtol=1e-5)
    np.testing.assert_allclose(x, reference[..., 0], atol=1e-6)

  def test_batched_field_gets_one_grid_per_shape(self):
    radii = jnp.array([0.3, 0.6])

    @jax.jit
    def fn(points):
      return radii[:, None] - jnp.linalg.norm(points, axis=-1)

    out = grid.evaluate_grid(fn, resolution=8, chunk_size=60, batch_size=2)
    distance = np.linalg.norm(_meshgrid(8, 1.5), axis=-1)
    self.assertEqual(out.shape, (2, 8, 8, 8))
    np.testing.assert_allclose(out[1], 0.6 - distance, atol=1e-6)
    np.testing.assert_allclose(out[0] - out[1], -0.3, atol=1e-6)

  def test_lattice_slabs_give_the_points_grid(self):
    radii = jnp.array([0.3, 0.6])

    def field(points):
      return radii[:, None] - jnp.linalg.norm(points, axis=-1) + points[
        ..., 0] * points[..., 2]

    def on_lattice(lattice):
      return field(jnp.broadcast_to(lattice.points(xnp=jnp),
                                    (2, lattice.num_points, 3)))

    want = grid.evaluate_grid(jax.jit(field), resolution=7, chunk_size=50,
                              batch_size=2)
    # 40 points: one 7 x 7 slice per call; 150: three slices, the last
    # slab padded (7 slices = 3 + 3 + 1).
    for chunk_size in (40, 150, 10_000):
      got = grid.evaluate_grid(jax.jit(on_lattice), resolution=7,
                               chunk_size=chunk_size, batch_size=2,
                               lattice=True)
      self.assertEqual(got.shape, (2, 7, 7, 7))
      np.testing.assert_allclose(got, want, atol=1e-6)
    unbatched = grid.evaluate_grid(
      jax.jit(lambda lat: on_lattice(lat)[1]), resolution=7,
      chunk_size=150, lattice=True)
    np.testing.assert_allclose(unbatched, want[1], atol=1e-6)

  def test_rejects_bad_batch_size(self):
    with pytest.raises(ValueError, match="batch_size"):
      grid.evaluate_grid(lambda p: p[..., 0], resolution=4, batch_size=0)


if __name__ == "__main__":
  absltest.main()
