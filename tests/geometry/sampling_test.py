"""Tests of trilinear and bilinear sampling against a numpy grid_sample."""

import itertools

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsc.geometry import sampling


def reference_sample(features, unit):
  """grid_sample(zeros, align_corners=True) of one item, loop per point.

  features: (r,)*d + (c,) with spatial axes reversed w.r.t. unit's axes.
  unit: (m, d) coordinates.
  """
  d = unit.shape[-1]
  r = features.shape[0]
  out = np.zeros((unit.shape[0], features.shape[-1]))
  for i, point in enumerate(unit):
    u = point * (r - 1)
    lower = np.floor(u).astype(int)
    for offset in itertools.product((0, 1), repeat=d):
      corner = lower + np.array(offset)
      if np.any(corner < 0) or np.any(corner > r - 1):
        continue
      weight = np.prod(np.where(offset, u - lower, 1 - (u - lower)))
      out[i] += weight * features[tuple(corner[::-1])]
  return out


def test_trilinear_matches_reference_inside_and_outside():
  rng = np.random.default_rng(0)
  grid = rng.standard_normal((2, 4, 4, 4, 3)).astype(np.float32)
  unit = rng.uniform(-0.4, 1.4, (2, 60, 3)).astype(np.float32)
  got = sampling.sample_grid(jnp.asarray(grid), jnp.asarray(unit))
  for b in range(2):
    np.testing.assert_allclose(got[b], reference_sample(grid[b], unit[b]),
                               atol=1e-5)


def test_trilinear_at_cell_corners_returns_grid_values():
  rng = np.random.default_rng(1)
  r = 5
  grid = rng.standard_normal((1, r, r, r, 2)).astype(np.float32)
  index = rng.integers(0, r, (1, 30, 3))
  unit = (index / (r - 1)).astype(np.float32)
  got = sampling.sample_grid(jnp.asarray(grid), jnp.asarray(unit))
  expected = grid[0, index[0, :, 2], index[0, :, 1], index[0, :, 0]]
  np.testing.assert_allclose(got[0], expected, atol=1e-5)


def test_trilinear_is_zero_beyond_one_cell_outside():
  grid = np.ones((1, 4, 4, 4, 2), np.float32)
  unit = np.array([[[1.0 + 1 / 3 + 1e-3, 0.5, 0.5], [0.5, -0.5, 0.5]]],
                  np.float32)
  got = sampling.sample_grid(jnp.asarray(grid), jnp.asarray(unit))
  np.testing.assert_allclose(got, 0.0)


def test_bilinear_matches_reference():
  rng = np.random.default_rng(2)
  plane = rng.standard_normal((3, 6, 6, 4)).astype(np.float32)
  unit = rng.uniform(-0.3, 1.3, (3, 40, 2)).astype(np.float32)
  unit[:, :5] = rng.integers(0, 6, (3, 5, 2)) / 5  # exactly on corners
  got = sampling.sample_plane(jnp.asarray(plane), jnp.asarray(unit))
  for b in range(3):
    np.testing.assert_allclose(got[b], reference_sample(plane[b], unit[b]),
                               atol=1e-5)


def test_shape_errors_name_the_argument():
  with pytest.raises(ValueError, match="grid"):
    sampling.sample_grid(jnp.zeros((1, 4, 4, 3, 2)), jnp.zeros((1, 5, 3)))
  with pytest.raises(ValueError, match="coords"):
    sampling.sample_plane(jnp.zeros((1, 4, 4, 2)), jnp.zeros((1, 5, 3)))
  with pytest.raises(ValueError, match="batch"):
    sampling.sample_grid(jnp.zeros((2, 4, 4, 4, 2)), jnp.zeros((1, 5, 3)))


def _lattice_points(*axes):
  """`(prod, d)` points of the product of axes, first axis slowest."""
  grids = np.meshgrid(*axes, indexing="ij")
  return np.stack(grids, axis=-1).reshape(-1, len(axes))


def _axis_coords(rng, count, r):
  """Coordinates inside, outside and exactly on cell corners."""
  coords = rng.uniform(-0.4, 1.4, count)
  coords[:2] = rng.integers(0, r, 2) / (r - 1)
  return coords.astype(np.float32)


def test_lattice_trilinear_equals_pointwise_sampling():
  rng = np.random.default_rng(3)
  grid = rng.standard_normal((2, 5, 5, 5, 3)).astype(np.float32)
  cx, cy, cz = (_axis_coords(rng, n, 5) for n in (4, 6, 7))
  got = sampling.sample_grid_lattice(jnp.asarray(grid), cx, cy, cz)
  points = np.broadcast_to(_lattice_points(cx, cy, cz),
                                (2, 4 * 6 * 7, 3))
  expected = sampling.sample_grid(jnp.asarray(grid),
                                  jnp.asarray(points))
  assert got.shape == (2, 4, 6, 7, 3)
  np.testing.assert_allclose(np.asarray(got).reshape(2, -1, 3), expected,
                             atol=1e-5)


def test_lattice_bilinear_equals_pointwise_sampling():
  rng = np.random.default_rng(4)
  plane = rng.standard_normal((3, 6, 6, 2)).astype(np.float32)
  ca, cb = _axis_coords(rng, 5, 6), _axis_coords(rng, 8, 6)
  got = sampling.sample_plane_lattice(jnp.asarray(plane), ca, cb)
  points = np.broadcast_to(_lattice_points(ca, cb), (3, 40, 2))
  for b in range(3):
    np.testing.assert_allclose(
      np.asarray(got[b]).reshape(-1, 2),
      reference_sample(plane[b], points[b]), atol=1e-5)


def test_lattice_shape_errors_name_the_argument():
  axis = jnp.zeros(3)
  with pytest.raises(ValueError, match="grid"):
    sampling.sample_grid_lattice(jnp.zeros((1, 4, 4, 3, 2)), axis, axis,
                                 axis)
  with pytest.raises(ValueError, match="plane"):
    sampling.sample_plane_lattice(jnp.zeros((1, 4, 5, 2)), axis, axis)
