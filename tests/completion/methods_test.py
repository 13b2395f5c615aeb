"""Tests of jaxsc.completion.methods: the registry, and each method's fields
agree with its rule."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsc.completion import methods
from jaxsc.models.occupancy import OccupancyFunctions
from jaxsc.types import FeatureField, PointCloud
from jaxsc.uncertainty import measures, rules, transforms


def _fake_functions(num_classes: int) -> OccupancyFunctions:
  """Analytic queries: a ball of radius 0.5 plus a per-pass random shift.

  Compiling a network would dominate the test; the methods only see the
  query functions, so an analytic field with a stochastic encoder tests
  every rule's wiring.
  """
  def encode(params, cloud, key=None):
    b = cloud.points.shape[0]
    shift = (jnp.zeros((b, 1)) if key is None
             else 0.5 * jax.random.normal(key, (b, 1)))
    return FeatureField(voxels=shift + params["bias"])

  def logits(params, field, points):
    occupied = 4.0 * (0.5 - jnp.linalg.norm(points, axis=-1)) + field.voxels
    if num_classes == 1:
      return occupied
    hidden = 2.0 * jnp.sin(3.0 * points[..., 0]) - 0.5
    return jnp.stack([-occupied, occupied, hidden], axis=-1)

  return OccupancyFunctions(encode=encode, logits=logits,
                            logits_and_grad=None, sample=None,
                            num_classes=num_classes, padding=1.5)


@pytest.fixture(scope="module")
def inputs():
  rng = np.random.default_rng(0)
  cloud = PointCloud(
    points=rng.uniform(-0.5, 0.5, (2, 64, 3)).astype(np.float32),
    mask=np.arange(64)[None, :].repeat(2, 0) < np.array([[64], [40]]))
  points = rng.uniform(-1.2, 1.2, (2, 4096, 3)).astype(np.float32)
  return cloud, points


_PARAMS = {"bias": jnp.asarray(0.2)}


def _expected(method, fns, cloud, points, tau, tau_u, key):
  """The rule applied to independently computed model outputs."""
  if method == "trinary":
    logits = np.asarray(fns.logits(_PARAMS, fns.encode(_PARAMS, cloud),
                                   points))
    return rules.trinary_rule(logits, tau=tau, tau_u=tau_u), None
  if method == "gradient":
    logits, norm = transforms.value_and_grad_norm(fns.logits)(
      _PARAMS, fns.encode(_PARAMS, cloud), points)
    reference = np.full((2, 1), float(np.median(norm)), np.float32)
    return rules.gradient_rule(np.asarray(logits), np.asarray(norm),
                               tau=tau, tau_u=tau_u,
                               reference=reference), reference
  probs = np.stack([np.asarray(jax.nn.sigmoid(fns.logits(
    _PARAMS, fns.encode(_PARAMS, cloud, k), points)))
    for k in jax.random.split(key, 20)])
  mean, var = probs.mean(0), probs.var(0, ddof=1)
  reference = np.full((2, 1), float(np.median(var)), np.float32)
  return rules.variance_rule(mean, var, tau=tau, tau_u=tau_u,
                             reference=reference), reference


@pytest.mark.parametrize("method,tau,tau_u", [
  ("trinary", 0.6, 0.3), ("gradient", 0.6, 0.1), ("dropout", 0.6, 0.1)])
def test_fields_are_the_rules(inputs, method, tau, tau_u):
  cloud, points = inputs
  fns = _fake_functions(3 if method == "trinary" else 1)
  key = jax.random.key(0)
  expected, reference = _expected(method, fns, cloud, points, tau, tau_u,
                                  key)
  fields = methods.region_fields(fns, method, tau, tau_u)
  state = fields.prepare(_PARAMS, cloud, key)
  if reference is None:
    reference = np.zeros((2, 1), np.float32)
  occupied = np.asarray(fields.occupied(_PARAMS, state, points))
  uncertain = np.asarray(fields.uncertain(_PARAMS, state, points, reference))
  assert fields.occupied_level == pytest.approx(float(measures.logit(tau)))
  assert fields.uncertain_level == pytest.approx(float(measures.logit(tau_u)))
  np.testing.assert_array_equal(occupied >= fields.occupied_level,
                                expected.occupied)
  np.testing.assert_array_equal(uncertain >= fields.uncertain_level,
                                expected.uncertain)
  # Both regions are non-trivial, so the comparison says something.
  for mask in expected:
    assert 0.01 < np.mean(mask) < 0.99
  assert (fields.statistic is None) == (method == "trinary")
  # Dense grids take both fields from one pass: the same values.
  both = fields.both(_PARAMS, state, points, reference)
  np.testing.assert_allclose(both[0], occupied, rtol=1e-6, atol=1e-6)
  np.testing.assert_allclose(both[1], uncertain, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("method,arch,classes,ok", [
  ("trinary", "conv_onet_grid", 3, True),
  ("trinary", "conv_onet_grid", 1, False),
  ("gradient", "conv_onet_3plane", 1, True),
  ("dropout", "conv_onet_grid", 1, False),
  ("vae", "vae", 1, True),
])
def test_compatibility(method, arch, classes, ok):
  assert (methods.get(method).incompatibility(arch, classes) is None) == ok


@pytest.mark.parametrize("method,tau,tau_u", [
  ("gradient", 0.5, 0.6), ("dropout", 0.9, 0.6), ("trinary", 1.0, 0.2)])
def test_bad_thresholds(method, tau, tau_u):
  with pytest.raises(ValueError, match="threshold"):
    methods.get(method).check_thresholds(tau, tau_u)
