"""Tests of jaxsc.data.queries: query point sets and the net cube."""

import numpy as np
import pytest
import scipy.spatial
import trimesh

from jaxsc.data import dataset, queries, views
from jaxsc.geometry import cameras, frames
from jaxsc.render import raycast
from jaxsc.shapes import mugs

_CONFIG = queries.QueryConfig(num_uniform=20_000, num_surface=8_000)


@pytest.fixture(scope="module")
def mug():
  return mugs.make_mug(2)


@pytest.fixture(scope="module")
def sampled(mug):
  return queries.sample_queries(mug.mesh, np.random.default_rng(0), _CONFIG)


def test_counts_kinds_and_dtypes(sampled):
  points, kinds = sampled
  assert points.shape == (28_000, 3) and points.dtype == np.float32
  assert kinds.dtype == np.uint8
  assert (kinds[:20_000] == queries.QueryKind.UNIFORM).all()
  assert (kinds[20_000:] == queries.QueryKind.SURFACE).all()


def test_uniform_points_fill_the_nested_cubes(sampled):
  points = sampled[0][:20_000].astype(np.float64)
  extent = np.abs(points).max(axis=1)
  cubes = _CONFIG.cubes
  assert extent.max() <= cubes[-1][0]
  # Density inside the inner cube: every nested cube adds its share.
  inner = cubes[0][0]
  expected = sum(f * min(1.0, (inner / w) ** 3) for w, f in cubes)
  assert (extent <= inner).mean() == pytest.approx(expected, abs=0.02)
  # Uniform within the inner cube: each octant gets an eighth.
  central = points[extent <= inner]
  octant = (central > 0) @ np.array([1, 2, 4])
  np.testing.assert_allclose(np.bincount(octant) / len(central), 1 / 8,
                             atol=0.02)


def test_surface_points_hug_the_surface(mug, sampled):
  points = sampled[0][20_000:].astype(np.float64)
  # Nearest of dense surface samples: the distance to the surface, within
  # their ~0.003 spacing.
  surface = trimesh.sample.sample_surface(mug.mesh, 200_000, seed=0)[0]
  distance = scipy.spatial.cKDTree(surface).query(points)[0]
  assert np.median(distance) < 0.02
  assert np.quantile(distance, 0.99) < 4 * max(_CONFIG.surface_sigmas)


def test_same_generator_same_points(mug):
  one = queries.sample_queries(mug.mesh, np.random.default_rng(4), _CONFIG)
  two = queries.sample_queries(mug.mesh, np.random.default_rng(4), _CONFIG)
  np.testing.assert_array_equal(one[0], two[0])


def test_net_cubes_of_random_views_are_covered_densely(mug):
  """Every view's net cube lies inside the sampled volume, and most of the
  uniform points land in it."""
  config = dataset.DatasetConfig()
  points, kinds = queries.sample_queries(
    mug.mesh, np.random.default_rng(1),
    queries.QueryConfig(num_uniform=20_000, num_surface=0))
  renderer = raycast.Renderer(mug.mesh)
  rng = np.random.default_rng(2)
  grid = np.stack(np.meshgrid(*[np.linspace(-1.25, 1.25, 9)] * 3),
                  -1).reshape(-1, 3)
  for j in range(12):
    view = views.synthesize_view(
      mug, rng, config.view if j % 2 else config.hidden_view, renderer)
    center, scale = frames.net_normalisation(view.points_gravity)
    to_gravity = (view.camera_to_gravity @ view.world_to_camera
                  @ view.object_to_world)
    corners = cameras.apply_transform(np.linalg.inv(to_gravity),
                                      frames.from_net(grid, center, scale))
    assert np.abs(corners).max() < 0.9 * config.queries.cubes[-1][0]
    net = frames.to_net(cameras.apply_transform(to_gravity, points),
                        center, scale)
    assert queries.cube_mask(net).mean() > 0.5


def test_cube_mask_uses_the_padding():
  points = np.array([[1.2, 0.0, 0.0], [0.0, -1.3, 0.0], [0.7, 0.7, 0.7]])
  np.testing.assert_array_equal(queries.cube_mask(points), [1, 0, 1])
  np.testing.assert_array_equal(queries.cube_mask(points, padding=0.5),
                                [0, 0, 1])


def test_config_refuses_bad_values():
  with pytest.raises(ValueError, match="sum to 1"):
    queries.QueryConfig(cubes=((0.5, 0.5), (1.0, 0.2)))
  with pytest.raises(ValueError, match="num_uniform"):
    queries.QueryConfig(num_uniform=0)
