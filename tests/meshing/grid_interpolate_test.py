"""`grid.interpolate`: trilinear between voxel centres, padded as marching
cubes pads the grid."""

import numpy as np
import pytest

from jaxsc.meshing import grid, marching


def test_exact_at_centres_and_linear_between():
  rng = np.random.default_rng(0)
  values = rng.normal(size=(5, 5, 5))
  ijk = np.stack(np.meshgrid(*[np.arange(5)] * 3, indexing="ij"), -1)
  np.testing.assert_allclose(
    grid.interpolate(values, ijk.reshape(-1, 3), -1e6), values.ravel())
  # A linear field is reproduced exactly inside the grid.
  linear = ijk @ np.array([0.5, -2.0, 3.0]) + 1.0
  points = rng.uniform(0, 4, (200, 3))
  np.testing.assert_allclose(grid.interpolate(linear, points, -1e6),
                             points @ np.array([0.5, -2.0, 3.0]) + 1.0)


def test_padding_beyond_the_grid():
  values = np.ones((4, 4, 4))
  # Half a voxel out: halfway to the padding; two voxels out: padding.
  found = grid.interpolate(values, [[-0.5, 1, 1], [1, 3.5, 1], [6, 1, 1],
                                    [-1e9, 0, 0]], -3.0)
  np.testing.assert_allclose(found, [-1.0, -1.0, -3.0, -3.0])


def test_marching_cubes_vertices_sit_on_the_level():
  # A smooth field: no ambiguous cell, where marching cubes (Lewiner) may
  # add a vertex inside the cell rather than on its edges.
  axis = grid.VoxelGrid(12, 1.5).axis()
  x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
  values = 1.0 - (x / 0.9) ** 2 - (y / 0.7) ** 2 - (z / 1.1) ** 2
  mesh = marching.extract_mesh(values, 0.3, padding=1.5)
  assert len(mesh.vertices) > 100
  index = (mesh.vertices - grid.VoxelGrid(12, 1.5).origin) / (
    grid.VoxelGrid(12, 1.5).voxel_size)
  inner = ((index > 1e-3) & (index < 11 - 1e-3)).all(1)
  found = grid.interpolate(values, index[inner], marching.PAD_VALUE)
  np.testing.assert_allclose(found, 0.3, atol=1e-4)


@pytest.mark.parametrize("values,index,match", [
  (np.zeros((3, 3)), np.zeros((1, 3)), "cubic"),
  (np.zeros((3, 3, 3)), np.zeros((1, 2)), r"\(n, 3\)"),
  (np.zeros((3, 3, 3)), np.full((1, 3), np.inf), "infinite"),
])
def test_rejects_bad_arguments(values, index, match):
  with pytest.raises(ValueError, match=match):
    grid.interpolate(values, index, 0.0)
