"""Marching cubes on analytic occupancy logits: area, volume, frames."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import skimage.measure
from absl.testing import absltest

from jaxsc.meshing import grid, marching

RADIUS = 0.75


@jax.jit
def _sphere_logits(points):
  # Occupancy logits of a smooth network-like field, 0 on the sphere.
  return 20.0 * (RADIUS - jnp.linalg.norm(points, axis=-1))


class ExtractMeshTest(absltest.TestCase):

  @classmethod
  def setUpClass(cls):
    super().setUpClass()
    cls.values = grid.evaluate_grid(_sphere_logits, resolution=128)
    cls.mesh = marching.extract_mesh(cls.values, 0.0)

  def test_sphere_area_and_volume_within_one_percent(self):
    np.testing.assert_allclose(self.mesh.area, 4 * math.pi * RADIUS**2,
                               rtol=0.01)
    np.testing.assert_allclose(self.mesh.volume,
                               4 / 3 * math.pi * RADIUS**3, rtol=0.01)

  def test_closed_and_outward(self):
    self.assertTrue(self.mesh.is_watertight)
    self.assertGreater(self.mesh.volume, 0)  # signed: normals point out

  def test_vertices_lie_on_the_sphere_in_the_grid_frame(self):
    radius = np.linalg.norm(self.mesh.vertices, axis=-1)
    np.testing.assert_allclose(radius, RADIUS, atol=0.2 * 2.5 / 128)

  def test_region_touching_the_cube_is_closed_by_the_pad(self):
    # A half-space fills a whole face of the cube; the pad caps it.
    axis = grid.VoxelGrid(16).axis()
    values = np.broadcast_to(-axis[:, None, None], (16, 16, 16))
    mesh = marching.extract_mesh(values, 0.0)
    self.assertTrue(mesh.is_watertight)
    self.assertGreater(mesh.volume, 0)
    # The far pad puts the caps on the outer voxel centres: the box
    # x in [c, 0], y and z in [c, -c], c the first centre.
    c = float(axis[0])
    np.testing.assert_allclose(mesh.volume, -c * (2 * c) ** 2, rtol=1e-4)
    np.testing.assert_allclose(mesh.bounds, [[c, c, c], [0, -c, -c]],
                               atol=1e-5)

  def test_affine_maps_to_the_callers_frame(self):
    affine = np.diag([2.0, 2.0, -2.0, 1.0])
    affine[:3, 3] = (1.0, -3.0, 0.5)
    moved = marching.extract_mesh(self.values, 0.0, affine=affine)
    np.testing.assert_allclose(
      moved.vertices, self.mesh.vertices * [2, 2, -2] + [1, -3, 0.5])
    # The mirror flips faces back, so the volume stays positive.
    np.testing.assert_allclose(moved.volume, 8 * self.mesh.volume)

  def test_the_crop_gives_the_whole_grids_triangles(self):
    # Two blobs, one touching a face of the cube, one inside, in a grid
    # mostly below the level: meshed on the region's box, as on the whole
    # padded grid.
    axis = grid.VoxelGrid(40).axis()
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    values = np.maximum(
      0.3 - np.sqrt((x - 0.7) ** 2 + y**2 + (z + 0.2) ** 2),
      0.15 - np.sqrt((x + 0.1) ** 2 + (y - 0.3) ** 2 + z**2)) * 10
    mesh = marching.extract_mesh(values, 0.0)
    padded = np.pad(values.astype(np.float32), 1,
                    constant_values=marching.PAD_VALUE)
    vertices, faces, _, _ = skimage.measure.marching_cubes(
      padded, 0.0, gradient_direction="ascent")
    np.testing.assert_array_equal(mesh.faces, faces)
    np.testing.assert_allclose(
      mesh.vertices, grid.VoxelGrid(40).index_to_points(vertices - 1.0),
      atol=1e-5)

  def test_empty_region_gives_an_empty_mesh(self):
    mesh = marching.extract_mesh(np.full((8, 8, 8), -5.0), 0.0)
    self.assertEqual(len(mesh.faces), 0)

  def test_rejects_bad_input(self):
    with pytest.raises(ValueError, match="cubic"):
      marching.extract_mesh(np.zeros((4, 4, 5)))
    with pytest.raises(ValueError, match="NaN"):
      marching.extract_mesh(np.full((4, 4, 4), np.nan))
    with pytest.raises(ValueError, match="affine"):
      marching.extract_mesh(self.values, affine=np.eye(3))


if __name__ == "__main__":
  absltest.main()
