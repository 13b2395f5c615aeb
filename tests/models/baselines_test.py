"""Tests of the voxel baselines: the MC-dropout net, PSSNet and RealNVP."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
from absl.testing import absltest, parameterized
from flax import nnx

from jaxsc.geometry import voxels
from jaxsc.models import dropout_net, factory, occupancy, vae, voxel_layers
from jaxsc.types import PointCloud

_TINY_DROPOUT = {"resolution": 22, "channels": (4, 8, 8), "latent": 16}
_TINY_VAE = {"resolution": 16, "channels": (4, 8, 8, 8),
             "generator_channels": (8, 8, 4, 4), "latent": 12,
             "box_latent": 4}


def setUpModule():  # noqa: N802 - unittest's name
  # Compiling dominates these tests; the programs are tiny or run once.
  jax.config.update("jax_disable_most_optimizations", True)


def tearDownModule():  # noqa: N802
  jax.config.update("jax_disable_most_optimizations", False)


def _cloud(seed, b=2, n=160, padded=40):
  """Clouds whose last `padded` rows are padding, with arbitrary values."""
  rng = np.random.default_rng(seed)
  points = rng.uniform(-0.7, 0.7, (b, n + padded, 3)).astype(np.float32)
  mask = np.arange(n + padded)[None].repeat(b, 0) < n
  return PointCloud(points=jnp.asarray(points), mask=jnp.asarray(mask))


def _queries(seed, b=2, m=64):
  rng = np.random.default_rng(seed)
  return jnp.asarray(rng.uniform(-1.4, 1.4, (b, m, 3)).astype(np.float32))


def _num_params(model):
  return sum(int(np.prod(x.shape))
             for x in jax.tree.leaves(nnx.state(model, nnx.Param)))


def _differ(a, b):
  return float(jnp.max(jnp.abs(a - b))) > 1e-6


def _materialize(make):
  """The model `make()` builds, its weights drawn by numpy.

  PyTorch-like scales. numpy draws the weights in a fraction of the time
  that jax's initialisers, compiled once per shape, take on a busy CPU;
  initialisation itself is covered by the parameter counts and
  `VoxelLayersTest`. BatchNorm statistics start at 1.
  """
  graphdef, params, rest = nnx.split(nnx.eval_shape(make), nnx.Param, ...)
  rng = np.random.default_rng(0)

  def draw(x):
    bound = 1.0 / np.sqrt(max(1, int(np.prod(x.shape[:-1]))))
    return jnp.asarray(rng.uniform(-bound, bound, x.shape).astype(np.float32))

  params = jax.tree.map(draw, params)
  rest = jax.tree.map(lambda x: jnp.ones(x.shape, x.dtype), rest)
  return nnx.merge(graphdef, params, rest)


@functools.cache
def _tiny(kind):
  """One small model per kind, shared by the tests of this module."""
  if kind == "vae":
    return _materialize(lambda: vae.PSSNet(**_TINY_VAE, rngs=nnx.Rngs(0)))
  model = _materialize(
    lambda: dropout_net.DropoutNet(**_TINY_DROPOUT, rngs=nnx.Rngs(0)))
  if kind == "dropout_without_fc":
    model.fc_dropout.rate = 0.0
  return model


@functools.cache
def _functions(kind):
  return occupancy.occupancy_functions(_tiny(kind))


def _encode(kind, cloud, key=None):
  fns, params = _functions(kind)
  return fns.encode(params, cloud, key).voxels


def _check_sampling(test, kind, cloud, points):
  """`occupancy.sample` equals mean and unbiased variance of passes."""
  fns, params = _functions(kind)
  keys = jax.random.split(jax.random.key(7), 4)
  mean, var = fns.sample(params, cloud, points, keys)
  probs = np.stack([
    jax.nn.sigmoid(voxels.lookup(_encode(kind, cloud, k), points, 1.5))
    for k in keys])
  np.testing.assert_allclose(mean, probs.mean(0), atol=1e-5)
  np.testing.assert_allclose(var, probs.var(0, ddof=1), atol=1e-6)
  outside = np.any(np.abs(np.asarray(points)) > 1.25, axis=-1)
  test.assertTrue(outside.any())
  np.testing.assert_array_equal(np.asarray(mean)[outside], 0.0)
  test.assertGreater(float(var.max()), 0.0)
  field = fns.encode(params, cloud, keys[0])
  np.testing.assert_array_equal(
    fns.logits(params, field, points),
    voxels.lookup(field.voxels, points, 1.5))


class FactoryTest(parameterized.TestCase):

  @parameterized.parameters(("mc_dropout", 35_534_289), ("vae", 22_465_073),
                            ("realnvp", 2_253_136))
  def test_official_parameter_counts(self, arch, count):
    model = factory.abstract_model({"arch": arch})
    self.assertEqual(_num_params(model), count)

  def test_baselines_are_binary_only(self):
    with self.assertRaisesRegex(ValueError, "num_classes must be 1"):
      factory.make_model({"arch": "vae", "num_classes": 3},
                         rngs=nnx.Rngs(0))

  def test_rejects_unknown_sizes(self):
    with self.assertRaisesRegex(ValueError, "unknown keys"):
      factory.make_model({"arch": "mc_dropout", "sizes": {"width": 3}},
                         rngs=nnx.Rngs(0))


class FullSizeTest(parameterized.TestCase):

  @parameterized.parameters((dropout_net.DropoutNet, 40), (vae.PSSNet, 64))
  def test_forward_at_batch_one(self, cls, r):
    model = _materialize(lambda: cls(rngs=nnx.Rngs(0)))
    points = _queries(0, b=1, m=32)
    fns, params = occupancy.occupancy_functions(model)
    field = fns.encode(params, _cloud(0, b=1), jax.random.key(1))
    self.assertEqual(field.voxels.shape, (1, r, r, r))
    self.assertTrue(bool(jnp.all(jnp.isfinite(field.voxels))))
    self.assertGreater(float(jnp.std(field.voxels)), 0.0)
    np.testing.assert_array_equal(
      fns.logits(params, field, points),
      voxels.lookup(field.voxels, points, 1.5))


def _np_conv(x, w, bias, stride, lo, hi):
  """PyTorch's conv3d, one output voxel at a time."""
  x = np.pad(x, ((0, 0),) + ((lo, hi),) * 3 + ((0, 0),))
  k = w.shape[0]
  n = (x.shape[1] - k) // stride + 1
  y = np.zeros((x.shape[0], n, n, n, w.shape[-1]))
  for i, j, h in itertools.product(range(n), repeat=3):
    window = x[:, stride * i:stride * i + k, stride * j:stride * j + k,
               stride * h:stride * h + k]
    y[:, i, j, h] = np.einsum("bxyzc,xyzco->bo", window, w)
  return y + bias


def _np_conv_transpose(x, w, bias, stride, padding, output_padding):
  """PyTorch's conv_transpose3d: each input voxel scatters `x * w`."""
  n, k = x.shape[1], w.shape[0]
  full = (n - 1) * stride + k
  y = np.zeros((x.shape[0],) + (full + output_padding,) * 3 + (w.shape[-1],))
  for i, j, h in itertools.product(range(n), repeat=3):
    y[:, stride * i:stride * i + k, stride * j:stride * j + k,
      stride * h:stride * h + k] += np.einsum("bc,xyzco->bxyzo",
                                              x[:, i, j, h], w)
  side = full - 2 * padding + output_padding
  p = padding
  return y[:, p:p + side, p:p + side, p:p + side] + bias


class VoxelLayersTest(parameterized.TestCase):

  # The last cases have fewer outputs over all taps than inputs, the
  # contract-first path of `correlate`.
  @parameterized.parameters((4, 2, 0, 19, 3, 2), (4, 2, 0, 8, 3, 2),
                            (2, 1, (0, 1), 5, 3, 2), (2, 2, 0, 5, 3, 2),
                            (2, 1, (0, 1), 5, 16, 1))
  def test_conv_matches_numpy(self, k, stride, padding, n, cin, cout):
    layer = _materialize(lambda: voxel_layers.Conv3d(
      cin, cout, k, stride=stride, padding=padding, rngs=nnx.Rngs(0)))
    lo, hi = (padding, padding) if isinstance(padding, int) else padding
    x = np.random.default_rng(n).normal(size=(2, n, n, n, cin))
    want = _np_conv(x, np.asarray(layer.kernel[...]),
                    np.asarray(layer.bias[...]), stride, lo, hi)
    np.testing.assert_allclose(layer(jnp.asarray(x, jnp.float32)), want,
                               atol=1e-5)

  @parameterized.parameters((4, 2, 0, 0, 3, 3, 2), (4, 2, 0, 1, 4, 3, 2),
                            (2, 2, 0, 0, 3, 3, 2), (2, 1, 1, 0, 4, 3, 2),
                            (2, 1, 1, 0, 4, 16, 1), (4, 2, 0, 1, 3, 64, 1))
  def test_conv_transpose_matches_numpy(self, k, stride, padding, extra, n,
                                        cin, cout):
    layer = _materialize(lambda: voxel_layers.ConvTranspose3d(
      cin, cout, k, stride=stride, padding=padding, output_padding=extra,
      rngs=nnx.Rngs(0)))
    x = np.random.default_rng(n).normal(size=(2, n, n, n, cin))
    want = _np_conv_transpose(x, np.asarray(layer.kernel[...]),
                              np.asarray(layer.bias[...]), stride, padding,
                              extra)
    np.testing.assert_allclose(layer(jnp.asarray(x, jnp.float32)), want,
                               atol=1e-5)

  def test_pytorch_initialisation_bounds(self):
    layer = voxel_layers.ConvTranspose3d(16, 2, 2, stride=2, rngs=nnx.Rngs(0))
    bound = 1.0 / np.sqrt(2 * 8)  # PyTorch's fan_in of a transposed conv
    kernel = np.asarray(layer.kernel[...])
    self.assertLessEqual(np.abs(kernel).max(), bound)
    self.assertGreater(np.abs(kernel).max(), 0.9 * bound)
    np.testing.assert_allclose(kernel.std(), bound / np.sqrt(3), rtol=0.1)

  def test_rejects_bad_arguments(self):
    with self.assertRaisesRegex(ValueError, "multiple of stride"):
      voxel_layers.Conv3d(1, 1, 3, stride=2, rngs=nnx.Rngs(0))
    with self.assertRaisesRegex(ValueError, "output_padding"):
      voxel_layers.ConvTranspose3d(1, 1, 4, stride=2, output_padding=2,
                                   rngs=nnx.Rngs(0))


@functools.cache
def _no_fc_passes():
  """Passes of the tiny net without bottleneck dropout, one program.

  Evaluation passes, then two training passes through `nnx.split`/`merge`,
  with the BatchNorm statistics after the evaluations and after the first
  training pass.
  """
  graphdef, params, stats = nnx.split(_tiny("dropout_without_fc"),
                                      nnx.Param, nnx.BatchStat)

  @jax.jit
  def passes(params, stats, cloud, k1, k2):
    model = nnx.merge(graphdef, params, stats)
    out = {"sampled": model.encode(cloud, key=k1).voxels,
           "mean": model.encode(cloud).voxels}
    # nnx.state views the live variables; clone to keep a snapshot.
    out["evaluated"] = nnx.clone(nnx.state(model, nnx.BatchStat))
    out["train1"] = model.train_forward(cloud, key=k1)
    out["trained"] = nnx.clone(nnx.state(model, nnx.BatchStat))
    out["train2"] = model.train_forward(cloud, key=k2)
    return out

  return passes(params, stats, _cloud(1), jax.random.key(1),
                jax.random.key(2))


class DropoutNetTest(absltest.TestCase):

  def test_keys_drive_the_samples(self):
    cloud, k1, k2 = _cloud(1), jax.random.key(1), jax.random.key(2)
    enc = functools.partial(_encode, "dropout", cloud)
    np.testing.assert_array_equal(enc(None), enc(None))
    np.testing.assert_array_equal(enc(k1), enc(k1))
    self.assertTrue(_differ(enc(k1), enc(k2)))
    self.assertTrue(_differ(enc(k1), enc(None)))

  def test_only_bottleneck_dropouts_at_test_time(self):
    passes = _no_fc_passes()
    np.testing.assert_allclose(passes["sampled"], passes["mean"], atol=1e-6)
    self.assertTrue(_differ(passes["train1"], passes["train2"]))

  def test_padded_points_change_nothing(self):
    cloud, key = _cloud(1), jax.random.key(3)
    moved = PointCloud(points=jnp.where(cloud.mask[..., None], cloud.points,
                                        0.1), mask=cloud.mask)
    np.testing.assert_array_equal(_encode("dropout", cloud, key),
                                  _encode("dropout", moved, key))

  def test_batch_norm_statistics_through_split_and_merge(self):
    passes = _no_fc_passes()
    model, cloud = _tiny("dropout_without_fc"), _cloud(1)
    initial = jax.tree.map(np.asarray, nnx.state(model, nnx.BatchStat))
    jax.tree.map(np.testing.assert_array_equal, passes["evaluated"], initial)
    grid = model.voxelize(cloud)[..., None]
    act = np.asarray(jax.nn.leaky_relu(model.e0(grid)))
    act = act.reshape(-1, act.shape[-1])
    old, new = initial["norm"], passes["trained"]["norm"]
    np.testing.assert_allclose(new["mean"][...],
                               0.9 * old["mean"][...] + 0.1 * act.mean(0),
                               rtol=1e-4)
    np.testing.assert_allclose(new["var"][...],
                               0.9 * old["var"][...] + 0.1 * act.var(0),
                               rtol=1e-4)

  def test_sampling_through_occupancy_functions(self):
    _check_sampling(self, "dropout", _cloud(1), _queries(5))

  def test_rejects_bad_input(self):
    model = _tiny("dropout")
    with self.assertRaisesRegex(ValueError, "needs a dropout key"):
      model(jnp.zeros((1, 22, 22, 22)), train=True)
    with self.assertRaisesRegex(ValueError, "occupancy must be"):
      model(jnp.zeros((1, 20, 20, 20)))
    with self.assertRaisesRegex(ValueError, "resolution must be >= 22"):
      dropout_net.DropoutNet(resolution=21, rngs=nnx.Rngs(0))


@functools.cache
def _vae_passes():
  """Training passes (with and without a box) and decodings of the tiny
  VAE, in one compiled program: `(box, key, out, plain, generated, mean)`."""
  graphdef, state = nnx.split(_tiny("vae"))
  k = _TINY_VAE["box_latent"]
  box = jnp.arange(2 * k, dtype=jnp.float32).reshape(2, k)

  @jax.jit
  def passes(state, cloud, box, key):
    model = nnx.merge(graphdef, state)
    out = model.train_forward(cloud, box, key=key)
    plain = model.train_forward(cloud, key=key)
    return out, plain, model.generate(out.z), model.generate(out.mean)

  key = jax.random.key(4)
  return (box, key) + passes(state, _cloud(2), box, key)


class PSSNetTest(absltest.TestCase):

  def test_key_none_decodes_the_posterior_mean(self):
    decoded_mean = _vae_passes()[-1]
    np.testing.assert_allclose(_encode("vae", _cloud(2)), decoded_mean,
                               atol=1e-6)

  def test_keys_drive_the_samples(self):
    cloud, k1, k2 = _cloud(2), jax.random.key(1), jax.random.key(2)
    np.testing.assert_array_equal(_encode("vae", cloud, k1),
                                  _encode("vae", cloud, k1))
    self.assertTrue(_differ(_encode("vae", cloud, k1),
                            _encode("vae", cloud, k2)))

  def test_padded_points_change_nothing(self):
    cloud, key = _cloud(2), jax.random.key(3)
    moved = PointCloud(points=jnp.where(cloud.mask[..., None], cloud.points,
                                        -0.2), mask=cloud.mask)
    np.testing.assert_array_equal(_encode("vae", cloud, key),
                                  _encode("vae", moved, key))

  def test_train_forward_inserts_the_box_latent(self):
    box, key, out, plain, generated, _ = _vae_passes()
    k = box.shape[1]
    sample = vae.reparameterize(key, out.mean, out.logvar)
    np.testing.assert_array_equal(out.z[:, -k:], box)
    np.testing.assert_allclose(out.z[:, :-k], sample[:, :-k], atol=1e-6)
    np.testing.assert_allclose(out.logits, generated, atol=1e-5)
    np.testing.assert_allclose(plain.z, sample, atol=1e-6)
    with self.assertRaisesRegex(ValueError, "box_latent must be"):
      _tiny("vae").train_forward(_cloud(2), box[:, :-1], key=key)

  def test_sampling_through_occupancy_functions(self):
    _check_sampling(self, "vae", _cloud(2), _queries(6))

  def test_box_corners(self):
    rng = np.random.default_rng(8)
    points = rng.normal(size=(2, 30, 3)).astype(np.float32)
    mask = rng.random((2, 30)) < 0.6
    got = vae.box_corners(points, mask)
    for b in range(2):
      real = points[b][mask[b]]
      bounds = np.stack([real.min(0), real.max(0)])
      want = [[bounds[i, 0], bounds[j, 1], bounds[k, 2]]
              for i, j, k in itertools.product((0, 1), repeat=3)]
      np.testing.assert_array_equal(got[b], np.ravel(want))
    np.testing.assert_allclose(vae.box_corners(jnp.asarray(points),
                                               jnp.asarray(mask), xnp=jnp),
                               got)


def _tiny_flow(dim=4, num_blocks=4):
  """A small flow whose BatchNorm bijectors are far from the identity."""
  flow = _materialize(lambda: vae.RealNVP(dim=dim, hidden=8,
                                          num_blocks=num_blocks, norm_every=3,
                                          rngs=nnx.Rngs(0)))
  rng = np.random.default_rng(0)
  for norm in flow.norms:
    norm.gamma[...] = jnp.asarray(rng.uniform(0.5, 2.0, dim), jnp.float32)
    norm.beta[...] = jnp.asarray(rng.normal(size=dim), jnp.float32)
    norm.mean[...] = jnp.asarray(rng.normal(size=dim), jnp.float32)
    norm.var[...] = jnp.asarray(rng.uniform(0.5, 2.0, dim), jnp.float32)
  return flow


class RealNVPTest(absltest.TestCase):

  def test_forward_inverts_inverse(self):
    flow = _tiny_flow()
    x = jax.random.normal(jax.random.key(0), (6, 4))

    @jax.jit
    def round_trip(x):
      z, log_det = flow.inverse(x)
      return (z, log_det) + flow.forward(z)

    z, log_det, back, log_det_back = round_trip(x)
    np.testing.assert_allclose(back, x, atol=1e-5)
    np.testing.assert_allclose(log_det_back, -log_det, atol=1e-5)
    self.assertTrue(_differ(z, x))

  def test_log_det_matches_numerical_jacobian(self):
    flow = _tiny_flow()
    x = np.asarray(jax.random.normal(jax.random.key(1), (3, 4)), np.float32)
    h = 1e-3
    steps = np.concatenate([np.eye(4), -np.eye(4)]).astype(np.float32) * h
    moved = (x[:, None] + steps[None]).reshape(-1, 4)

    @jax.jit
    def latents_and_jacobians(x, moved):
      one = lambda v: flow.inverse(v[None])[0][0]
      return flow.inverse(x)[1], flow.inverse(moved)[0], jax.vmap(
        jax.jacfwd(one))(x)

    log_det, z, jacobians = latents_and_jacobians(x, moved)
    z = np.asarray(z, np.float64).reshape(3, 2, 4, 4)
    numeric = np.linalg.slogdet(
      np.swapaxes((z[:, 0] - z[:, 1]) / (2 * h), 1, 2))[1]
    exact = np.linalg.slogdet(np.asarray(jacobians, np.float64))[1]
    np.testing.assert_allclose(log_det, numeric, atol=2e-2)
    np.testing.assert_allclose(log_det, exact, atol=1e-4)

  def test_density_integrates_to_one(self):
    flow = _tiny_flow(dim=2, num_blocks=2)
    axis = np.linspace(-12, 12, 401, dtype=np.float32)
    grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    z, log_det = jax.jit(flow.inverse)(jnp.asarray(grid))
    log_p = -0.5 * jnp.sum(z ** 2, -1) - np.log(2 * np.pi) + log_det
    total = float(jnp.sum(jnp.exp(log_p))) * (axis[1] - axis[0]) ** 2
    self.assertAlmostEqual(total, 1.0, delta=0.02)

  def test_batch_norm_training_uses_and_updates_batch_statistics(self):
    norm = vae.BatchNormBijector(3)
    x = np.asarray(jax.random.normal(jax.random.key(2), (50, 3)) * 2 + 1)
    z, log_det = norm.inverse(jnp.asarray(x), train=True)
    var = x.var(0) + 1e-3
    np.testing.assert_allclose(z, (x - x.mean(0)) / np.sqrt(var), atol=1e-4)
    np.testing.assert_allclose(log_det, -0.5 * np.log(var).sum(), rtol=1e-4)
    np.testing.assert_allclose(norm.mean[...], 0.01 * x.mean(0), atol=1e-6)
    np.testing.assert_allclose(norm.var[...], 0.99 + 0.01 * var, rtol=1e-5)

  def test_rejects_bad_shapes(self):
    with self.assertRaisesRegex(ValueError, r"x must be \(b, 4\)"):
      _tiny_flow().inverse(jnp.zeros((2, 3)))


if __name__ == "__main__":
  absltest.main()
