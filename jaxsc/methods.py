"""The four completion methods as scalar fields for grid evaluation.

Each method turns a model's pure queries into two scalar fields of query
points, batched `(b, c, 3) -> (b, c)` (or a `Lattice` of `c` points in place
of the points) and jitted, whose superlevel sets are the predicted regions:

  * `occupied`: the occupancy logit (trinary: occupied-vs-rest), region
    `>= logit(tau)`;
  * `uncertain`: `uncertainty.rules.masked_field` of the method's rule,
    region `>= logit(tau_u)`, disjoint from the occupied region.

| method   | model            | uncertain where (`uncertainty/rules.py`)    |
| -------- | ---------------- | ------------------------------------------- |
| trinary  | 3-class ConvONet | p_uncertain >= tau_u                        |
| gradient | binary ConvONet  | low logit band and |grad| <= mean |grad|    |
| dropout  | mc_dropout       | low mean band and variance >= mean variance |
| vae      | vae (PSSNet)     | as dropout, over posterior samples          |

"Mean" statistics (gradient norm, variance) are per view, over a dense
grid of `reference_resolution^3` voxel centres: the official code means over
its 128^3 grid, a finer sample of the same uniform cube. Dropout and VAE
draw their `s` networks once per view (`prepare`), so every chunk of query
points sees the same samples.

At labelled query points (metrics, threshold sweeps) the same rules run in
numpy on the fields' raw `outputs`: `point_regions` applies a method's rule
at any thresholds, and `occupied_probability` gives the score the occupancy
threshold compares with, so one pass of the network serves every pair.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxsc.models.occupancy import OccupancyFunctions
from jaxsc.types import PointCloud
from jaxsc.uncertainty import measures, rules, transforms

METHODS = ("trinary", "gradient", "dropout", "vae")
# The model each method needs: the committed default model's name.
DEFAULT_MODELS = {"trinary": "trinary", "gradient": "binary",
                  "dropout": "dropout", "vae": "vae"}
# (tau, tau_u) when a model file stores none (method brief section 5).
DEFAULT_THRESHOLDS = {"trinary": (0.5, 0.2), "gradient": (0.5, 0.05),
                      "dropout": (0.5, 0.1), "vae": (0.5, 0.1)}
# The official code drops small components of these uncertain meshes only.
FILTERED_METHODS = ("gradient", "dropout", "vae")


def compatible(method: str, arch: str, num_classes: int) -> str | None:
  """Why a model cannot run a method, or None if it can.

  Args:
    method: one of `METHODS`.
    arch: the model config's arch.
    num_classes: 1 or 3.

  Returns:
    A one-line reason, or None.
  """
  if method not in METHODS:
    return f"unknown method {method!r}; choose one of {METHODS}"
  conv_onet = arch.startswith("conv_onet")
  ok = {"trinary": conv_onet and num_classes == 3,
        "gradient": conv_onet and num_classes == 1,
        "dropout": arch == "mc_dropout", "vae": arch == "vae"}[method]
  if ok:
    return None
  needs = {"trinary": "a 3-class ConvONet", "gradient": "a binary ConvONet",
           "dropout": "an mc_dropout model", "vae": "a vae model"}[method]
  return (f"method {method!r} needs {needs}, but the model is {arch!r} with "
          f"{num_classes} class(es)")


def default_method(arch: str, num_classes: int) -> str:
  """The method a model runs unless told otherwise."""
  if arch == "mc_dropout":
    return "dropout"
  if arch == "vae":
    return "vae"
  return "trinary" if num_classes == 3 else "gradient"


def check_thresholds(method: str, tau: float, tau_u: float) -> None:
  """Raises ValueError unless the thresholds suit the method's rule."""
  for name, value in (("threshold", tau), ("uncertain_threshold", tau_u)):
    if not 0.0 < value < 1.0:
      raise ValueError(f"{name} must be a probability in (0, 1), got {value}")
  if method != "trinary" and not tau_u < tau:
    raise ValueError(f"uncertain_threshold ({tau_u}) must be below threshold "
                     f"({tau}) for method {method!r}")
  if method in ("dropout", "vae") and not tau_u < 0.5:
    raise ValueError(f"uncertain_threshold must be below 0.5 for method "
                     f"{method!r}, got {tau_u}")


@dataclasses.dataclass(frozen=True)
class RegionFields:
  """Jitted fields of one method at one pair of thresholds.

  Attributes:
    prepare: `(params, cloud, key) -> state`: the feature field (or the
      `s` sampled fields) the other functions read.
    occupied: `(params, state, points) -> (b, c)`, level `occupied_level`.
    uncertain: `(params, state, points, reference) -> (b, c)`, level
      `uncertain_level`; `reference` is `(b, 1)` (ignored by trinary).
    statistic: `(params, state, points) -> (b, c)` whose per-view mean is
      `reference`, or None when the rule needs none.
    occupied_level: `logit(tau)`.
    uncertain_level: `logit(tau_u)`.
    outputs: `(params, state, points) ->` the model outputs the rule reads
      (`point_regions`): trinary logits `(b, c, 3)`; gradient
      `(logits, grad_norm)`; dropout and VAE `(mean_probs, variance)`,
      each `(b, c)`.
    both: `(params, state, points, reference) -> (occupied, uncertain)`,
      the two fields from one call of `outputs`, for dense grids where both
      are wanted at every point.
  """

  prepare: Callable
  occupied: Callable
  uncertain: Callable
  statistic: Callable | None
  occupied_level: float
  uncertain_level: float
  outputs: Callable
  both: Callable


def region_fields(functions: OccupancyFunctions, method: str, tau: float,
                  tau_u: float, *, num_samples: int = 20,
                  gradient_of: str = "logit") -> RegionFields:
  """Builds the jitted fields of a method (module docstring).

  Args:
    functions: the model's pure queries.
    method: one of `METHODS`.
    tau: occupancy threshold.
    tau_u: uncertainty threshold.
    num_samples: stochastic passes of dropout and VAE (paper: 20).
    gradient_of: "logit" (official code) or "prob" (paper), gradient rule.

  Returns:
    The `RegionFields`.
  """
  check_thresholds(method, tau, tau_u)
  if method not in METHODS:
    raise ValueError(f"unknown method {method!r}; choose one of {METHODS}")
  levels = (float(measures.logit(tau)), float(measures.logit(tau_u)))
  prepare, occupied, statistic, outputs, jitted_outputs = _shared(
    functions, method, num_samples, gradient_of)
  rule = {"trinary": _trinary_uncertain, "gradient": _gradient_uncertain,
          "dropout": _variance_uncertain, "vae": _variance_uncertain}[method]
  uncertain_of = rule(tau, tau_u, levels[1])
  occupied_of = _OCCUPIED_OF[method]

  def uncertain(params, state, points, reference):
    return uncertain_of(outputs(params, state, points), reference)

  def both(params, state, points, reference):
    # One pass of the network for both fields (the gradient or the s
    # sampled passes are not computed twice).
    out = outputs(params, state, points)
    return occupied_of(out), uncertain_of(out, reference)

  return RegionFields(prepare=prepare, occupied=occupied,
                      uncertain=jax.jit(uncertain), statistic=statistic,
                      occupied_level=levels[0], uncertain_level=levels[1],
                      outputs=jitted_outputs, both=jax.jit(both))


def point_regions(method: str, outputs, tau: float, tau_u: float,
                  reference=None) -> rules.Regions:
  """A method's regions from its `RegionFields.outputs`, in numpy.

  The same rule as the `uncertain` field, at any thresholds, without
  another pass of the network (threshold sweeps call it many times).

  Args:
    method: one of `METHODS`.
    outputs: the fields' `outputs` at `(b, m)` points (numpy arrays).
    tau: occupancy threshold.
    tau_u: uncertainty threshold.
    reference: `(b, 1)` per-view mean of the rule's statistic (gradient
      norm, variance); ignored by trinary; None means over the `m` points.

  Returns:
    `rules.Regions` of `(b, m)` boolean masks.
  """
  check_thresholds(method, tau, tau_u)
  if method == "trinary":
    return rules.trinary_rule(np.asarray(outputs), tau=tau, tau_u=tau_u)
  first, second = (np.asarray(x) for x in outputs)
  rule = rules.gradient_rule if method == "gradient" else rules.variance_rule
  return rule(first, second, tau=tau, tau_u=tau_u, axis=-1,
              reference=reference)


def occupied_probability(method: str, outputs) -> np.ndarray:
  """`(b, m)` the probability the occupancy threshold `tau` compares with.

  Args:
    method: one of `METHODS`.
    outputs: the fields' `outputs` (numpy arrays).

  Returns:
    Trinary `p(occupied)`, gradient `sigmoid(logit)`, dropout and VAE the
    mean probability over the passes; float64.
  """
  if method == "trinary":
    logits = np.asarray(outputs, np.float64)
    probs = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return probs[..., 1] / probs.sum(axis=-1)
  first = np.asarray(outputs[0], np.float64)
  if method != "gradient":
    return first
  # exp(-log(1 + exp(-l))): the sigmoid without overflow at large |l|.
  return np.exp(-np.logaddexp(0.0, -first))


@functools.lru_cache(maxsize=32)
def _shared(functions: OccupancyFunctions, method: str, num_samples: int,
            gradient_of: str):
  """The jitted parts that do not depend on the thresholds, built once.

  Returns:
    `(prepare, occupied, statistic, outputs, jitted outputs)`, `outputs`
    the unjitted `(params, state, points) ->` model outputs the uncertain
    rule reads.
  """
  if method == "trinary":
    prepare, outputs = _deterministic(functions), functions.logits

    def occupied(params, field, points):
      return _occupied_trinary(functions.logits(params, field, points))

    statistic = None
  elif method == "gradient":
    prepare = _deterministic(functions)
    outputs = transforms.value_and_grad_norm(functions.logits, of=gradient_of)
    occupied = functions.logits

    def statistic(params, field, points):
      return outputs(params, field, points)[1]
  else:
    prepare, outputs = _sampled(functions, num_samples)

    def occupied(params, fields, points):
      return _occupied_sampled(outputs(params, fields, points))

    def statistic(params, fields, points):
      return outputs(params, fields, points)[1]
  return (jax.jit(prepare), jax.jit(occupied),
          None if statistic is None else jax.jit(statistic), outputs,
          jax.jit(outputs))


def _deterministic(functions: OccupancyFunctions):
  def prepare(params, cloud: PointCloud, key):
    del key
    return functions.encode(params, cloud)

  return prepare


def _trinary_uncertain(tau, tau_u, level):
  def uncertain(logits, reference):
    del reference
    regions = rules.trinary_rule(logits, tau=tau, tau_u=tau_u, xnp=jnp)
    values = transforms.class_vs_rest_logit(logits, 2, xnp=jnp)
    return rules.masked_field(values, regions.uncertain, level, xnp=jnp)

  return uncertain


def _gradient_uncertain(tau, tau_u, level):
  def uncertain(outputs, reference):
    logits, norm = outputs
    regions = rules.gradient_rule(logits, norm, tau=tau, tau_u=tau_u,
                                  reference=reference, xnp=jnp)
    return rules.masked_field(logits, regions.uncertain, level, xnp=jnp)

  return uncertain


def _sampled(functions, num_samples):
  """Draws `s` feature fields once; their probabilities' mean and variance."""
  if num_samples < 2:
    raise ValueError(f"num_samples must be >= 2, got {num_samples}")

  def prepare(params, cloud, key):
    keys = jax.random.split(key, num_samples)
    return jax.vmap(lambda k: functions.encode(params, cloud, k))(keys)

  def moments(params, fields, points):
    logits = jax.vmap(lambda f: functions.logits(params, f, points))(fields)
    probs = jax.nn.sigmoid(logits)
    return (measures.sample_mean(probs, xnp=jnp),
            measures.sample_variance(probs, xnp=jnp))

  return prepare, moments


def _variance_uncertain(tau, tau_u, level):
  def uncertain(moments, reference):
    mean, variance = moments
    regions = rules.variance_rule(mean, variance, tau=tau, tau_u=tau_u,
                                  reference=reference, xnp=jnp)
    return rules.masked_field(measures.logit(mean, xnp=jnp),
                              regions.uncertain, level, xnp=jnp)

  return uncertain


def _occupied_trinary(logits):
  return transforms.class_vs_rest_logit(logits, 1, xnp=jnp)


def _occupied_gradient(logits_and_norm):
  return logits_and_norm[0]


def _occupied_sampled(moments):
  return measures.logit(moments[0], xnp=jnp)


# The occupied field from a method's `outputs`.
_OCCUPIED_OF = {"trinary": _occupied_trinary, "gradient": _occupied_gradient,
                "dropout": _occupied_sampled, "vae": _occupied_sampled}
