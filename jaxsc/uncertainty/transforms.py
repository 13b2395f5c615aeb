"""Uncertainty as a transform of the query function, not a new model class.

Each transform takes a model's pure query function and returns another pure
function of the same arguments, ready for `jax.jit` (jit the result; the
transforms do not) and for `meshing.query_in_chunks`:

  * `value_and_grad_norm`: `(params, field, points) -> (logits, |grad|)`,
    the gradient criterion of the binary method;
  * `mean_and_variance`: `(params, cloud, points, key) -> (mean, variance)`
    of the probabilities over `s` stochastic passes (MC dropout, VAE);
  * `value_and_grad`: the exact gradient of the occupancy (logit or
    probability, binary or one trinary class) wrt each point;
  * `class_vs_rest`: a trinary model's class as a binary logit, so the
    occupied or the uncertain class meshes like a binary model.

The math they apply (sigmoid, softmax, class-vs-rest logits, moments of
sampled probabilities) is `measures`'; models and methods use the same.

Points are `(b, m, 3)` and logits `(b, m)` (binary) or `(b, m, k)`.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxsc.types import Lattice
from jaxsc.uncertainty import measures

_OF = ("logit", "prob")


def value_and_grad(logits_fn: Callable, *, of: str = "logit",
                   class_index: int | None = None) -> Callable:
  """The exact gradient of the occupancy wrt each query point.

  One backward pass serves all points: a decoder that treats query points
  independently has `d(sum_j l_j) / dp_i = dl_i / dp_i`. The probability's
  gradient follows from the logit's by the chain rule,
  `grad sigmoid(l) = sigmoid(l) (1 - sigmoid(l)) grad l`, so `of` costs
  nothing. For trinary logits the scalar is class `class_index` against
  the rest (`measures.class_vs_rest_logit`).

  Args:
    logits_fn: `(*args, points) -> logits`, points `(b, m, 3)` last,
      logits `(b, m)` or `(b, m, k)`; each logit may depend on its own point
      only.
    of: `"logit"` or `"prob"`: the quantity whose gradient is measured.
    class_index: None for binary logits `(b, m)`; else the class of
      `(b, m, k)` logits whose class-vs-rest logit is differentiated.

  Returns:
    `(*args, points) -> (logits, grad (b, m, 3))`.
  """
  _check_of(of)

  def wrapped(*args):
    *rest, points = args

    def total(points):
      logits = logits_fn(*rest, points)
      return jnp.sum(_scalar(logits, class_index)), logits

    grad, logits = jax.grad(total, has_aux=True)(points)
    return logits, _chain(_scalar(logits, class_index), grad, of)

  return wrapped


def value_and_grad_norm(logits_fn: Callable, *, of: str = "logit"
                        ) -> Callable:
  """Adds the norm of the occupancy gradient wrt each query point.

  The gradient criterion of the binary method: `value_and_grad` on
  points. `of="logit"` (default) is the official code's choice, `of="prob"`
  the paper's; which separates the uncertain region better is for trained
  models to decide.

  On a `Lattice` the gradient is forward-mode instead: moving every x
  coordinate by the same amount moves each lattice point along x, so the
  tangent of ones on the x axis is every point's `dl/dx` (likewise y, z):
  one linearisation and three tangents.

  Args:
    logits_fn: `(params, field, points) -> logits`, points `(b, m, 3)` (or
      a `Lattice`, if `logits_fn` takes one), logits `(b, m)`; each logit
      may depend on its own point only.
    of: `"logit"` or `"prob"`: the quantity whose gradient is measured.

  Returns:
    `(params, field, points) -> (logits (b, m), grad_norm (b, m))`.
  """
  points_grad = value_and_grad(logits_fn, of=of)  # checks `of`

  def wrapped(params, field, points):
    if isinstance(points, Lattice):
      logits, grad = _lattice_grad(
        lambda lat: logits_fn(params, field, lat), points)
      grad = _chain(logits, grad, of)
      shape = (*logits.shape[:-1], points.num_points)
    else:
      logits, grad = points_grad(params, field, points)
      shape = points.shape[:-1]
    if logits.shape != shape:
      raise ValueError(f"logits_fn must return one logit per point, got "
                       f"logits {logits.shape} for {shape[-1]} points")
    return logits, jnp.linalg.norm(grad, axis=-1)

  return wrapped


def _check_of(of: str) -> None:
  if of not in _OF:
    raise ValueError(f"of must be one of {_OF}, got {of!r}")


def _scalar(logits, class_index: int | None):
  """The per-point occupancy logit: binary as is, trinary class-vs-rest."""
  if class_index is None:
    return logits
  return measures.class_vs_rest_logit(logits, class_index, xnp=jnp)


def _chain(logits, grad, of: str):
  """`grad` `(..., m, 3)` of the logit as that of `of` (chain rule)."""
  if of == "logit":
    return grad
  probs = jax.nn.sigmoid(logits)
  return (probs * (1.0 - probs))[..., None] * grad


def _lattice_grad(fn: Callable, lattice: Lattice):
  """`(fn(lattice), (..., M, 3) gradient)` of a lattice function."""
  logits, tangent = jax.linearize(fn, lattice)
  axes = (lattice.x, lattice.y, lattice.z)
  # Tangent a: ones along axis a, zeros along the other two.
  shifts = [Lattice(*(jnp.full_like(v, float(i == a))
                      for i, v in enumerate(axes))) for a in range(3)]
  return logits, jnp.stack([tangent(t) for t in shifts], axis=-1)


def mean_and_variance(sample_fn: Callable, num_samples: int = 20
                      ) -> Callable:
  """Mean and unbiased variance of the probabilities of stochastic passes.

  Pass `t` uses key `t` of `jax.random.split(key, num_samples)`, so the
  same `key` draws the same `s` networks (dropout masks, VAE latents) for
  every chunk of query points: bind one key per view when chunking.

  Args:
    sample_fn: `(params, cloud, points, key) -> logits`, one stochastic
      pass; points `(b, m, 3)`, logits `(b, m)`.
    num_samples: passes `s >= 2` (20 in the paper).

  Returns:
    `(params, cloud, points, key) -> (mean_probs (b, m), variance (b, m))`.
  """
  if not isinstance(num_samples, int | np.integer) or num_samples < 2:
    raise ValueError(f"num_samples must be an integer >= 2, got "
                     f"{num_samples!r}")

  def wrapped(params, cloud, points, key):
    keys = jax.random.split(key, num_samples)
    logits = jax.vmap(lambda k: sample_fn(params, cloud, points, k))(keys)
    return measures.probability_moments(logits, xnp=jnp)

  return wrapped


def class_vs_rest(logits_fn: Callable, cls: int) -> Callable:
  """A trinary query function as the binary logit of one class.

  Args:
    logits_fn: `(params, field, points) -> logits (b, m, k)`.
    cls: the class to extract (1 occupied, 2 uncertain).

  Returns:
    `(params, field, points) -> (b, m)` logits of `cls` against the rest.
  """
  def wrapped(params, field, points):
    return measures.class_vs_rest_logit(logits_fn(params, field, points),
                                        cls, xnp=jnp)

  return wrapped
