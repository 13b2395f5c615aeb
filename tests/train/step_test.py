"""The training and validation steps: objectives, keys, optimizer, counts."""

import os
import shutil
import tempfile

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from absl.testing import absltest, parameterized
from flax import nnx

from jaxsc.models import factory, params_io
from jaxsc.train import config as config_lib
from jaxsc.train import loop, parallel, state, step, synthetic
from jaxsc.types import Batch

_TINY = os.path.join(config_lib.CONFIG_DIR, "tiny.py")
# Small versions of each method: sizes only, the code paths are the real ones.
_METHODS = {
  "conv_onet_3plane": {"model.arch": "conv_onet_3plane",
                       "model.plane_resolution": 8},
  "mc_dropout": {"model.arch": "mc_dropout"},
  "vae": {"model.arch": "vae"},
  "realnvp": {"model.arch": "realnvp"},
}
_SIZES = {
  "conv_onet_3plane": dict(hidden_dim=8, feature_dim=8, num_blocks=2,
                           unet_depth=2, unet_start=8),
  "mc_dropout": dict(resolution=22, channels=(2, 4, 4), latent=8),
  "vae": dict(resolution=16, channels=(2, 4), generator_channels=(4, 2),
              latent=30, box_latent=24),
  "realnvp": dict(hidden=8, num_blocks=2, norm_every=1),
}


def _config(method=None, **overrides):
  base = {"train.batch_size": 2, "data.num_points": 128,
          "data.num_queries": 128}
  config = config_lib.load_config(_TINY, {**base, **(
    _METHODS[method] if method else {}), **overrides})
  if method:
    config.model.sizes = ml_collections.ConfigDict(_SIZES[method])
  return config


def _batch(config, index=0) -> Batch:
  return synthetic.make_batch(synthetic.SyntheticConfig(
    seed=0, num_shapes=2, batch_size=config.train.batch_size,
    num_points=config.data.num_points, num_queries=config.data.num_queries,
    padding=config.model.padding, trinary=config.model.num_classes == 3),
    index)


def _setup(config, loss_fn=None, flow=None):
  mesh = parallel.make_mesh(1)
  model = factory.make_model(config.model, rngs=nnx.Rngs(0))
  graphdef, params, model_state = state.split_model(model)
  tx = state.make_optimizer(config.train)
  train_state = parallel.replicate(
    state.create_train_state(params, model_state, tx), mesh)
  loss_fn = loss_fn or step.make_loss_fn(config, flow)
  train_step = step.make_train_step(graphdef, loss_fn, tx, mesh)
  return model, graphdef, train_state, train_step, mesh


class OptimizerTest(absltest.TestCase):

  def test_learning_rate_scales_with_the_batch(self):
    train = ml_collections.ConfigDict(dict(
      learning_rate=1e-4, lr_reference_batch=32, scale_lr=True,
      batch_size=8))
    self.assertAlmostEqual(state.learning_rate(train), 2.5e-5)
    train.scale_lr = False
    self.assertAlmostEqual(state.learning_rate(train), 1e-4)

  def test_weight_decay_spares_biases_and_norms(self):
    config = _config()
    model = nnx.Sequential(nnx.Linear(3, 4, rngs=nnx.Rngs(0)),
                           nnx.LayerNorm(4, rngs=nnx.Rngs(0)))
    _, params, _ = state.split_model(model)
    self.assertEqual(sorted(p.ndim for p in jax.tree.leaves(params)),
                     [1, 1, 1, 2])
    tx = state.make_optimizer(config.train)
    zeros = jax.tree.map(jnp.zeros_like, params)
    updates, _ = tx.update(zeros, tx.init(params), params)
    lr, wd = state.learning_rate(config.train), config.train.weight_decay
    for p, u in zip(jax.tree.leaves(params), jax.tree.leaves(updates),
                    strict=True):
      expected = -lr * wd * p if p.ndim >= 2 else jnp.zeros_like(p)
      np.testing.assert_allclose(u, expected, rtol=1e-6, atol=1e-12)


class _Probe(nnx.Module):
  """One weight: the step mechanics without a real model."""

  def __init__(self):
    self.w = nnx.Param(jnp.ones((3, 1)))


def _probe_loss(model, batch, key):
  loss = jnp.mean(batch.queries @ model.w[...])
  return loss, {"draw": jax.random.normal(key)}


class TrainStepTest(parameterized.TestCase):

  def setUp(self):
    super().setUp()
    # These steps run a few times: compiling fast beats running fast.
    jax.config.update("jax_disable_most_optimizations", True)
    self.addCleanup(jax.config.update, "jax_disable_most_optimizations",
                    False)

  def _probe_step(self):
    mesh = parallel.make_mesh(1)
    graphdef, params, rest = state.split_model(_Probe())
    tx = optax.sgd(0.1)
    train_state = state.create_train_state(params, rest, tx)
    return (parallel.replicate(train_state, mesh),
            step.make_train_step(graphdef, _probe_loss, tx, mesh), mesh)

  def test_key_is_folded_from_the_step_number(self):
    train_state, train_step, mesh = self._probe_step()
    batch = parallel.shard_batch(_batch(_config()), mesh)
    key = jax.random.key(7)
    for expected_step in range(3):
      train_state, metrics = train_step(train_state, batch, key)
      want = jax.random.normal(jax.random.fold_in(key, expected_step))
      np.testing.assert_allclose(metrics["draw"], want, rtol=1e-6)
    self.assertEqual(int(train_state.step), 3)

  def test_the_average_follows_the_weights_and_leaves_them_alone(self):
    mesh = parallel.make_mesh(1)
    graphdef, params, rest = state.split_model(_Probe())
    tx = optax.sgd(0.1)
    batch = parallel.shard_batch(_batch(_config()), mesh)
    runs = []
    for decay in (0.0, 0.5):
      train_state = parallel.replicate(state.create_train_state(
        params, rest, tx, ema=decay > 0), mesh)
      train_step = step.make_train_step(graphdef, _probe_loss, tx, mesh,
                                        ema_decay=decay)
      weights = [np.asarray(train_state.params["w"][...])]
      for _ in range(4):
        train_state, _ = train_step(train_state, batch, jax.random.key(0))
        weights.append(np.asarray(train_state.params["w"][...]))
      runs.append((train_state, weights))
    (plain, plain_weights), (kept, weights) = runs
    self.assertIsNone(plain.ema_params)
    np.testing.assert_array_equal(weights, plain_weights)
    # By hand: rate min(0.5, (1 + t) / (10 + t)) = 2/11, 3/12, 4/13, 0.5.
    average = weights[0]
    for t in range(1, 5):
      rate = min(0.5, (1 + t) / (10 + t))
      average = weights[t] + rate * (average - weights[t])
    np.testing.assert_allclose(kept.ema_params["w"][...], average,
                               rtol=1e-6)
    self.assertFalse(np.allclose(average, weights[-1]))
    self.assertIs(kept.eval_params, kept.ema_params)
    self.assertIs(plain.eval_params, plain.params)

  def test_first_nonfinite_step_is_recorded(self):
    train_state, train_step, mesh = self._probe_step()
    good = _batch(_config())
    bad = good.replace(queries=np.full_like(good.queries, np.inf))
    key = jax.random.key(0)
    for batch in (good, good, bad, good):
      train_state, _ = train_step(train_state,
                                  parallel.shard_batch(batch, mesh), key)
    self.assertEqual(int(train_state.nonfinite_step), 3)

  def test_state_is_donated(self):
    train_state, train_step, mesh = self._probe_step()
    old = train_state.params["w"][...]
    train_step(train_state, parallel.shard_batch(_batch(_config()), mesh),
               jax.random.key(0))
    self.assertTrue(old.is_deleted())

  def _loss_and_logits(self, config):
    """The objective and the logits it saw, one jitted call."""
    model = factory.make_model(config.model, rngs=nnx.Rngs(0))
    batch = _batch(config)
    loss_fn = step.make_loss_fn(config)

    @jax.jit
    def run(model, batch):
      logits = model.decode(model.encode(batch.cloud), batch.queries)
      return loss_fn(model, batch, None)[0], logits

    loss, logits = run(model, batch)
    return loss, np.asarray(logits, np.float64), batch

  def test_binary_objective_is_the_mean_bce(self):
    loss, logits, batch = self._loss_and_logits(_config("conv_onet_3plane"))
    target = batch.labels == 1
    bce = np.logaddexp(0, logits) - logits * target
    np.testing.assert_allclose(loss, bce.mean(), rtol=1e-5)

  def test_trinary_objective_is_the_mean_cross_entropy(self):
    loss, logits, batch = self._loss_and_logits(
      _config("conv_onet_3plane", **{"model.num_classes": 3}))
    self.assertTrue((batch.labels == 2).any())
    log_p = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    picked = np.take_along_axis(log_p, batch.labels[..., None], -1)
    np.testing.assert_allclose(loss, -picked.mean(), rtol=1e-5)

  def _flow_file(self):
    """A small box flow saved as realnvp.py's run would export it."""
    flow_config = _config("realnvp")
    flow = factory.make_model(flow_config.model, rngs=nnx.Rngs(1))
    folder = tempfile.mkdtemp()
    self.addCleanup(shutil.rmtree, folder)
    path = os.path.join(folder, "flow.npz")
    params_io.save_params(path, flow_config.model, nnx.state(flow))
    return path

  def test_query_targets_score_each_query_at_its_voxel(self):
    config = _config("mc_dropout")
    batch = _batch(config)
    model = factory.make_model(config.model, rngs=nnx.Rngs(0))
    r, h = model.resolution, (1 + model.padding) / 2
    rng = np.random.default_rng(0)
    grid = rng.normal(size=(2, r, r, r)).astype(np.float32)
    logits, targets, scale = step._reconstruction(
      jnp.asarray(grid), batch, model, "queries")
    # The voxel of each query, by hand: floor of its cell coordinate.
    cell = np.clip(np.floor((np.asarray(batch.queries) + h) * r / (2 * h)),
                   0, r - 1).astype(int)
    rows = np.arange(2)[:, None]
    want = grid[rows, cell[..., 0], cell[..., 1], cell[..., 2]]
    np.testing.assert_allclose(logits, want)
    np.testing.assert_array_equal(targets, np.asarray(batch.labels) == 1)
    self.assertAlmostEqual(scale, r ** 3 / config.data.num_queries)
    # "nearest" keeps the grid and gives it voxel targets.
    logits, targets, scale = step._reconstruction(
      jnp.asarray(grid), batch, model, "nearest")
    self.assertEqual(targets.shape, (2, r, r, r))
    self.assertEqual(scale, 1.0)

  @parameterized.parameters(
    ("conv_onet_3plane", "nearest"), ("mc_dropout", "nearest"),
    ("vae", "nearest"), ("realnvp", "nearest"), ("vae", "queries"))
  def test_every_method_trains(self, method, voxel_targets):
    extra = ({"train.flow_params": self._flow_file()} if method == "vae"
             else {})
    config = _config(method, **extra,
                     **{"train.voxel_targets": voxel_targets})
    flow = loop.load_flow(config)
    _, _, train_state, train_step, mesh = _setup(config, flow=flow)
    before = jax.device_get(train_state)
    key = jax.random.key(0)
    losses = []
    for i in range(2):
      batch = parallel.shard_batch(_batch(config, i), mesh)
      train_state, metrics = train_step(train_state, batch, key)
      losses.append(float(metrics["loss"]))
    self.assertTrue(np.all(np.isfinite(losses)), losses)
    after = jax.device_get(train_state)
    changed = jax.tree.map(lambda a, b: not np.array_equal(a, b),
                           before.params, after.params)
    self.assertTrue(any(jax.tree.leaves(changed)))
    if method in ("mc_dropout", "realnvp"):
      # Batch-norm statistics leave the step updated.
      stats = jax.tree.map(lambda a, b: not np.array_equal(a, b),
                           before.model_state, after.model_state)
      self.assertTrue(all(jax.tree.leaves(stats)))

  def test_microbatches_give_the_full_batch_update(self):
    config = _config("conv_onet_3plane", **{"train.batch_size": 4})
    batch = _batch(config)
    out = []
    for count in (1, 2):
      mesh = parallel.make_mesh(1)
      model = factory.make_model(config.model, rngs=nnx.Rngs(0))
      graphdef, params, model_state = state.split_model(model)
      # Plain SGD: the update is the gradient (Adam's first step would
      # amplify float noise of near-zero gradients to the full rate).
      tx = optax.sgd(1.0)
      train_state = parallel.replicate(
        state.create_train_state(params, model_state, tx), mesh)
      train_step = step.make_train_step(graphdef, step.make_loss_fn(config),
                                        tx, mesh, microbatches=count)
      out.append(jax.device_get(train_step(
        train_state, parallel.shard_batch(batch, mesh), jax.random.key(0))))
    (full, full_metrics), (parts, parts_metrics) = out
    np.testing.assert_allclose(parts_metrics["loss"], full_metrics["loss"],
                               rtol=1e-5)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(
      a, b, rtol=1e-4, atol=1e-6), parts.params, full.params)

  def test_microbatches_take_rows_from_every_device(self):
    batch = np.arange(8)
    parts = np.asarray(step.split_microbatches(batch, 2))
    np.testing.assert_array_equal(parts, [[0, 2, 4, 6], [1, 3, 5, 7]])

  def test_vae_needs_its_flow(self):
    with self.assertRaisesRegex(config_lib.ConfigError, "flow_params"):
      _config("vae")
    config = _config("vae", **{"train.flow_params": self._flow_file()})
    with self.assertRaisesRegex(ValueError, "box flow"):
      step.make_loss_fn(config)


class BoxesTest(absltest.TestCase):

  def test_box_of_occupied_queries(self):
    config = _config()
    batch = _batch(config)
    corners = np.asarray(step.boxes(batch)).reshape(-1, 8, 3)
    for i in range(batch.labels.shape[0]):
      occupied = batch.queries[i][batch.labels[i] == 1]
      np.testing.assert_allclose(corners[i].min(0), occupied.min(0))
      np.testing.assert_allclose(corners[i].max(0), occupied.max(0))

  def test_jitter_moves_every_coordinate_within_range(self):
    batch = _batch(_config())
    plain = np.asarray(step.boxes(batch))
    moved = np.asarray(step.boxes(batch, jax.random.key(0), 0.1))
    self.assertTrue(np.all(np.abs(moved - plain) <= 0.1 + 1e-6))
    self.assertTrue(np.all(moved != plain))
    # The shifts are the key's own U(-0.1, 0.1) draw, one per number.
    shifts = jax.random.uniform(jax.random.key(0), plain.shape,
                                minval=-0.1, maxval=0.1)
    np.testing.assert_allclose(moved - plain, shifts, atol=1e-6)


class EvalStepTest(parameterized.TestCase):

  def setUp(self):
    super().setUp()
    jax.config.update("jax_disable_most_optimizations", True)
    self.addCleanup(jax.config.update, "jax_disable_most_optimizations",
                    False)

  @parameterized.parameters(1, 3)
  def test_counts_match_numpy(self, num_classes):
    config = _config("conv_onet_3plane", **{
      "model.num_classes": num_classes, "eval.threshold": 0.4})
    model, graphdef, train_state, _, mesh = _setup(config)
    batch = _batch(config)
    batch = batch.replace(labels=batch.labels.copy())
    batch.labels[0, :10] = -1  # padding points count nowhere
    eval_step = step.make_eval_step(graphdef, config, mesh)
    out = jax.device_get(eval_step(train_state.params,
                                   train_state.model_state,
                                   parallel.shard_batch(batch, mesh)))
    logits = np.asarray(jax.jit(
      lambda m, c, q: m.decode(m.encode(c), q))(model, batch.cloud,
                                                batch.queries))
    valid = batch.labels >= 0
    if num_classes == 1:
      preds = {"occupied": 1 / (1 + np.exp(-logits)) >= 0.4}
    else:
      probs = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
      preds = {"occupied": probs[..., 1] >= 0.4,
               "uncertain": probs[..., 2] >= 0.5}
    self.assertEqual(set(out), set(preds))
    for name, pred in preds.items():
      truth = batch.labels == (1 if name == "occupied" else 2)
      want = [((pred & truth) & valid).sum(-1),
              ((pred & ~truth) & valid).sum(-1),
              ((~pred & truth) & valid).sum(-1),
              ((~pred & ~truth) & valid).sum(-1)]
      np.testing.assert_array_equal(out[name], np.stack(want, -1))


if __name__ == "__main__":
  absltest.main()
