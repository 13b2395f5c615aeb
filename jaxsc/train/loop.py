"""`train_and_evaluate(config, workdir)`: one training run, thin host code.

The run builds the model from `config.model` through the one factory, steps
a jitted, donated update over a data mesh, logs every
`config.train.log_every` steps, validates every `config.eval.every` steps
and checkpoints every `config.train.checkpoint_every` steps. Validation
keeps the checkpoint of the best occupied F1 at tau = 0.5, as the official
code selects models (the box flow: the lowest validation NLL). With
`config.train.ema_decay` > 0 the state also keeps an exponential moving
average of the weights, and the average is what is validated and exported.
A workdir with a checkpoint is resumed: parameters, optimizer, step,
data-iterator state and the best score so far, so a stopped and resumed run
ends where an uninterrupted one does.

Files: `workdir/config.json`, `checkpoints/`, `best/`, `metrics.jsonl`,
`tensorboard/`, and the exported parameters (`jaxsc.models.params_io`)
`model_best.npz` (best validation score, or the last state if the run never
validated) and `model_last.npz`.
"""

from __future__ import annotations

import dataclasses
import os
import time

import jax
import ml_collections
import numpy as np
from absl import logging
from flax import nnx
from jax.experimental import multihost_utils

from jaxsc.evaluation import metrics
from jaxsc.models import factory, kernels, params_io
from jaxsc.train import checkpoint, inputs, parallel, state, step
from jaxsc.train import config as config_lib
from jaxsc.train.logs import MetricLogs

BEST_EXPORT = "model_best.npz"
LAST_EXPORT = "model_last.npz"


class NonFiniteLossError(RuntimeError):
  """The loss became NaN or infinite; the run stopped without saving it."""


@dataclasses.dataclass
class Progress:
  """Loop state beyond the arrays, saved as JSON with every checkpoint.

  Attributes:
    data: the training iterator's state.
    best_score: best validation selection score so far (higher is better).
    best_step: its step (-1: none yet).
    evals_since_best: validations since then, for early stopping.
  """

  data: dict
  best_score: float = -float("inf")
  best_step: int = -1
  evals_since_best: int = 0


def selection_score(config, scores: dict[str, float]) -> float:
  """The score that picks the best checkpoint: occupied F1, or -NLL."""
  if config.model.arch == "realnvp":
    return -scores["nll"]
  return scores["f1_occupied"]


def _check_mesh(config, mesh) -> None:
  """Batch sizes must split evenly over the devices (and microbatches)."""
  parallel.local_batch_size(config.train.batch_size, mesh)
  devices = mesh.devices.size
  per_device = config.train.batch_size // devices
  if per_device % config.train.microbatches:
    raise config_lib.ConfigError(
      f"the {per_device} examples per device of config.train.batch_size "
      f"must split into config.train.microbatches "
      f"{config.train.microbatches} equal parts")
  if config.eval.every and config.eval.batch_size % devices:
    raise config_lib.ConfigError(
      f"config.eval.batch_size {config.eval.batch_size} must be divisible "
      f"by the {devices} devices")


def _build(config, mesh):
  """The model's graph, the abstract TrainState (shapes and shardings, for
  restoring) and the optimizer; nothing is initialised yet."""
  model = factory.abstract_model(config.model)
  # The backend's convolutions (on CPU the layers as built) are static, so
  # they live in the graph the steps are traced from; training keeps
  # float32 decoder products (the bf16 ones are an inference choice).
  kernels.apply(model, kernels.Kernels(conv=kernels.for_backend().conv))
  graphdef, params, model_state = state.split_model(model)
  tx = state.make_optimizer(config.train)
  abstract = jax.eval_shape(
    lambda p, r: state.create_train_state(p, r, tx, ema=_keeps_ema(config)),
    params, model_state)
  sharding = parallel.replicated(mesh)
  abstract = jax.tree.map(
    lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding),
    abstract)
  return graphdef, abstract, tx


def _initial_state(config, tx, mesh) -> state.TrainState:
  """A fresh TrainState from `config.seed`, replicated over the mesh."""
  # Initialisation runs each of its many small ops once, so compiling them
  # without optimisation is faster (several times, on CPU) and gives the
  # same values.
  was_disabled = jax.config.read("jax_disable_most_optimizations")
  jax.config.update("jax_disable_most_optimizations", True)
  try:
    model = factory.make_model(config.model, rngs=nnx.Rngs(config.seed))
    if config.train.init_from:
      _load_trained(config, model)
    _, params, model_state = state.split_model(model)
    init = state.create_train_state(params, model_state, tx,
                                    ema=_keeps_ema(config))
  finally:
    jax.config.update("jax_disable_most_optimizations", was_disabled)
  return parallel.replicate(init, mesh)


def _load_trained(config, model: nnx.Module) -> None:
  """Gives a freshly built `model` the trained parameters (and batch
  statistics) of `config.train.init_from`, after checking that the file's
  model is the one `config.model` describes. With
  `config.train.init_new_head`, the decoder's output layer keeps its fresh
  values and `num_classes` may differ."""
  path = config_lib.init_model_path(config)
  try:
    trained, trained_config = params_io.load_model(path)
  except ValueError as err:
    raise config_lib.ConfigError(f"config.train.init_from: {err}") from None
  new_head = config.train.init_new_head
  run_config = checkpoint.config_dict(config.model)
  # Layer sizes may be spelt in part (defaults left out); the arrays'
  # shapes compare them below. A new head may have another class count.
  free = {"sizes"} | ({"num_classes"} if new_head else set())
  differing = [
    f"--config.model.{key}={trained_config.get(key)} (the run has "
    f"{run_config.get(key)!r})"
    for key in sorted(set(run_config) | set(trained_config))
    if key not in free and run_config.get(key) != trained_config.get(key)]
  if differing:
    raise config_lib.ConfigError(
      f"config.train.init_from {path}: the file holds another model; to "
      f"fine-tune it pass {', '.join(differing)}")
  kinds = (nnx.Param, nnx.BatchStat)
  fresh = _shapes(nnx.state(model, *kinds))
  loaded = _shapes(nnx.state(trained, *kinds))
  if new_head:
    if not any(k.startswith(_HEAD) for k in fresh):
      raise config_lib.ConfigError(
        f"config.train.init_new_head: a {config.model.arch} model has no "
        f"output layer {_HEAD.rstrip('/')} to leave fresh")
    fresh = {k: v for k, v in fresh.items() if not k.startswith(_HEAD)}
    loaded = {k: v for k, v in loaded.items() if not k.startswith(_HEAD)}
  if fresh != loaded:
    name = next(k for k in sorted(set(fresh) | set(loaded))
                if fresh.get(k) != loaded.get(k))
    raise config_lib.ConfigError(
      f"config.train.init_from {path}: its {name} is "
      f"{loaded.get(name, 'absent')}, config.model's is "
      f"{fresh.get(name, 'absent')}; the file's model config is "
      f"{trained_config}")
  if new_head:
    # The trained model takes this model's fresh output layer, so that the
    # one update below copies it back unchanged.
    trained.decoder.fc_out = model.decoder.fc_out
  nnx.update(model, *nnx.state(trained, *kinds))
  logging.warning("initialised from the trained model %s%s", path,
                  " (output layer fresh)" if new_head else "")


# The decoder's last layer, the one whose width is the class count.
_HEAD = "decoder/fc_out/"


def _shapes(states) -> dict[str, tuple]:
  """`{"decoder/fc_out/kernel": shape}` of every array of some states."""
  shapes = {}
  for one in states:
    for path, leaf in jax.tree_util.tree_flatten_with_path(
        nnx.to_pure_dict(one))[0]:
      name = "/".join(str(getattr(k, "key", getattr(k, "idx", k)))
                      for k in path)
      shapes[name] = tuple(np.shape(leaf))
  return shapes


def _keeps_ema(config) -> bool:
  return config.train.ema_decay > 0


def load_flow(config) -> nnx.Module | None:
  """The VAE's pretrained box flow, from `config.train.flow_params`."""
  if config.model.arch != "vae":
    return None
  flow, flow_config = params_io.load_model(config.train.flow_params)
  if flow_config.get("arch") != "realnvp":
    raise config_lib.ConfigError(
      f"config.train.flow_params {config.train.flow_params!r} holds a "
      f"{flow_config.get('arch')!r} model, not the realnvp box flow")
  return flow


def _restore_or_init(ckpts, abstract, config, tx, mesh, iterator):
  """Resume order: (1) the workdir's newest checkpoint, refused if corrupt
  or from another config; (2) a fresh state from `config.seed` (with
  `config.train.init_from`'s trained weights)."""
  if ckpts.latest_step() is not None:
    restored, saved = ckpts.restore(abstract, config)
    progress = Progress(**saved)
    iterator.set_state(progress.data)
    logging.warning("resumed from step %d in %s", int(restored.step),
                    ckpts.workdir)
    return restored, progress
  return (_initial_state(config, tx, mesh),
          Progress(data=iterator.get_state()))


def _mean_scores(name: str, counts: np.ndarray) -> dict[str, float]:
  """Per-view IoU/precision/recall/F1 of `(v, 4)` counts, averaged over the
  views where defined (`metrics.scores`: NaN on 0/0)."""
  per_view = metrics.scores(metrics.Confusion(*counts.T))
  rows = [{f"{k}_{name}": v[i] for k, v in per_view.items()}
          for i in range(len(counts))]
  return metrics.mean_metrics(rows)


def evaluate(eval_step, train_state, batches, mesh) -> dict[str, float]:
  """Validation scores over `batches` (padding views dropped).

  Returns:
    `{"iou_occupied", "precision_occupied", "recall_occupied",
    "f1_occupied"}` and the same for "uncertain" if trinary, or `{"nll"}`
    for the box flow.
  """
  parts: dict[str, list[np.ndarray]] = {}
  for batch in batches:
    out = eval_step(train_state.eval_params, train_state.model_state,
                    parallel.shard_batch(inputs.process_slice(batch), mesh))
    real = np.any(batch.labels >= 0, axis=-1)
    # Every host gets every view's result, also from the others' devices.
    for name, value in multihost_utils.process_allgather(out,
                                                         tiled=True).items():
      parts.setdefault(name, []).append(np.asarray(value)[real])
  scores = {}
  for name, values in parts.items():
    values = np.concatenate(values)
    if name == "nll":
      scores["nll"] = float(np.mean(values))
    else:
      scores.update(_mean_scores(name, values))
  return scores


def _check_finite(train_state, ckpts, logs) -> None:
  """Raises if any loss so far was not finite (the state is then unsaved)."""
  bad = int(jax.device_get(train_state.nonfinite_step))
  if bad >= 0:
    last = ckpts.latest_step()
    where = (f"the last good checkpoint is step {last} in "
             f"{ckpts.workdir}" if last is not None else "no checkpoint yet")
    logs.message(f"non-finite loss at step {bad}; stopping")
    raise NonFiniteLossError(f"the training loss became non-finite at step "
                             f"{bad}; {where}")


def _export(path: str, config, graphdef, train_state) -> None:
  """Writes the model's variables in the stable npz format (process 0)."""
  if jax.process_index() != 0:
    return
  host = jax.device_get((train_state.eval_params, train_state.model_state))
  model = nnx.merge(graphdef, *host)
  params_io.save_params(path, config.model, nnx.state(model))


def _patience_spent(config, progress: Progress) -> bool:
  """Early stopping: that many validations without a better score."""
  patience = config.eval.early_stopping_patience
  return patience > 0 and progress.evals_since_best >= patience


def _is_due(step_count: int, every: int, last: int) -> bool:
  return every > 0 and (step_count % every == 0 or step_count == last)


@dataclasses.dataclass
class _Run:
  """The pieces of one run the loop body needs."""

  config: ml_collections.ConfigDict
  workdir: str
  mesh: jax.sharding.Mesh
  graphdef: nnx.GraphDef
  ckpts: checkpoint.Checkpoints
  logs: MetricLogs

  def __post_init__(self):
    self.eval_step = step.make_eval_step(self.graphdef, self.config,
                                         self.mesh)
    self.eval_batches = (inputs.eval_batches(self.config)
                         if self.config.eval.every else [])

  def validate(self, train_state, progress: Progress, step_count: int
               ) -> bool:
    """Scores the state, keeps it if best; True to stop early."""
    scores = evaluate(self.eval_step, train_state, self.eval_batches,
                      self.mesh)
    self.logs.write(step_count, "val", scores)
    self.logs.message(f"step {step_count}: validation " + ", ".join(
      f"{k} {v:.4f}" for k, v in scores.items()))
    score = selection_score(self.config, scores)
    if score > progress.best_score:
      progress.best_score, progress.best_step = score, step_count
      progress.evals_since_best = 0
      self.ckpts.save_best(step_count, train_state,
                           dataclasses.asdict(progress), self.config, score)
      _export(os.path.join(self.workdir, BEST_EXPORT), self.config,
              self.graphdef, train_state)
      return False
    progress.evals_since_best += 1
    return _patience_spent(self.config, progress)


def train_and_evaluate(config: ml_collections.ConfigDict,
                       workdir: str) -> state.TrainState:
  """Trains the model `config` describes, resuming from `workdir`.

  Args:
    config: a config of `jaxsc.configs` (validated here).
    workdir: the run's directory; created if absent.

  Returns:
    The final `TrainState` (replicated over the mesh).

  Raises:
    ConfigError: a config no run can use, before anything is built.
    CheckpointError: the workdir's checkpoint is corrupt or incompatible.
    NonFiniteLossError: the loss stopped being finite; nothing after the
      last good checkpoint is saved.
  """
  config_lib.validate(config)
  mesh = parallel.make_mesh(config.num_devices)
  _check_mesh(config, mesh)
  flow = load_flow(config)
  graphdef, abstract, tx = _build(config, mesh)
  ckpts = checkpoint.Checkpoints(workdir, keep=config.train.keep_checkpoints)
  try:
    iterator = inputs.train_iterator(config)
    train_state, progress = _restore_or_init(ckpts, abstract, config, tx,
                                             mesh, iterator)
    checkpoint.write_config(workdir, config)
    logs = MetricLogs(workdir, start_step=int(train_state.step),
                      total_steps=config.train.num_steps,
                      enabled=jax.process_index() == 0)
    try:
      run = _Run(config, workdir, mesh, graphdef, ckpts, logs)
      loss_fn = step.make_loss_fn(config, flow)
      train_step = step.make_train_step(graphdef, loss_fn, tx, mesh,
                                        config.train.microbatches,
                                        config.train.ema_decay)
      return _loop(run, train_step, iterator, train_state, progress)
    finally:
      logs.close()
  finally:
    ckpts.close()


def _log_train(run: _Run, train_state, metrics_, step_count: int) -> None:
  _check_finite(train_state, run.ckpts, run.logs)
  values = jax.device_get(metrics_)
  run.logs.write(step_count, "train", values)
  run.logs.report(step_count, values)


def _loop(run: _Run, train_step, iterator, train_state, progress):
  """Steps from the state's step to `config.train.num_steps`."""
  config, mesh, logs = run.config, run.mesh, run.logs
  start, total = int(jax.device_get(train_state.step)), config.train.num_steps
  key = parallel.replicate(jax.random.key(config.seed), mesh)
  t = config.train
  if _patience_spent(config, progress):
    # The run stopped early before; resuming it trains no further.
    total = start
  for step_count in range(start + 1, total + 1):
    batch = parallel.shard_batch(next(iterator), mesh)
    t0 = time.perf_counter()
    train_state, metrics_ = train_step(train_state, batch, key)
    if step_count == start + 1:
      jax.block_until_ready(metrics_)
      logs.message(f"step {step_count} (with compilation) took "
                   f"{time.perf_counter() - t0:.1f} s")
    if _is_due(step_count, t.log_every, total) or step_count == start + 1:
      _log_train(run, train_state, metrics_, step_count)
    stop = False
    if _is_due(step_count, config.eval.every, total):
      _check_finite(train_state, run.ckpts, logs)
      progress.data = iterator.get_state()
      stop = run.validate(train_state, progress, step_count)
    if _is_due(step_count, t.checkpoint_every, total) or stop:
      _check_finite(train_state, run.ckpts, logs)
      progress.data = iterator.get_state()
      run.ckpts.save(step_count, train_state, dataclasses.asdict(progress),
                     config)
    if stop:
      logs.message(f"early stop at step {step_count}: no better score in "
                   f"{progress.evals_since_best} validations")
      break
  _finish(run, train_state, progress)
  return train_state


def _finish(run: _Run, train_state, progress: Progress) -> None:
  """Exports the last parameters (and the best, if never validated)."""
  workdir = run.workdir
  _export(os.path.join(workdir, LAST_EXPORT), run.config, run.graphdef,
          train_state)
  if progress.best_step < 0:
    _export(os.path.join(workdir, BEST_EXPORT), run.config, run.graphdef,
            train_state)
  run.logs.message(f"done at step {int(jax.device_get(train_state.step))}; "
                   f"best validation score {progress.best_score:.4f} at "
                   f"step {progress.best_step}")
