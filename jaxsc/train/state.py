"""What a training step carries from one step to the next, and its optimizer.

The model is split once (`nnx.split(model, nnx.Param, ...)`): the graph
definition stays on the host, the arrays live in `TrainState`, a pytree the
jitted step takes, donates and returns, and orbax saves.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import nnx, struct


@struct.dataclass
class TrainState:
  """The arrays of a run at one step.

  Attributes:
    step: `()` int32, steps taken.
    params: trainable parameters (`nnx.Param`).
    model_state: the model's other variables, e.g. batch-norm statistics;
      empty for ConvONet.
    opt_state: optax state of `params`.
    nonfinite_step: `()` int32, the first step (counted from 1) whose loss
      was not finite, -1 while all were; kept on device so that the host
      reads it only when it logs or saves.
    ema_params: the exponential moving average of `params`
      (`config.train.ema_decay` > 0), or None when the run keeps none.
  """

  step: jax.Array
  params: nnx.State
  model_state: nnx.State
  opt_state: optax.OptState
  nonfinite_step: jax.Array
  ema_params: nnx.State | None = None

  @property
  def eval_params(self) -> nnx.State:
    """The weights a run validates and exports: the average if kept."""
    return self.params if self.ema_params is None else self.ema_params


def learning_rate(train_config) -> float:
  """The AdamW rate: `learning_rate` at `lr_reference_batch` samples, scaled
  linearly with the batch when `scale_lr` (the official code's rule)."""
  rate = float(train_config.learning_rate)
  if train_config.scale_lr:
    rate *= train_config.batch_size / train_config.lr_reference_batch
  return rate


def schedule(train_config) -> float | optax.Schedule:
  """The rate over steps: constant (the paper's), or warm-up and cosine.

  Args:
    train_config: `config.train` (schedule, warmup_steps, num_steps and the
      `learning_rate` fields).

  Returns:
    A float, or an optax schedule of the step.
  """
  peak = learning_rate(train_config)
  if train_config.schedule == "constant":
    return peak
  return optax.warmup_cosine_decay_schedule(
    init_value=0.0, peak_value=peak,
    warmup_steps=int(train_config.warmup_steps),
    decay_steps=max(int(train_config.num_steps),
                    int(train_config.warmup_steps) + 1),
    end_value=0.02 * peak)


def decay_mask(params: nnx.State) -> nnx.State:
  """True for weights of >= 2 dimensions: biases and norms get no decay."""
  return jax.tree.map(lambda p: p.ndim >= 2, params)


def make_optimizer(train_config) -> optax.GradientTransformation:
  """AdamW with decoupled weight decay on >= 2-D weights only.

  Args:
    train_config: `config.train` (learning_rate, lr_reference_batch,
      scale_lr, batch_size, weight_decay, b1, b2, eps).

  Returns:
    The optax transformation; no clipping, as the paper's, and the rate of
    `schedule`.
  """
  return optax.adamw(schedule(train_config), b1=train_config.b1,
                     b2=train_config.b2, eps=train_config.eps,
                     weight_decay=train_config.weight_decay, mask=decay_mask)


def split_model(model: nnx.Module
                ) -> tuple[nnx.GraphDef, nnx.State, nnx.State]:
  """`(graphdef, params, other variables)` of a model."""
  return nnx.split(model, nnx.Param, ...)


def create_train_state(params: nnx.State, model_state: nnx.State,
                       tx: optax.GradientTransformation, *,
                       ema: bool = False) -> TrainState:
  """The state at step 0; with `ema`, an average that starts at `params`."""
  # A copy, not the same arrays: the step donates the whole state, and a
  # buffer donated twice is an error.
  average = jax.tree.map(jnp.copy, params) if ema else None
  return TrainState(step=jnp.zeros((), jnp.int32), params=params,
                    model_state=model_state, opt_state=tx.init(params),
                    nonfinite_step=jnp.full((), -1, jnp.int32),
                    ema_params=average)


def ema_update(average: nnx.State, params: nnx.State, step: jax.Array,
               decay: float) -> nnx.State:
  """One step of the weights' exponential moving average.

  The decay is `min(decay, (1 + step) / (10 + step))`: early on the average
  follows the weights closely, so that it is not dominated by the
  initialisation for the first ~1 / (1 - decay) steps (the num_updates rule
  of TensorFlow's ExponentialMovingAverage).

  Args:
    average: the average so far, a tree like `params`.
    params: the weights after this step's update.
    step: `()` int32, steps taken including this one.
    decay: `config.train.ema_decay`, in (0, 1).

  Returns:
    The new average.
  """
  t = step.astype(jnp.float32)
  rate = jnp.minimum(decay, (1.0 + t) / (10.0 + t))
  return optax.incremental_update(params, average, step_size=1.0 - rate)


def num_params(params: nnx.State) -> int:
  """Number of scalars in a parameter tree."""
  return sum(int(x.size) for x in jax.tree.leaves(params))
