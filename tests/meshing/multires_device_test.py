"""The device refinement equals the host's `evaluate_multires`."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsc
from jaxsc.meshing import multires_device, multiresolution
from jaxsc.types import PointCloud

# A ball, a thin shell (thinner than a base cell) and an offset ball.
CENTRES = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, -0.1], [0.3, -0.2, 0.1]],
                   np.float32)
RADII = np.array([0.7, 0.55, 0.35], np.float32)
THIN = np.array([0.0, 0.04, 0.0], np.float32)  # half-thickness, 0 = solid


def _shapes(points):
  """`(3, c, 3) -> (3, c)` logits-like fields of three shapes."""
  distance = jnp.linalg.norm(points - CENTRES[:, None], axis=-1)
  solid = RADII[:, None] - distance
  shell = THIN[:, None] - jnp.abs(distance - RADII[:, None])
  return 20.0 * jnp.where(THIN[:, None] > 0, shell, solid)


FN = jax.jit(_shapes)


def _host(level, **options):
  return multiresolution.evaluate_multires(
    FN, level, resolution=32, base_resolution=8, batch_size=3, **options)


def _assert_same(device, host):
  np.testing.assert_array_equal(device.evaluated, host.evaluated)
  np.testing.assert_array_equal(device.values[host.evaluated],
                                host.values[host.evaluated])
  np.testing.assert_allclose(device.values, host.values, atol=1e-5)


# Dilation 1, the default, is the other tests'.
@pytest.mark.parametrize("dilation", [0, 2])
def test_equals_the_host_path_on_a_batch_of_shapes(dilation):
  for level, margin in ((0.0, 0.0), (0.5, 2.0)):
    host = _host(level, dilation=dilation, margin=margin)
    device, fell_back = multires_device.evaluate_multires_device(
      FN, level, batch_size=3, resolution=32, base_resolution=8,
      dilation=dilation, margin=margin, capacity=1.0)
    assert not fell_back
    _assert_same(device, host)
    # Each shape refined its own cells: the thin shell was found.
    assert (host.values[1] >= level).sum() > 100
    assert 0 < host.num_evaluated < 3 * 32**3


def test_given_base_values_and_no_recompilation():
  traces = []

  @jax.jit
  def counted(points):
    traces.append(points.shape)
    return _shapes(points)

  base = np.asarray(_shapes(jnp.broadcast_to(jnp.asarray(
    multiresolution.base_points(32, 8).reshape(-1, 3)), (3, 9**3, 3)))
  ).reshape(3, 9, 9, 9)
  for level in (0.0, 1.0, -1.0):
    device, _ = multires_device.evaluate_multires_device(
      counted, level, batch_size=3, resolution=32, base_resolution=8,
      base_values=base, capacity=1.0)
    _assert_same(device, _host(level, base_values=base))
  # `counted` was traced once: one chunk shape for every level and call.
  assert traces == [(3, 16384, 3)]


def test_an_overflow_is_counted_and_falls_back_to_the_host():
  host = _host(0.0, chunk_size=64)
  device, fell_back = multires_device.evaluate_multires_device(
    FN, 0.0, batch_size=3, resolution=32, base_resolution=8,
    chunk_size=64, capacity=(64, 64))
  assert fell_back
  np.testing.assert_array_equal(device.values, host.values)
  np.testing.assert_array_equal(device.evaluated, host.evaluated)
  # The program itself evaluated no more than it held, and said so.
  plan = multires_device.make_plan(32, 8, chunk_size=64, capacity=(64, 64))
  base = multiresolution.base_points(32, 8).reshape(1, -1, 3)
  base = np.asarray(FN(np.repeat(base, 3, axis=0))).reshape(3, 9, 9, 9)
  _, evaluated, counts = jax.jit(lambda v: multires_device.refine(
    FN, 0.0, v, plan=plan))(base)
  assert multires_device.overflowed(counts, plan)
  assert (np.asarray(evaluated) <= host.evaluated).all()
  assert np.asarray(evaluated).sum() < host.num_evaluated
  with pytest.raises(ValueError, match="capacity"):
    multires_device.make_plan(32, 8, capacity=(1,))
  with pytest.raises(ValueError, match="capacity"):
    multires_device.make_plan(32, 8, capacity=0.0)


def test_region_grids_equal_the_host_path(trinary_model_path):
  model = jaxsc.load_model(trinary_model_path)
  rng = np.random.default_rng(0)
  points = rng.normal(size=(2, 256, 3)).astype(np.float32) * 0.3
  cloud = PointCloud(points=points, mask=np.ones((2, 256), bool))
  settings = model.settings(resolution=64)
  host = model.region_grids(cloud, dataclasses.replace(
    settings, device_multires=False))
  syncs = {}
  for capacity, fallbacks in ((1.0, 0), (1e-6, 2)):
    device = model.region_grids(cloud, dataclasses.replace(
      settings, device_multires=True, multires_capacity=capacity))
    assert device.timings["multires_fallbacks"] == fallbacks
    np.testing.assert_array_equal(device.occupied, host.occupied)
    np.testing.assert_array_equal(device.uncertain, host.uncertain)
    syncs[capacity] = device.timings["host_syncs"]
  # Encode, then one copy of the program's result; the host path (and a
  # fallback) waits once per chunk of every level.
  assert syncs[1.0] == 2
  assert host.timings["host_syncs"] > 2 and syncs[1e-6] > 2
