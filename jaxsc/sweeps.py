"""Threshold sweeps: the paper's tuning of (tau, tau_u) on a split.

  model = jaxsc.load_model("runs/trinary/model_best.npz")
  result = sweeps.sweep_split(model, "data/mugs", split="val")
  result.best                                  # (tau, tau_u)
  sweeps.store_thresholds(model, result)       # into <model>.json

A sweep runs the network once per view over the views `evaluation` scores
and applies the method's rule for every pair of thresholds on the host
(`uncertainty.thresholds.sweep_thresholds`), so the sweep's IoU at a pair
is the evaluation's IoU at that pair.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from jaxsc import api, evaluation, methods, metrics
from jaxsc.data import dataset as dataset_lib
from jaxsc.uncertainty import thresholds

DEFAULT_TAUS = tuple(np.round(np.arange(0.05, 0.951, 0.05), 2))
# tau_u grids: the official figures use 0.01-0.05 for the binary rule and
# ~0.2 for the trinary one (method brief section 5); the variance rule needs
# tau_u < 0.5 for its band [tau_u, sigmoid(logit(tau_u) / 2)] to exist.
DEFAULT_TAUS_U = {
  "trinary": DEFAULT_TAUS,
  "gradient": (0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3,
               0.4),
  "dropout": (0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.4),
  "vae": (0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.4),
}
GRADIENT_OF = ("logit", "prob")


@dataclasses.dataclass(frozen=True)
class PointOutputs:
  """A method's rule inputs at the labelled queries of `v` views.

  Views are padded to `m` points with free points that no threshold
  predicts: they add true negatives only, which IoU does not count, so
  the sweep's per-view IoU is that of the real points.

  Attributes:
    method: one of `methods.METHODS`.
    labels: `(v, m)` uint8, 0 free, 1 occupied, 2 uncertain.
    first: `(v, m)` float32: trinary `p(occupied)`, gradient logits,
      dropout and VAE mean probabilities.
    second: `(v, m)` float32: trinary `p(uncertain)`, gradient norms,
      variances.
    reference: `(v, 1)` per-view mean of the rule's statistic.
    counts: `(v,)` each view's real points; the rest is padding.
    gradient_of: "logit" or "prob" (gradient method), else None.
  """

  method: str
  labels: np.ndarray
  first: np.ndarray
  second: np.ndarray
  reference: np.ndarray
  counts: np.ndarray
  gradient_of: str | None = None

  def scores(self) -> np.ndarray:
    """`(v, m)` the probability the occupancy threshold compares with."""
    if self.method == "trinary":
      return self.first
    return methods.occupied_probability(self.method,
                                        (self.first, self.second))

  def uncertain(self, tau: float, tau_u: float) -> np.ndarray:
    """`(v, m)` the rule's uncertain region at `(tau, tau_u)`."""
    if self.method == "trinary":
      # `rules.trinary_rule` on the stored probabilities: the softmax is
      # taken once instead of once per threshold pair.
      return (self.second >= tau_u) & ~(self.first >= tau)
    return methods.point_regions(self.method, (self.first, self.second),
                                 tau, tau_u, self.reference).uncertain


# Stored at padded points: below every threshold in probability or logit.
_PAD_FIRST = {"trinary": 0.0, "gradient": -1e6, "dropout": 0.0, "vae": 0.0}


def collect_outputs(model: api.Model, root: str, *,
                    protocol: str = "novel_view", split: str = "val",
                    method: str | None = None,
                    gradient_of: str | None = None,
                    max_views: int | None = None,
                    max_queries: int | None = None, batch_size: int = 4,
                    augment: bool = True, seed: int = 0,
                    progress: Callable[[int], None] | None = None
                    ) -> PointOutputs:
  """Runs the network once over a split's views for a threshold sweep.

  Args:
    model: the model.
    root: the dataset directory.
    protocol: "view", "instance" or a full protocol name.
    split: usually "val".
    method: default the model's own.
    gradient_of: the gradient method's "logit" or "prob"; default the
      model's metadata (else "logit").
    max_views: at most this many views (`select_views`).
    max_queries: at most this many queries per view.
    batch_size: views per compiled call.
    augment: Algorithm 1's noise on the inputs.
    seed: seeds the inputs and the sampling.
    progress: called with the number of views done after each batch.

  Returns:
    The `PointOutputs`.
  """
  settings = model.settings(method=method, seed=seed)
  method = settings.method
  if gradient_of is None:
    gradient_of = str(model.metadata.get("gradient_of", "logit"))
  if gradient_of not in GRADIENT_OF:
    raise ValueError(f"gradient_of must be one of {GRADIENT_OF}, got "
                     f"{gradient_of!r}")
  fields = methods.region_fields(
    model.functions, method, settings.threshold,
    settings.uncertain_threshold,
    num_samples=int(model.metadata.get("num_samples", 20)),
    gradient_of=gradient_of)
  config = evaluation.pipeline_config(model, augment=augment, seed=seed)
  views = []
  for batch in evaluation.view_batches(root, protocol, split, config,
                            max_views=max_views, batch_size=batch_size,
                            max_queries=max_queries):
    encoded = model.encode_views(batch.cloud, settings, fields=fields)
    outputs = evaluation.query_outputs(model, fields, encoded.state,
                                       batch.queries)
    first, second = _rule_inputs(method, outputs)
    for i, element in enumerate(batch.elements):
      count = int(batch.counts[i])
      views.append((element["labels"], first[i, :count], second[i, :count],
                    encoded.reference[i]))
    if progress is not None:
      progress(len(batch.elements))
  width = max(len(v[0]) for v in views)

  def stack(k, fill, dtype):
    return np.stack([np.pad(np.asarray(v[k], dtype), (0, width - len(v[k])),
                            constant_values=fill) for v in views])

  return PointOutputs(
    method, stack(0, metrics.FREE, np.uint8),
    stack(1, _PAD_FIRST[method], np.float32), stack(2, 0.0, np.float32),
    np.stack([np.asarray(v[3], np.float32) for v in views]),
    np.array([len(v[0]) for v in views]),
    gradient_of if method == "gradient" else None)


def _rule_inputs(method: str, outputs) -> tuple[np.ndarray, np.ndarray]:
  """The two `(b, q)` arrays `PointOutputs` stores."""
  if method != "trinary":
    return np.asarray(outputs[0]), np.asarray(outputs[1])
  logits = np.asarray(outputs, np.float64)
  probs = np.exp(logits - logits.max(axis=-1, keepdims=True))
  probs /= probs.sum(axis=-1, keepdims=True)
  return probs[..., 1], probs[..., 2]


def sweep_outputs(outputs: PointOutputs, taus: Sequence[float] | None = None,
                  taus_u: Sequence[float] | None = None
                  ) -> thresholds.ThresholdSweep:
  """Mean IoU of both regions over the threshold grid; the best pair.

  Args:
    outputs: from `collect_outputs`.
    taus: increasing occupancy thresholds, default `DEFAULT_TAUS`.
    taus_u: increasing uncertainty thresholds, default the method's
      `DEFAULT_TAUS_U`.

  Returns:
    The `ThresholdSweep` (pairs with `tau_u >= tau` skipped, except for
    the trinary rule, whose thresholds are independent).
  """
  method = outputs.method
  taus = DEFAULT_TAUS if taus is None else taus
  taus_u = DEFAULT_TAUS_U[method] if taus_u is None else taus_u
  if method in ("dropout", "vae") and not max(taus_u) < 0.5:
    raise ValueError(f"taus_u: the {method} rule needs thresholds below "
                     f"0.5, got {max(taus_u)}")
  return thresholds.sweep_thresholds(
    outputs.scores(), outputs.labels, outputs.uncertain, taus, taus_u,
    ordered=method != "trinary")


def best_uncertain_iou(sweep: thresholds.ThresholdSweep) -> float:
  """The uncertain IoU of a sweep's best pair (NaN if undefined)."""
  row = sweep.uncertain_iou[int(np.argmin(np.abs(sweep.taus
                                                 - sweep.best_tau)))]
  return float(np.nanmax(row)) if not np.isnan(row).all() else math.nan


@dataclasses.dataclass(frozen=True)
class SweepResult:
  """A method's threshold sweep on a split.

  Attributes:
    method: the method swept.
    sweep: the chosen sweep (for the gradient method, of the better
      `gradient_of`).
    gradient_of: the gradient method's better "logit" or "prob", else None.
    sweeps: every variant's sweep by `gradient_of` (`{None: sweep}` for
      the other methods).
    num_views: views swept.
  """

  method: str
  sweep: thresholds.ThresholdSweep
  gradient_of: str | None
  sweeps: dict
  num_views: int

  @property
  def best(self) -> tuple[float, float]:
    """`(tau, tau_u)` of maximum IoU (tau_u NaN if never defined)."""
    return self.sweep.best_tau, self.sweep.best_tau_u

  @property
  def occupied_iou(self) -> float:
    """The occupied IoU at the best tau."""
    return float(np.nanmax(self.sweep.occupied_iou))

  @property
  def uncertain_iou(self) -> float:
    """The uncertain IoU at the best pair (NaN if undefined)."""
    return best_uncertain_iou(self.sweep)


def sweep_split(model: api.Model, root: str, *, method: str | None = None,
                taus: Sequence[float] | None = None,
                taus_u: Sequence[float] | None = None,
                **kwargs) -> SweepResult:
  """Tunes a method's thresholds on a split, as the paper's Fig. "hyper".

  For the gradient method both the gradient of the logit (official code)
  and of the probability (paper) are swept; the one whose best pair has the
  higher uncertain IoU wins (the logit on ties). Their occupied curves are
  the same: the gradient only enters the uncertain rule.

  Args:
    model: the model.
    root: the dataset directory.
    method: default the model's own.
    taus: see `sweep_outputs`.
    taus_u: see `sweep_outputs`.
    **kwargs: `collect_outputs` keyword arguments (protocol, split,
      max_views, max_queries, batch_size, augment, seed, progress).

  Returns:
    The `SweepResult`.
  """
  method = method or model.default_method
  variants = GRADIENT_OF if method == "gradient" else (None,)
  sweeps, num_views = {}, 0
  for gradient_of in variants:
    outputs = collect_outputs(model, root, method=method,
                              gradient_of=gradient_of, **kwargs)
    sweeps[gradient_of] = sweep_outputs(outputs, taus, taus_u)
    num_views = len(outputs.labels)
  # max() keeps the first of equals: the logit, the official choice.
  chosen = max(variants, key=lambda v: _or_minus_inf(
    best_uncertain_iou(sweeps[v])))
  return SweepResult(method, sweeps[chosen], chosen, sweeps, num_views)


def _or_minus_inf(value: float) -> float:
  return -math.inf if math.isnan(value) else value


def store_thresholds(model: api.Model, result: SweepResult,
                     tuned_on: Mapping | None = None) -> pathlib.Path:
  """Writes the best pair into the model's sidecar `<model>.json`.

  Other keys are kept (and `num_points`, which a training run's
  `config.json` may have supplied, is written out, since a sidecar
  replaces that fallback). A tau_u that no view defined is left as it was.

  Args:
    model: the model swept.
    result: its `SweepResult`.
    tuned_on: provenance stored under "tuned_on" (dataset, split, ...).

  Returns:
    The sidecar's path (written to a temporary name, then renamed).
  """
  path = model.path.with_suffix(".json")
  data = dict(api.read_metadata(model.path))
  data["num_points"] = model.num_points
  tau, tau_u = result.best
  data["threshold"] = float(tau)
  if not math.isnan(tau_u):
    data["uncertain_threshold"] = float(tau_u)
  if result.gradient_of is not None:
    data["gradient_of"] = result.gradient_of
  data["tuned_on"] = dict(tuned_on or {}, method=result.method,
                          views=result.num_views,
                          occupied_iou=evaluation.finite_or_none(result.occupied_iou),
                          uncertain_iou=evaluation.finite_or_none(result.uncertain_iou))
  dataset_lib.write_json(str(path), data)
  return path
