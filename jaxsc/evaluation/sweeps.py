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

from jaxsc import completion
from jaxsc.completion import carving, methods
from jaxsc.data import dataset as dataset_lib
from jaxsc.evaluation import bootstrap, metrics, report, thresholds, views


@dataclasses.dataclass(frozen=True)
class PointOutputs:
  """A method's rule inputs at the labelled queries of `v` views.

  Views are padded to `m` points with free points that no threshold
  predicts: they add true negatives only, which IoU does not count, so
  the sweep's per-view IoU is that of the real points.

  Attributes:
    method: a name of `methods.METHODS`.
    labels: `(v, m)` uint8, 0 free, 1 occupied, 2 uncertain.
    first: `(v, m)` float32, `Method.point_inputs`: trinary `p(occupied)`,
      gradient logits, dropout and VAE mean probabilities.
    second: `(v, m)` float32: trinary `p(uncertain)`, gradient norms,
      variances.
    reference: `(v, 1)` per-view mean of the rule's statistic.
    counts: `(v,)` each view's real points; the rest is padding.
    gradient_of: "logit" or "prob" (gradient method), else None.
    handle: `(v, m)` bool, queries in the true handle part, or None.
    hidden: `(v,)` bool, views whose handle is hidden from the camera.
    carved: `(v, m)` bool, queries the camera saw as free
      (`completion.carving`), never uncertain; or None (no carving).
    objects: `(v,)` int, the object each view shows, or None (unknown).
    kinds: `(v,)` str, its shape kind (`views.shape_kind`), or None.
  """

  method: str
  labels: np.ndarray
  first: np.ndarray
  second: np.ndarray
  reference: np.ndarray
  counts: np.ndarray
  gradient_of: str | None = None
  handle: np.ndarray | None = None
  hidden: np.ndarray | None = None
  carved: np.ndarray | None = None
  objects: np.ndarray | None = None
  kinds: np.ndarray | None = None

  def views(self, keep: np.ndarray) -> PointOutputs:
    """The outputs of the views `keep` (`(v,)` bool) only."""
    return dataclasses.replace(
      self, labels=self.labels[keep], first=self.first[keep],
      second=self.second[keep], reference=self.reference[keep],
      counts=self.counts[keep],
      handle=None if self.handle is None else self.handle[keep],
      hidden=None if self.hidden is None else self.hidden[keep],
      carved=None if self.carved is None else self.carved[keep],
      objects=None if self.objects is None else self.objects[keep],
      kinds=None if self.kinds is None else self.kinds[keep])

  def scores(self) -> np.ndarray:
    """`(v, m)` the probability the occupancy threshold compares with."""
    return methods.get(self.method).scores(self.first, self.second)

  def uncertain(self, tau: float, tau_u: float) -> np.ndarray:
    """`(v, m)` the rule's uncertain region at `(tau, tau_u)`, carved."""
    region = methods.get(self.method).uncertain_mask(
      self.first, self.second, tau, tau_u, self.reference)
    return region if self.carved is None else region & ~self.carved


def collect_outputs(model: completion.Model, root: str, *,
                    protocol: str = "novel_view", split: str = "val",
                    method: str | None = None,
                    gradient_of: str | None = None,
                    max_views: int | None = None,
                    max_queries: int | None = None, batch_size: int = 4,
                    augment: bool = True, seed: int = 0,
                    carve: bool | None = None,
                    distribution: str = "all",
                    objects: str | None = None,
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
    carve: leave the seen-free queries out of the uncertain region, as
      `jaxsc complete --carve` does; default the settings' (off).
    distribution: only the views drawn from this view distribution
      (`views.split_positions`).
    objects: only the views of this novel-instance split's objects
      (`views.split_positions`).
    progress: called with the number of views done after each batch.

  Returns:
    The `PointOutputs`.
  """
  settings = model.settings(method=method, seed=seed)
  carve = settings.carve if carve is None else carve
  method = settings.method
  if gradient_of is None:
    gradient_of = model.gradient_of
  if gradient_of not in methods.GRADIENT_OF:
    raise ValueError(f"gradient_of must be one of {methods.GRADIENT_OF}, got "
                     f"{gradient_of!r}")
  fields = methods.region_fields(
    model.functions, method, settings.threshold,
    settings.uncertain_threshold,
    num_samples=model.num_samples,
    gradient_of=gradient_of)
  config = views.pipeline_config(model, augment=augment, seed=seed)
  description = methods.get(method)
  dataset = dataset_lib.Dataset(root)
  collected = []
  for batch in views.view_batches(root, protocol, split, config,
                                  max_views=max_views, batch_size=batch_size,
                                  max_queries=max_queries,
                                  distribution=distribution,
                                  objects=objects):
    encoded = model.encode_views(batch.cloud, settings, fields=fields)
    outputs = views.query_outputs(model, fields, encoded.state,
                                  batch.queries)
    first, second = description.point_inputs(outputs)
    for i, element in enumerate(batch.elements):
      count = int(batch.counts[i])
      free = (carving.seen_free(views.camera_view(element),
                                batch.queries[i, :count])
              if carve else None)
      collected.append((element["labels"], first[i, :count],
                        second[i, :count], encoded.reference[i],
                        element["handle"][:count],
                        views.handle_view(element) == "hidden", free,
                        int(element["object"]),
                        views.object_kind(dataset, int(element["object"]))))
    if progress is not None:
      progress(len(batch.elements))
  width = max(len(v[0]) for v in collected)

  def stack(k, fill, dtype):
    return np.stack([np.pad(np.asarray(v[k], dtype), (0, width - len(v[k])),
                            constant_values=fill) for v in collected])

  return PointOutputs(
    method, stack(0, metrics.FREE, np.uint8),
    stack(1, description.pad_score, np.float32), stack(2, 0.0, np.float32),
    np.stack([np.asarray(v[3], np.float32) for v in collected]),
    np.array([len(v[0]) for v in collected]),
    gradient_of if len(description.variants) > 1 else None,
    stack(4, False, bool), np.array([v[5] for v in collected]),
    stack(6, False, bool) if carve else None,
    np.array([v[7] for v in collected]), np.array([v[8] for v in collected]))


def sweep_outputs(outputs: PointOutputs, taus: Sequence[float] | None = None,
                  taus_u: Sequence[float] | None = None
                  ) -> thresholds.ThresholdSweep:
  """Mean IoU of both regions over the threshold grid; the best pair.

  Args:
    outputs: from `collect_outputs`.
    taus: increasing occupancy thresholds, default `methods.TAUS`.
    taus_u: increasing uncertainty thresholds, default the method's
      `Method.taus_u`.

  Returns:
    The `ThresholdSweep` (pairs with `tau_u >= tau` skipped, except for
    the trinary rule, whose thresholds are independent).
  """
  description = methods.get(outputs.method)
  taus = methods.TAUS if taus is None else taus
  taus_u = description.taus_u if taus_u is None else taus_u
  limit = description.max_tau_u
  if limit is not None and not max(taus_u) < limit:
    raise ValueError(f"taus_u: the {outputs.method} rule needs thresholds "
                     f"below {limit}, got {max(taus_u)}")
  return thresholds.sweep_thresholds(
    outputs.scores(), outputs.labels, outputs.uncertain, taus, taus_u,
    ordered=description.ordered)


@dataclasses.dataclass(frozen=True)
class SafePoint:
  """The `safe` operating point: the handle covered at the least cost.

  Attributes:
    threshold: tau.
    uncertain_threshold: tau_u.
    handle_recall: mean over hidden-handle views of the handle's share in
      the predicted occupied or uncertain region, at this pair.
    volume_ratio: mean over those views of the predicted uncertain volume
      over the handle's volume.
    target: the recall asked for.
    met: whether `recall_bound >= target` (else this is the pair of the
      highest bound).
    num_views: hidden-handle views it was tuned on.
    confidence: the one-sided confidence of `recall_bound` (0: the mean).
    recall_bound: the lower bound of the mean recall at `confidence`, by
      the percentile bootstrap (`bootstrap`).
    resampled: what the bootstrap drew: "objects" (every view of a drawn
      object) or "views" (sidecars written before objects were).
    num_objects: the objects those views show (0: not known).
    kind_weights: `{kind: share}` the bound weighs the shape kinds of the
      hidden-handle views by (`recall_bound`), or None (as sampled).
  """

  threshold: float
  uncertain_threshold: float
  handle_recall: float
  volume_ratio: float
  target: float
  met: bool
  num_views: int
  confidence: float = 0.0
  recall_bound: float = math.nan
  resampled: str = "views"
  num_objects: int = 0
  kind_weights: dict | None = None

  def to_json(self) -> dict:
    """The point as stored in a model's sidecar."""
    return {k: (report.finite_or_none(v) if isinstance(v, float) else v)
            for k, v in dataclasses.asdict(self).items()}


def recall_bound(recalls: np.ndarray, confidence: float,
                 objects: np.ndarray | None = None,
                 kinds: np.ndarray | None = None,
                 kind_weights: Mapping[str, float] | None = None) -> float:
  """The mean recall, or with `confidence` > 0.5 its one-sided lower bound.

  The seeded percentile bootstrap (`bootstrap.stratified_interval`) over
  the views, or with `objects` over whole objects, since views of one
  object share its handle and fail together. With `kinds` and
  `kind_weights` the mean weighs each shape kind by its share of the
  family, not of the split: on the vessel family mugs are covered alike in
  validation and test, jugs far less, and a validation split with few jugs
  overstates the recall new views will see.

  Args:
    recalls: `(v,)` per-view recalls, NaN ignored.
    confidence: 0 (up to 0.5) for the mean itself, else in (0.5, 1).
    objects: `(v,)` each view's object, or None.
    kinds: `(v,)` each view's shape kind, or None.
    kind_weights: `{kind: share}`, or None.

  Returns:
    The (weighted) mean or its lower bound.
  """
  weighted = kinds is not None and kind_weights is not None
  interval = bootstrap.stratified_interval(
    recalls, strata=kinds if weighted else None,
    weights=kind_weights if weighted else None, groups=objects,
    samples=1000 if confidence > 0.5 else 0,
    confidence=max(2 * confidence - 1, 0.5))
  return interval.mean if confidence <= 0.5 else interval.lo


def safe_point(outputs: PointOutputs, taus: Sequence[float] | None = None,
               taus_u: Sequence[float] | None = None,
               target: float = 0.95, confidence: float = 0.0,
               by_object: bool = True,
               kind_weights: Mapping[str, float] | None = None
               ) -> SafePoint | None:
  """The pair of least uncertain volume that covers hidden handles.

  Over the sweep's grid (ordered pairs only where the rule needs them),
  the pair whose mean hidden-handle recall (`metrics.handle_coverage`) is
  at least `target` with the smallest mean uncertain volume ratio; if no
  pair reaches it, the pair of highest recall (`met` False). With
  `confidence`, the mean's bootstrap lower bound must reach `target`
  instead: the few hidden-handle views of a validation split make a mean
  that just meets the target fall short on new views about half the time.

  Args:
    outputs: from `collect_outputs`.
    taus: occupancy thresholds, default `methods.TAUS`.
    taus_u: uncertainty thresholds, default the method's `taus_u`.
    target: the hidden-handle recall to reach.
    confidence: 0 (up to 0.5) compares the mean with `target`; in
      (0.5, 1) its one-sided lower bound at that confidence
      (`recall_bound`).
    by_object: the bound resamples objects, not views (where `outputs`
      knows them): with eight views per object, a validation split's 24
      hidden-handle views may show only a dozen handles.
    kind_weights: `{kind: share}` of the family (`views.kind_shares`): the
      bound weighs the hidden-handle views' kinds by it (`recall_bound`);
      None weighs them as the split has them.

  Returns:
    The `SafePoint`, or None where no view has a hidden handle.
  """
  if outputs.handle is None or not outputs.hidden.any():
    return None
  hidden = outputs.views(outputs.hidden & outputs.handle.any(axis=1))
  if not len(hidden.labels):
    return None
  description = methods.get(outputs.method)
  taus = methods.TAUS if taus is None else tuple(taus)
  taus_u = description.taus_u if taus_u is None else tuple(taus_u)
  scores = hidden.scores()
  objects = hidden.objects if by_object else None
  resampled = "views" if objects is None else "objects"
  num_objects = 0 if hidden.objects is None else len(set(hidden.objects))
  if hidden.kinds is None or kind_weights is None:
    kind_weights = None
  else:
    # Only the kinds the split can estimate weigh; the rest renormalise.
    present = {str(k): float(kind_weights.get(str(k), 0.0))
               for k in set(hidden.kinds)}
    total = sum(present.values())
    kind_weights = ({k: w / total for k, w in sorted(present.items())}
                    if total > 0 else None)
  best = None
  for tau in taus:
    occupied = scores >= tau
    for tau_u in taus_u:
      if description.ordered and not tau_u < tau:
        continue
      cover = metrics.handle_coverage(hidden.labels, hidden.handle,
                                      occupied, hidden.uncertain(tau, tau_u))
      recall = float(np.nanmean(cover["handle/recall"]))
      bound = recall_bound(cover["handle/recall"], confidence, objects,
                           hidden.kinds, kind_weights)
      volume = float(np.nanmean(cover["handle/volume_ratio"]))
      # Met pairs rank by volume; unmet ones by the bound, after every met.
      met = bound >= target
      key = (met, -volume if met else bound)
      if best is None or key > best[0]:
        best = (key, SafePoint(float(tau), float(tau_u), recall, volume,
                               float(target), met, len(hidden.labels),
                               float(confidence), bound, resampled,
                               num_objects, kind_weights))
  return None if best is None else best[1]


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
    safe: the chosen variant's `SafePoint`, or None (no hidden handle).
  """

  method: str
  sweep: thresholds.ThresholdSweep
  gradient_of: str | None
  sweeps: dict
  num_views: int
  safe: SafePoint | None = None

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


def sweep_split(model: completion.Model, root: str, *,
                method: str | None = None,
                taus: Sequence[float] | None = None,
                taus_u: Sequence[float] | None = None,
                target: float = 0.95, confidence: float = 0.0,
                by_object: bool = True, by_kind: bool = True,
                **kwargs) -> SweepResult:
  """Tunes a method's thresholds on a split, as the paper's Fig. "hyper".

  For the gradient method both the gradient of the logit (official code)
  and of the probability (paper) are swept; the one whose best pair has the
  higher uncertain IoU wins (the logit on ties). Their occupied curves are
  the same: the gradient only enters the uncertain rule. The `safe` pair
  is `safe_point` at the best pair's tau, over every tau_u.

  Args:
    model: the model.
    root: the dataset directory.
    method: default the model's own.
    taus: see `sweep_outputs`.
    taus_u: see `sweep_outputs`.
    target: the hidden-handle recall of the `safe` point.
    confidence: see `safe_point`.
    by_object: see `safe_point`.
    by_kind: the safe bound weighs shape kinds by their share of the
      dataset's training objects (`views.kind_shares`).
    **kwargs: `collect_outputs` keyword arguments (protocol, split,
      max_views, max_queries, batch_size, augment, seed, distribution,
      objects, progress).

  Returns:
    The `SweepResult`.
  """
  method = method or model.default_method
  variants = methods.get(method).variants
  sweeps, safe, num_views = {}, {}, 0
  weights = (views.kind_shares(root, kwargs.get("protocol", "novel_view"))
             if by_kind else None)
  for gradient_of in variants:
    outputs = collect_outputs(model, root, method=method,
                              gradient_of=gradient_of, **kwargs)
    sweeps[gradient_of] = sweep_outputs(outputs, taus, taus_u)
    # The safe pair keeps the IoU pair's tau and lowers tau_u only: a lower
    # tau covers a handle by swelling the whole mesh (on the vessel family
    # tau 0.05 "covered" 98 % of hidden handles at 77x their volume), and a
    # mesh that swollen misplaces every grasp elsewhere on the object.
    safe[gradient_of] = safe_point(
      outputs, (sweeps[gradient_of].best_tau,), taus_u, target, confidence,
      by_object, weights)
    num_views = len(outputs.labels)
  # max() keeps the first of equals: the logit, the official choice.
  chosen = max(variants, key=lambda v: _or_minus_inf(
    best_uncertain_iou(sweeps[v])))
  return SweepResult(method, sweeps[chosen], chosen, sweeps, num_views,
                     safe[chosen])


def _or_minus_inf(value: float) -> float:
  return -math.inf if math.isnan(value) else value


def store_thresholds(model: completion.Model, result: SweepResult,
                     tuned_on: Mapping | None = None) -> pathlib.Path:
  """Writes the tuned pairs into the model's sidecar `<model>.json`.

  `threshold` / `uncertain_threshold` are the `iou` pair (the paper's);
  `operating_points` holds both named pairs, `iou` and `safe` (when the
  split had hidden handles), which `Model.settings(operating_point=...)`
  reads. Other keys are kept (and `num_points`, which a training run's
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
  data = dict(completion.read_metadata(model.path))
  data["num_points"] = model.num_points
  tau, tau_u = result.best
  data["threshold"] = float(tau)
  if not math.isnan(tau_u):
    data["uncertain_threshold"] = float(tau_u)
  if result.gradient_of is not None:
    data["gradient_of"] = result.gradient_of
  points = {"iou": {"threshold": float(tau),
                    "uncertain_threshold": data.get("uncertain_threshold")}}
  if result.safe is not None:
    points["safe"] = result.safe.to_json()
  data["operating_points"] = points
  data["tuned_on"] = dict(tuned_on or {}, method=result.method,
                          views=result.num_views,
                          occupied_iou=report.finite_or_none(
                            result.occupied_iou),
                          uncertain_iou=report.finite_or_none(
                            result.uncertain_iou))
  dataset_lib.write_json(str(path), data)
  return path
