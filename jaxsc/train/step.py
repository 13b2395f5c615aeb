"""The jitted training and validation steps of every method.

`make_train_step` returns `train_step(state, batch, key) -> (state,
metrics)`: pure, jitted once, the state donated, the step's key
`fold_in(key, state.step)` so that a resumed run draws what the
uninterrupted one would have. With a mesh of several devices the state is
replicated and the batch split along "data"; XLA adds the gradient
all-reduce, so the update equals the single-device one.

Each method's objective is a `LossFn(model, batch, key) -> (loss,
metrics)` picked by `make_loss_fn`, one explicit branch per architecture:

  conv_onet_*  BCE of the occupancy logit (binary) or 3-way CE (trinary),
               mean over query points.
  mc_dropout   voxel BCE, all dropouts on; voxel targets take the label of
               the nearest query point (`voxels.transfer_nearest`), or with
               `config.train.voxel_targets = "queries"` each query is
               scored against the logit of its voxel (`voxels.lookup`).
  vae          reconstruction + KL + box NLL (`losses.vae_loss`) with the
               box latent from a frozen, pretrained RealNVP.
  realnvp      NLL of jittered boxes (`losses.flow_nll`).

The boxes are those of the occupied query points of each view (labels are
the true occupancy for these binary methods), standing in for the box of
the complete surface that the official data carries.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from jaxsc.geometry import voxels
from jaxsc.models import vae
from jaxsc.train import losses, parallel
from jaxsc.train.state import TrainState, ema_update
from jaxsc.types import Batch

LossFn = Callable[[nnx.Module, Batch, jax.Array],
                  tuple[jax.Array, dict[str, jax.Array]]]
CONV_ONET_ARCHS = ("conv_onet_grid", "conv_onet_3plane")


def _accuracy(hits: jax.Array) -> jax.Array:
  return jnp.mean(hits.astype(jnp.float32))


def _conv_onet_loss(num_classes: int) -> LossFn:
  """Mean BCE (binary) or 3-way CE (trinary) over all query points."""

  def loss_fn(model, batch: Batch, key):
    del key  # ConvONet trains without dropout.
    logits = model.decode(model.encode(batch.cloud), batch.queries)
    if num_classes == 1:
      occupied = batch.labels == 1
      loss = losses.binary_loss(logits, occupied.astype(jnp.float32))
      return loss, {"accuracy": _accuracy((logits > 0) == occupied)}
    loss = losses.trinary_loss(logits, batch.labels)
    return loss, {"accuracy": _accuracy(
      jnp.argmax(logits, axis=-1) == batch.labels)}

  return loss_fn


def voxel_targets(batch: Batch, resolution: int, padding: float
                  ) -> jax.Array:
  """`(b, r, r, r)` occupancy of each voxel centre's nearest query."""
  occupied = (batch.labels == 1).astype(jnp.float32)
  return voxels.transfer_nearest(batch.queries, occupied, resolution,
                                 padding)


def _reconstruction(logits: jax.Array, batch: Batch, model, mode: str
                    ) -> tuple[jax.Array, jax.Array, float]:
  """What a voxel baseline's BCE compares, by `config.train.voxel_targets`.

  Args:
    logits: `(b, r, r, r)` decoded voxel logits.
    mode: "nearest" (voxel targets) or "queries" (voxel logits at queries).

  Returns:
    `(logits, targets, voxels_per_target)`: `(b, r, r, r)` both with 1 for
    "nearest"; `(b, m)` both and `r^3 / m` for "queries", so that a sum over
    targets scaled by it estimates the sum over voxels.
  """
  if mode == "queries":
    occupied = (batch.labels == 1).astype(jnp.float32)
    return (voxels.lookup(logits, batch.queries, model.padding), occupied,
            model.resolution ** 3 / batch.queries.shape[1])
  return logits, voxel_targets(batch, model.resolution, model.padding), 1.0


def _dropout_net_loss(mode: str) -> LossFn:
  """Voxel BCE of the MC-dropout net in training mode."""

  def loss_fn(model, batch: Batch, key):
    logits, target, _ = _reconstruction(
      model.train_forward(batch.cloud, key=key), batch, model, mode)
    loss = losses.dropout_net_loss(logits, target)
    return loss, {"accuracy": _accuracy((logits > 0) == (target > 0.5))}

  return loss_fn


def _bounds(batch: Batch) -> tuple[jax.Array, jax.Array]:
  """`(b, 3)` low and high corners of each view's occupied queries; the
  input cloud's where a view has none (its labels say nothing)."""
  occupied = batch.labels == 1
  points, mask = batch.cloud.points, batch.cloud.mask
  low = jnp.min(jnp.where(occupied[..., None], batch.queries, jnp.inf), 1)
  high = jnp.max(jnp.where(occupied[..., None], batch.queries, -jnp.inf), 1)
  cloud_low = jnp.min(jnp.where(mask[..., None], points, jnp.inf), 1)
  cloud_high = jnp.max(jnp.where(mask[..., None], points, -jnp.inf), 1)
  some = jnp.any(occupied, axis=1)[:, None]
  return (jnp.where(some, low, cloud_low), jnp.where(some, high, cloud_high))


def boxes(batch: Batch, key: jax.Array | None = None,
          jitter: float = 0.0) -> jax.Array:
  """`(b, 24)` box corners of the views, each number moved by U(-jitter,
  jitter).

  Jittering all 24 numbers on their own (not the 6 bounds) gives the flow a
  density of full dimension: exact boxes lie on a 6-d subset of R^24,
  where a likelihood grows without bound.

  Args:
    batch: views whose labels are the true occupancy.
    key: draws the jitter; None for none.
    jitter: largest shift of each corner coordinate, net-frame units.
  """
  low, high = _bounds(batch)
  corners = vae.box_corners(jnp.stack([low, high], axis=1), xnp=jnp)
  if key is not None and jitter > 0:
    corners = corners + jax.random.uniform(key, corners.shape,
                                           minval=-jitter, maxval=jitter)
  return corners


def _vae_loss(flow: nnx.Module, mode: str) -> LossFn:
  """PSSNet's loss; `flow` is the pretrained box flow, never trained."""
  flow_graph, flow_state = nnx.split(flow)

  def loss_fn(model, batch: Batch, key):
    box_flow = nnx.merge(flow_graph, flow_state)
    box_latent = jax.lax.stop_gradient(box_flow.inverse(boxes(batch))[0])
    out = model.train_forward(batch.cloud, box_latent, key=key)
    logits, target, scale = _reconstruction(out.logits, batch, model, mode)
    loss, terms = losses.vae_loss(logits, target, out.mean, out.logvar,
                                  box_latent, voxels_per_target=scale)
    return loss, terms

  return loss_fn


def _flow_loss(jitter: float) -> LossFn:
  """RealNVP NLL of the views' boxes, jittered as the official training."""

  def loss_fn(model, batch: Batch, key):
    z, log_det = model.inverse(boxes(batch, key, jitter), train=True)
    return losses.flow_nll(z, log_det), {}

  return loss_fn


def make_loss_fn(config, flow: nnx.Module | None = None) -> LossFn:
  """The training objective of `config.model.arch`.

  Args:
    config: the run's config.
    flow: the pretrained box flow, required for "vae".

  Raises:
    ValueError: for an architecture without a training objective, or a
      VAE without its flow.
  """
  arch = config.model.arch
  if arch in CONV_ONET_ARCHS:
    return _conv_onet_loss(int(config.model.num_classes))
  mode = config.train.get("voxel_targets", "nearest")
  if arch == "mc_dropout":
    return _dropout_net_loss(mode)
  if arch == "vae":
    if flow is None:
      raise ValueError("the VAE needs its pretrained box flow")
    return _vae_loss(flow, mode)
  if arch == "realnvp":
    return _flow_loss(float(config.train.box_jitter))
  raise ValueError(f"no training objective for config.model.arch {arch!r}")


def _first_nonfinite(state: TrainState, loss: jax.Array) -> jax.Array:
  """`state.nonfinite_step`, set to this step's number (1-based, as the
  logs count) if its loss is not finite."""
  fresh = (state.nonfinite_step < 0) & ~jnp.isfinite(loss)
  return jnp.where(fresh, state.step + 1, state.nonfinite_step)


def _gradients(graphdef: nnx.GraphDef, loss_fn: LossFn):
  """`(params, model_state, batch, key) -> ((loss, (metrics, model_state)),
  grads)` of one (micro)batch."""

  def objective(params, model_state, batch, key):
    # Fresh variables (copy=True) belong to this trace, so the forward pass
    # may update batch-norm statistics in place; merging the given ones
    # raises flax's TraceContextError inside jax.grad.
    model = nnx.merge(graphdef, params, model_state, copy=True)
    loss, metrics = loss_fn(model, batch, key)
    # Batch-norm statistics the forward pass updated.
    return loss, (metrics, nnx.split(model, nnx.Param, ...)[2])

  return jax.value_and_grad(objective, has_aux=True)


def split_microbatches(batch: Batch, count: int) -> Batch:
  """`(b, ...)` leaves as `(count, b / count, ...)`: microbatch j takes rows
  j, j + count, ..., so that each device's rows feed every microbatch."""
  return jax.tree.map(
    lambda x: jnp.swapaxes(x.reshape((-1, count) + x.shape[1:]), 0, 1),
    batch)


def _accumulated(gradients, count: int):
  """`gradients` averaged over `count` microbatches, one at a time.

  The loss is a mean over equally sized microbatches, so the mean of their
  gradients is the full batch's; only the activations of one microbatch
  are alive at once. Batch-norm statistics see one microbatch at a time.
  """

  def run(params, model_state, batch, key):
    micro = split_microbatches(batch, count)

    def body(carry, xs):
      total, model_state = carry
      index, mb = xs
      (loss, (metrics, model_state)), grads = gradients(
        params, model_state, mb, jax.random.fold_in(key, index))
      total = jax.tree.map(jnp.add, total, (loss, metrics, grads))
      return (total, model_state), None

    first = jax.eval_shape(gradients, params, model_state,
                           jax.tree.map(lambda x: x[0], micro), key)
    (loss, (metrics, _)), grads = first
    zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype),
                         (loss, metrics, grads))
    (total, model_state), _ = jax.lax.scan(
      body, (zeros, model_state), (jnp.arange(count), micro))
    loss, metrics, grads = jax.tree.map(lambda x: x / count, total)
    return (loss, (metrics, model_state)), grads

  return run


def make_train_step(graphdef: nnx.GraphDef, loss_fn: LossFn,
                    tx: optax.GradientTransformation, mesh,
                    microbatches: int = 1, ema_decay: float = 0.0):
  """Builds the jitted, donating training step.

  Args:
    graphdef: the model's graph (from `state.split_model`).
    loss_fn: the objective (`make_loss_fn`).
    tx: the optimizer (`state.make_optimizer`).
    mesh: the data mesh (`parallel.make_mesh`).
    microbatches: split each batch into this many parts, run them one
      after another and average their gradients: the same update in a
      fraction of the memory (batch-norm statistics excepted).
    ema_decay: the decay of the weights' moving average (`ema_update`),
      updated after every step when the state keeps one.

  Returns:
    `train_step(state, batch, key) -> (state, metrics)`: `batch` a `Batch`
    of global arrays with leading axis b, `key` the run's base key;
    metrics a flat dict of scalars, "loss" and "grad_norm" among them.
  """
  gradients = _gradients(graphdef, loss_fn)
  if microbatches > 1:
    gradients = _accumulated(gradients, microbatches)

  def train_step(state: TrainState, batch: Batch, key: jax.Array):
    key = jax.random.fold_in(key, state.step)
    (loss, (metrics, model_state)), grads = gradients(
      state.params, state.model_state, batch, key)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    average = state.ema_params
    if average is not None:
      average = ema_update(average, params, state.step + 1, ema_decay)
    new_state = state.replace(
      step=state.step + 1, params=params, model_state=model_state,
      opt_state=opt_state, nonfinite_step=_first_nonfinite(state, loss),
      ema_params=average)
    return new_state, {"loss": loss, "grad_norm": optax.global_norm(grads),
                       **metrics}

  replicated = parallel.replicated(mesh)
  return jax.jit(train_step, donate_argnums=(0,),
                 in_shardings=(replicated, parallel.batch_sharding(mesh),
                               replicated),
                 out_shardings=(replicated, replicated))


def _counts(predicted: jax.Array, positive: jax.Array,
            valid: jax.Array) -> jax.Array:
  """`(b, 4)` int32 per-view [tp, fp, fn, tn] over valid points."""
  def count(x):
    return jnp.sum(x & valid, axis=-1, dtype=jnp.int32)
  return jnp.stack([count(predicted & positive),
                    count(predicted & ~positive),
                    count(~predicted & positive),
                    count(~predicted & ~positive)], axis=-1)


def _occupancy_counts(num_classes: int, threshold: float,
                      uncertain_threshold: float):
  """Per-view confusion counts of an occupancy model (`make_eval_step`)."""

  def eval_fn(model, batch: Batch):
    logits = model.decode(model.encode(batch.cloud), batch.queries)
    valid = batch.labels >= 0
    if num_classes == 1:
      occupied = jax.nn.sigmoid(logits) >= threshold
      return {"occupied": _counts(occupied, batch.labels == 1, valid)}
    probs = jax.nn.softmax(logits, axis=-1)
    return {"occupied": _counts(probs[..., 1] >= threshold,
                                batch.labels == 1, valid),
            "uncertain": _counts(probs[..., 2] >= uncertain_threshold,
                                 batch.labels == 2, valid)}

  return eval_fn


def _flow_nll(model, batch: Batch):
  """Per-view NLL of the unjittered boxes under the flow."""
  z, log_det = model.inverse(boxes(batch))
  log_prior = -0.5 * jnp.sum(jnp.square(z) + jnp.log(2 * jnp.pi), axis=-1)
  return {"nll": -(log_prior + log_det)}


def make_eval_step(graphdef: nnx.GraphDef, config, mesh):
  """Builds the jitted validation step.

  Occupancy models run deterministically (`key=None`: no dropout, the
  VAE's posterior mean). A point is predicted occupied where p_occupied >=
  `config.eval.threshold`; a trinary model also predicts uncertain where
  p_uncertain >= `config.eval.uncertain_threshold`, each class thresholded
  on its own as in the official evaluation. Ground-truth uncertain points
  are negatives of the occupied class; labels < 0 are padding.

  Args:
    graphdef: the model's graph.
    config: the run's config.
    mesh: the data mesh.

  Returns:
    `eval_step(params, model_state, batch)` giving per-view arrays:
    `{"occupied": (b, 4)[, "uncertain": (b, 4)]}` int32 [tp, fp, fn, tn],
    or `{"nll": (b,)}` for the box flow.
  """
  if config.model.arch == "realnvp":
    eval_fn = _flow_nll
  else:
    eval_fn = _occupancy_counts(config.model.num_classes,
                                config.eval.threshold,
                                config.eval.uncertain_threshold)

  def eval_step(params, model_state, batch: Batch):
    return eval_fn(nnx.merge(graphdef, params, model_state), batch)

  replicated = parallel.replicated(mesh)
  sharded = parallel.batch_sharding(mesh)
  return jax.jit(eval_step, in_shardings=(replicated, replicated, sharded),
                 out_shardings=sharded)
