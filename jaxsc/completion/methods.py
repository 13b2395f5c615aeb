"""The four completion methods: one frozen description each, one registry.

A `Method` says everything that differs between methods: the model it
needs, its default thresholds and sweep range, whether its thresholds are
ordered, whether its uncertain mesh is filtered, and how its fields and
host-side regions are computed from the model's pure queries. Nothing
else in jaxsc matches method names: `get(name)` and `METHODS` are the
registry, and adding a method is one `Method(...)` entry here.

Each method turns a model's queries into two scalar fields of query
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
numpy on the fields' raw `outputs`: `Method.regions` applies the rule at
any thresholds, and `Method.point_inputs` / `Method.scores` give the two
arrays a sweep stores and the probability the occupancy threshold compares
with, so one pass of the network serves every pair.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from jaxsc.types import PointCloud
from jaxsc.uncertainty import measures, rules, transforms

if TYPE_CHECKING:
  from jaxsc.models.occupancy import OccupancyFunctions

GRADIENT_OF = ("logit", "prob")
# tau grid of every sweep.
TAUS = tuple(float(t) for t in np.round(np.arange(0.05, 0.951, 0.05), 2))
# tau_u grid of the variance rule, whose band [tau_u, sigmoid(logit(tau_u)
# / 2)] exists only for tau_u < 0.5.
_VARIANCE_TAUS_U = (0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.4)


@dataclasses.dataclass(frozen=True)
class _Parts:
  """The threshold-free jitted parts of a method's fields."""

  prepare: Callable       # (params, cloud, key) -> state
  occupied: Callable      # (params, state, points) -> (b, c)
  statistic: Callable | None
  outputs: Callable       # (params, state, points) -> rule inputs
  occupied_of: Callable   # outputs -> (b, c) occupied field
  batch_axis: int = 0     # the views' axis of every leaf of the state
  # The occupied field alone costs a whole `outputs` pass, so evaluating
  # both fields wherever either is wanted costs no more.
  one_pass: bool = True


@dataclasses.dataclass(frozen=True)
class Method:
  """Everything that makes one completion method (module docstring).

  Attributes:
    name: the method's name (`--method`).
    model: the committed default model it runs with.
    needs: the model it needs, in words (for errors).
    accepts: `(arch, num_classes) -> bool`: can a model run it.
    thresholds: `(tau, tau_u)` when a model file stores none (method
      brief section 5).
    taus_u: the tau_u grid of its threshold sweep.
    ordered: the rule needs `tau_u < tau`.
    max_tau_u: `tau_u` must lie below it, or None.
    filter_uncertain: drop small uncertain components (official code).
    pad_score: a first rule input below every threshold, for padded points.
    variants: the `gradient_of` values a sweep tries (`(None,)`: none).
    parts: `(functions, num_samples, gradient_of) -> _Parts`.
    uncertain_of: `(tau, tau_u, level) -> (outputs, reference) -> field`.
    regions: `(outputs, tau, tau_u, reference) -> rules.Regions`, numpy.
    point_inputs: `outputs -> (first, second)` numpy arrays a sweep stores.
    scores: `(first, second) -> p(occupied)`, float64.
    uncertain_mask: `(first, second, tau, tau_u, reference) -> mask`.
    uncertain_meaning: what the uncertain field's sigmoid is inside the
      uncertain region (`result.json`, `labels.npz`).
  """

  name: str
  model: str
  needs: str
  accepts: Callable[[str, int], bool]
  thresholds: tuple[float, float]
  taus_u: tuple[float, ...]
  ordered: bool
  max_tau_u: float | None
  filter_uncertain: bool
  pad_score: float
  variants: tuple[str | None, ...]
  parts: Callable
  uncertain_of: Callable
  regions: Callable
  point_inputs: Callable
  scores: Callable
  uncertain_mask: Callable
  uncertain_meaning: str

  def check_thresholds(self, tau: float, tau_u: float) -> None:
    """Raises ValueError unless the thresholds suit the method's rule."""
    rules.check_thresholds(tau, tau_u, ordered=self.ordered,
                           max_tau_u=self.max_tau_u,
                           names=("threshold", "uncertain_threshold"))

  def incompatibility(self, arch: str, num_classes: int) -> str | None:
    """Why a model cannot run the method, or None if it can."""
    if self.accepts(arch, num_classes):
      return None
    return (f"method {self.name!r} needs {self.needs}, but the model is "
            f"{arch!r} with {num_classes} class(es)")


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
      (`Method.regions`): trinary logits `(b, c, 3)`; gradient
      `(logits, grad_norm)`; dropout and VAE `(mean_probs, variance)`,
      each `(b, c)`.
    both: `(params, state, points, reference) -> (occupied, uncertain)`,
      the two fields from one call of `outputs`, for dense grids where both
      are wanted at every point.
    select: `(state, reference, views) -> (state, reference)`: the state
      and `(r, 1)` reference of the `(r,)` int32 `views` of a batch, so
      that row `k` of the other functions' points is evaluated for view
      `views[k]` (`r` = the batch size: the programs compiled for the
      batch run unchanged).
    one_pass: `occupied` costs as much as `both` (trinary, dropout, VAE;
      not the gradient rule, whose occupied field needs no gradient), so
      multiresolution refines the two fields together through `both`.
  """

  prepare: Callable
  occupied: Callable
  uncertain: Callable
  statistic: Callable | None
  occupied_level: float
  uncertain_level: float
  outputs: Callable
  both: Callable
  select: Callable
  one_pass: bool = False


def region_fields(functions: OccupancyFunctions, method: str, tau: float,
                  tau_u: float, *, num_samples: int = 20,
                  gradient_of: str = "logit") -> RegionFields:
  """Builds the jitted fields of a method (module docstring).

  Args:
    functions: the model's pure queries.
    method: a name of `METHODS`.
    tau: occupancy threshold.
    tau_u: uncertainty threshold.
    num_samples: stochastic passes of dropout and VAE (paper: 20).
    gradient_of: "logit" (official code) or "prob" (paper), gradient rule.

  Returns:
    The `RegionFields`.
  """
  description = get(method)
  description.check_thresholds(tau, tau_u)
  levels = (float(measures.logit(tau)), float(measures.logit(tau_u)))
  parts, jitted_outputs = _parts(functions, method, num_samples, gradient_of)
  uncertain_of = description.uncertain_of(tau, tau_u, levels[1])

  def uncertain(params, state, points, reference):
    return uncertain_of(parts.outputs(params, state, points), reference)

  def both(params, state, points, reference):
    # One pass of the network for both fields (the gradient or the s
    # sampled passes are not computed twice).
    out = parts.outputs(params, state, points)
    return parts.occupied_of(out), uncertain_of(out, reference)

  return RegionFields(
    prepare=parts.prepare, occupied=parts.occupied,
    uncertain=jax.jit(uncertain), statistic=parts.statistic,
    occupied_level=levels[0], uncertain_level=levels[1],
    outputs=jitted_outputs, both=jax.jit(both),
    select=_selector(parts.batch_axis), one_pass=parts.one_pass)


@functools.lru_cache(maxsize=2)
def _selector(batch_axis: int) -> Callable:
  """`RegionFields.select` for states whose views lie on `batch_axis`."""
  def select(state, reference, views):
    return (jax.tree.map(lambda x: jnp.take(x, views, axis=batch_axis),
                         state),
            jnp.take(reference, views, axis=0))

  return jax.jit(select)


@functools.lru_cache(maxsize=32)
def _parts(functions: OccupancyFunctions, method: str, num_samples: int,
           gradient_of: str) -> tuple[_Parts, Callable]:
  """A method's threshold-free parts, jitted, built once per model; and
  its jitted `outputs` (the parts keep the plain one, to compose)."""
  parts = get(method).parts(functions, num_samples, gradient_of)
  jitted = dataclasses.replace(
    parts, prepare=jax.jit(parts.prepare), occupied=jax.jit(parts.occupied),
    statistic=None if parts.statistic is None else jax.jit(parts.statistic))
  return jitted, jax.jit(parts.outputs)


# --- trinary: a three-class head --------------------------------------------

def _deterministic(functions: OccupancyFunctions):
  def prepare(params, cloud: PointCloud, key):
    del key
    return functions.encode(params, cloud)

  return prepare


def _occupied_trinary(logits):
  return measures.class_vs_rest_logit(logits, 1, xnp=jnp)


def _trinary_parts(functions, num_samples, gradient_of) -> _Parts:
  del num_samples, gradient_of

  def occupied(params, field, points):
    return _occupied_trinary(functions.logits(params, field, points))

  return _Parts(_deterministic(functions), occupied, None, functions.logits,
                _occupied_trinary)


def _trinary_uncertain(tau, tau_u, level):
  def uncertain(logits, reference):
    del reference
    regions = rules.trinary_rule(logits, tau=tau, tau_u=tau_u, xnp=jnp)
    values = measures.class_vs_rest_logit(logits, 2, xnp=jnp)
    return rules.masked_field(values, regions.uncertain, level, xnp=jnp)

  return uncertain


def _trinary_inputs(logits):
  probs = measures.softmax(np.asarray(logits, np.float64))
  return probs[..., 1], probs[..., 2]


def _trinary_uncertain_mask(first, second, tau, tau_u, reference):
  # `rules.trinary_rule` on stored probabilities: the softmax is taken
  # once instead of once per threshold pair.
  del reference
  return (second >= tau_u) & ~(first >= tau)


# --- gradient: a binary head and the gradient criterion ---------------------

def _gradient_parts(functions, num_samples, gradient_of) -> _Parts:
  del num_samples
  outputs = transforms.value_and_grad_norm(functions.logits, of=gradient_of)

  def statistic(params, field, points):
    return outputs(params, field, points)[1]

  # The occupied field alone needs no gradient: the plain logits.
  return _Parts(_deterministic(functions), functions.logits, statistic,
                outputs, lambda out: out[0], one_pass=False)


def _gradient_uncertain(tau, tau_u, level):
  def uncertain(outputs, reference):
    logits, norm = outputs
    regions = rules.gradient_rule(logits, norm, tau=tau, tau_u=tau_u,
                                  reference=reference, xnp=jnp)
    return rules.masked_field(logits, regions.uncertain, level, xnp=jnp)

  return uncertain


# --- dropout and VAE: moments of sampled passes -----------------------------

def _sampled_parts(functions, num_samples, gradient_of) -> _Parts:
  """Draws `s` feature fields once; their probabilities' mean and variance."""
  del gradient_of
  if num_samples < 2:
    raise ValueError(f"num_samples must be >= 2, got {num_samples}")

  def prepare(params, cloud, key):
    keys = jax.random.split(key, num_samples)
    return jax.vmap(lambda k: functions.encode(params, cloud, k))(keys)

  def moments(params, fields, points):
    logits = jax.vmap(lambda f: functions.logits(params, f, points))(fields)
    return measures.probability_moments(logits, xnp=jnp)

  def occupied_of(out):
    return measures.logit(out[0], xnp=jnp)

  def occupied(params, fields, points):
    return occupied_of(moments(params, fields, points))

  def statistic(params, fields, points):
    return moments(params, fields, points)[1]

  return _Parts(prepare, occupied, statistic, moments, occupied_of,
                batch_axis=1)


def _variance_uncertain(tau, tau_u, level):
  def uncertain(moments, reference):
    mean, variance = moments
    regions = rules.variance_rule(mean, variance, tau=tau, tau_u=tau_u,
                                  reference=reference, xnp=jnp)
    return rules.masked_field(measures.logit(mean, xnp=jnp),
                              regions.uncertain, level, xnp=jnp)

  return uncertain


def _pair(outputs):
  return np.asarray(outputs[0]), np.asarray(outputs[1])


def _rule_regions(rule):
  """`Method.regions` of a two-input rule (gradient, variance)."""
  def regions(outputs, tau, tau_u, reference):
    first, second = _pair(outputs)
    return rule(first, second, tau=tau, tau_u=tau_u, axis=-1,
                reference=reference)

  return regions


def _rule_mask(rule):
  def mask(first, second, tau, tau_u, reference):
    return rule(first, second, tau=tau, tau_u=tau_u, axis=-1,
                reference=reference).uncertain

  return mask


def _conv_onet(num_classes: int) -> Callable[[str, int], bool]:
  return lambda arch, classes: (arch.startswith("conv_onet")
                                and classes == num_classes)


def _arch(name: str) -> Callable[[str, int], bool]:
  return lambda arch, classes: arch == name


def _sampled(name: str, arch: str, needs: str, samples: str) -> Method:
  return Method(
    name=name, model=name, needs=needs, accepts=_arch(arch),
    thresholds=(0.5, 0.1), taus_u=_VARIANCE_TAUS_U, ordered=True,
    max_tau_u=0.5, filter_uncertain=True, pad_score=0.0, variants=(None,),
    parts=_sampled_parts, uncertain_of=_variance_uncertain,
    regions=_rule_regions(rules.variance_rule), point_inputs=_pair,
    scores=lambda first, second: np.asarray(first, np.float64),
    uncertain_mask=_rule_mask(rules.variance_rule),
    uncertain_meaning=f"the mean p(occupied) over the {samples} (the "
    "variance rule's low band)")


_REGISTRY = {m.name: m for m in (
  Method(
    name="trinary", model="trinary", needs="a 3-class ConvONet",
    # Below 0.05 too: a short training leaves p(uncertain) low over a
    # hidden handle, and the safe point may need a pair down there (a
    # sharper model puts even less there: the 32-channel model's safe pair
    # is tau_u 0.001).
    accepts=_conv_onet(3), thresholds=(0.5, 0.2),
    taus_u=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.03) + TAUS,
    ordered=False, max_tau_u=None, filter_uncertain=False, pad_score=0.0,
    variants=(None,), parts=_trinary_parts, uncertain_of=_trinary_uncertain,
    regions=lambda out, tau, tau_u, reference: rules.trinary_rule(
      np.asarray(out), tau=tau, tau_u=tau_u),
    point_inputs=_trinary_inputs,
    scores=lambda first, second: np.asarray(first, np.float64),
    uncertain_mask=_trinary_uncertain_mask,
    uncertain_meaning="p(uncertain) of the 3-class softmax"),
  # The official figures sweep 0.01-0.05 for the binary rule.
  Method(
    name="gradient", model="binary", needs="a binary ConvONet",
    accepts=_conv_onet(1), thresholds=(0.5, 0.05),
    taus_u=(0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.4),
    ordered=True, max_tau_u=None, filter_uncertain=True, pad_score=-1e6,
    variants=GRADIENT_OF, parts=_gradient_parts,
    uncertain_of=_gradient_uncertain,
    regions=_rule_regions(rules.gradient_rule), point_inputs=_pair,
    scores=lambda first, second: measures.sigmoid(
      np.asarray(first, np.float64)),
    uncertain_mask=_rule_mask(rules.gradient_rule),
    uncertain_meaning="p(occupied), the sigmoid of the occupancy logit "
    "(the gradient rule's low band)"),
  _sampled("dropout", "mc_dropout", "an mc_dropout model",
           "dropout samples"),
  _sampled("vae", "vae", "a vae model", "posterior samples"),
)}
METHODS = tuple(_REGISTRY)


def get(name: str) -> Method:
  """The description of a method, by name.

  Raises:
    ValueError: for an unknown name, listing the known ones.
  """
  method = _REGISTRY.get(name)
  if method is None:
    raise ValueError(f"unknown method {name!r}; choose one of {METHODS}")
  return method


def default_method(arch: str, num_classes: int) -> str:
  """The method a model runs unless told otherwise: the first that
  accepts it (trinary before gradient for ConvONets)."""
  for method in _REGISTRY.values():
    if method.accepts(arch, num_classes):
      return method.name
  raise ValueError(f"no method runs a {arch!r} model with {num_classes} "
                   f"class(es)")
