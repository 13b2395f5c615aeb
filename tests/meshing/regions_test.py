"""Region meshes keep the main parts of grids with floaters."""

import jax
import jax.numpy as jnp
import numpy as np
from absl.testing import absltest

from jaxsc.meshing import grid, regions


@jax.jit
def _two_balls(points):
  """Logits of a large ball at the origin and a small one beside it."""
  big = 0.6 - jnp.linalg.norm(points, axis=-1)
  small = 0.12 - jnp.linalg.norm(points - jnp.array([[0.95, 0.0, 0.0]]),
                                 axis=-1)
  return 20.0 * jnp.maximum(big, small)


def _assert_ball_volumes(big, both):
  """`big` holds the large ball alone, `both` adds the small one."""
  np.testing.assert_allclose(big.volume, 4 / 3 * np.pi * 0.6**3, rtol=0.02)
  np.testing.assert_allclose(both.volume - big.volume,
                             4 / 3 * np.pi * 0.12**3, rtol=0.1)


class RegionsTest(absltest.TestCase):

  @classmethod
  def setUpClass(cls):
    super().setUpClass()
    cls.values = grid.evaluate_grid(_two_balls, resolution=64)

  def test_occupied_keeps_the_largest_part_unless_asked(self):
    mesh = regions.extract_occupied(self.values)
    both = regions.extract_occupied(self.values, largest_only=False)
    _assert_ball_volumes(mesh, both)

  def test_uncertain_drops_the_floater(self):
    mesh = regions.extract_uncertain(self.values, 0.0)
    self.assertLess(np.abs(mesh.vertices).max(), 0.65)
    kept = regions.extract_uncertain(self.values, 0.0, filter_small=False)
    self.assertGreater(kept.vertices[:, 0].max(), 1.0)
    _assert_ball_volumes(mesh, kept)

  def test_affine_applies_after_filtering(self):
    affine = np.eye(4)
    affine[:3, 3] = (0.0, 0.0, 2.0)
    mesh = regions.extract_occupied(self.values, affine=affine)
    np.testing.assert_allclose(mesh.centroid, (0.0, 0.0, 2.0), atol=1e-3)


if __name__ == "__main__":
  absltest.main()
