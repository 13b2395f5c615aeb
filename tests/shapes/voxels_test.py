"""Tests of voxel grids: covering, surface cells, dilation, parity."""

import numpy as np
import pytest
import scipy.ndimage
import scipy.spatial
import trimesh

from jaxsc.shapes import mugs, voxels

RNG = np.random.default_rng(0)


def test_grid_covers_its_bounds_with_cubic_cells():
  bounds = np.array([[-0.3, -0.1, 0.2], [0.5, 0.2, 0.4]])
  grid = voxels.VoxelGrid.around(bounds, 40, pad=2)
  assert grid.size == pytest.approx(0.8 / 40)
  assert grid.shape[0] == 44
  top = grid.origin + np.asarray(grid.shape) * grid.size
  assert np.all(grid.origin <= bounds[0] - 2 * grid.size + 1e-12)
  assert np.all(top >= bounds[1] + 2 * grid.size - 1e-12)
  points = RNG.uniform(bounds[0], bounds[1], (1000, 3))
  index, inside = grid.cell_of(points)
  assert inside.all()
  lower = grid.origin + index * grid.size
  assert np.all((points >= lower) & (points < lower + grid.size))
  _, inside = grid.cell_of(np.array([[10.0, 0, 0]]))
  assert not inside[0]
  with pytest.raises(ValueError, match="resolution"):
    voxels.VoxelGrid.around(bounds, 1)


@pytest.mark.parametrize("mesh", [
    trimesh.creation.box([0.7, 0.3, 0.05]),
    trimesh.creation.icosphere(2, 0.4),
    mugs.make_mug(1).mesh,
], ids=["thin_box", "coarse_sphere", "mug"])
def test_surface_cells_hold_every_surface_point(mesh):
  grid = voxels.VoxelGrid.around(mesh.bounds, 48)
  marked = voxels.surface_cells(mesh, grid)
  samples, _ = trimesh.sample.sample_surface(mesh, 50_000, seed=2)
  index, inside = grid.cell_of(samples)
  assert inside.all()
  assert marked[index[:, 0], index[:, 1], index[:, 2]].all()
  # Conservative but not wasteful: within a cell of the surface.
  core = voxels.surface_cells(mesh, grid, dilated=False)
  assert marked.sum() < 4 * core.sum()
  centres = grid.origin + (np.argwhere(core) + 0.5) * grid.size
  dense, _ = trimesh.sample.sample_surface(mesh, 400_000, seed=3)
  distance, _ = scipy.spatial.cKDTree(dense).query(centres)
  # Half a cell's diagonal, plus a sample's own slack off its triangle.
  assert distance.max() < (0.87 + 0.9 + 0.3) * grid.size


def test_dilate_is_the_26_neighbour_dilation():
  mask = RNG.random((9, 7, 8)) > 0.93
  expected = scipy.ndimage.binary_dilation(mask, np.ones((3, 3, 3), bool))
  np.testing.assert_array_equal(voxels.dilate(mask), expected)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_parity_fill_of_a_box_matches_its_formula(axis):
  box = trimesh.creation.box([0.8, 0.5, 0.33])
  box.apply_translation([0.05, -0.02, 0.01])
  grid = voxels.VoxelGrid.around(box.bounds, 32)
  inside, broken = voxels.parity_fill(box, grid, axis)
  assert not broken.any()
  centres = grid.origin + (np.indices(grid.shape).reshape(3, -1).T + 0.5
                           ) * grid.size
  jitter = np.zeros(3)
  lateral = [a for a in range(3) if a != axis]
  jitter[lateral] = np.asarray(voxels._JITTER) * grid.size
  expected = box.contains(centres + jitter).reshape(grid.shape)
  np.testing.assert_array_equal(inside, expected)


def test_parity_fill_flags_open_surfaces():
  disc = trimesh.creation.annulus(0.1, 0.4, 0.2)
  disc.update_faces(disc.face_normals[:, 2] > 0.9)  # keep the top only
  grid = voxels.VoxelGrid.around(disc.bounds, 24)
  _, broken = voxels.parity_fill(disc, grid, 2)
  assert broken.any() and not broken.all()
