"""Tests of unit-cube coordinates, plane projection and cell indices."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsc.geometry import coords


def test_normalize_maps_the_padded_cube_to_unit_cube():
  corners = np.array([[-1.25, -1.25, -1.25], [1.25, 0.0, 1.25]])
  unit = coords.normalize_coordinates(corners, padding=1.5)
  np.testing.assert_allclose(unit, [[0, 0, 0], [1, 0.5, 1]])


def test_normalize_does_not_clamp_outside_points():
  unit = coords.normalize_coordinates(np.array([[2.5, -2.5, 0.0]]), 1.5)
  np.testing.assert_allclose(unit, [[1.5, -0.5, 0.5]])


def test_normalize_rejects_bad_padding():
  with pytest.raises(ValueError, match="padding"):
    coords.normalize_coordinates(np.zeros((1, 3)), padding=-1.0)


def test_cell_index_matches_brute_force_and_clamps():
  rng = np.random.default_rng(0)
  unit = rng.uniform(-0.3, 1.3, (200, 3))
  r = 5
  cells = coords.cell_index(unit, r)
  for point, cell in zip(unit, cells, strict=True):
    for value, index in zip(point, cell, strict=True):
      expected = min(max(int(np.floor(value * r)), 0), r - 1)
      assert index == expected


def test_flat_cell_index_is_x_fastest_in_zyx_grid():
  rng = np.random.default_rng(1)
  unit = rng.uniform(0, 1, (100, 3))
  r = 4
  ix, iy, iz = np.minimum(np.floor(unit * r).astype(int), r - 1).T
  expected = np.ravel_multi_index((iz, iy, ix), (r, r, r))
  np.testing.assert_array_equal(coords.flat_cell_index(unit, r), expected)


def test_flat_cell_index_of_plane_is_second_letter_major():
  unit = np.array([[0.1, 0.6, 0.9]])  # cells x 0, y 2, z 3 at r = 4
  xz = coords.plane_coordinates(unit, "xz")
  np.testing.assert_allclose(xz, [[0.1, 0.9]])
  assert coords.flat_cell_index(xz, 4)[0] == 0 + 4 * 3
  yz = coords.plane_coordinates(unit, "yz")
  assert coords.flat_cell_index(yz, 4)[0] == 2 + 4 * 3


def test_numpy_and_jax_agree():
  unit = np.random.default_rng(2).uniform(-0.2, 1.2, (2, 50, 3))
  np.testing.assert_array_equal(
    coords.flat_cell_index(unit, 8),
    np.asarray(coords.flat_cell_index(jnp.asarray(unit), 8, xnp=jnp)))


def test_bad_plane_and_resolution_raise():
  with pytest.raises(ValueError, match="plane"):
    coords.plane_coordinates(np.zeros((1, 3)), "zx")
  with pytest.raises(ValueError, match="resolution"):
    coords.cell_index(np.zeros((1, 3)), 0)
