"""Tuning the thresholds tau and tau_u for maximum IoU on validation views.

The paper treats both thresholds as hyper-parameters chosen for maximum IoU
on the validation set (its Fig. "hyper"): `tau` for the occupied region,
then `tau_u` for the uncertain region at that `tau` (the gradient and
variance rules bound the uncertain band by `tau`, so it depends on both).
IoU is computed per view, as in the metrics, and averaged over views
ignoring views where it is undefined.

The occupied curve is exact and vectorised (one pass over the scores for
all thresholds); the uncertain grid calls a caller's mask function once per
pair, because rules such as the gradient one recompute their band for each.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable

import numpy as np

from jaxsc import atomic
from jaxsc.evaluation import metrics, report
from jaxsc.uncertainty import rules


@dataclasses.dataclass(frozen=True)
class ThresholdSweep:
  """IoU over a grid of thresholds, averaged over views.

  Attributes:
    taus: `(t,)` occupancy thresholds, increasing.
    taus_u: `(u,)` uncertainty thresholds, increasing.
    occupied_iou: `(t,)` mean occupied IoU at each `tau`.
    uncertain_iou: `(t, u)` mean uncertain IoU at each pair; NaN for pairs
      that were skipped (`tau_u >= tau` when ordered) or undefined.
    best_tau: the `tau` of maximum occupied IoU.
    best_tau_u: the `tau_u` of maximum uncertain IoU at `best_tau`.
  """

  taus: np.ndarray
  taus_u: np.ndarray
  occupied_iou: np.ndarray
  uncertain_iou: np.ndarray
  best_tau: float
  best_tau_u: float


def _nanmean(values, axis):
  """Mean ignoring NaN, NaN (without a warning) where all are NaN."""
  values = np.asarray(values, np.float64)
  valid = ~np.isnan(values)
  total = np.where(valid, values, 0.0).sum(axis)
  count = valid.sum(axis)
  return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _check_thresholds(values, name: str) -> np.ndarray:
  values = np.asarray(values, np.float64)
  if values.ndim != 1 or values.size == 0:
    raise ValueError(f"{name}: expected a non-empty 1-D array, got shape "
                     f"{values.shape}")
  for value in (values.min(), values.max()):
    rules.check_probability(value, f"{name}: every threshold")
  if not (np.diff(values) > 0).all():
    raise ValueError(f"{name}: thresholds must be strictly increasing")
  return values


def occupied_iou_curve(scores, labels, taus) -> np.ndarray:
  """Per-view IoU of the occupied region `{score >= tau}` for every tau.

  Counting which thresholds each point passes (`searchsorted`) and summing
  the counts from the top gives all thresholds in one pass, O(v m + v t).

  Args:
    scores: `(v, m)` occupied probabilities (or any score thresholded by
      `tau`) at the labelled query points of `v` views.
    labels: `(v, m)` 0 free, 1 occupied, 2 uncertain; uncertain points are
      negatives of the occupied region.
    taus: `(t,)` increasing thresholds.

  Returns:
    `(v, t)` IoU, NaN where a view has no positive and no prediction.
  """
  scores = np.asarray(scores)
  labels = np.asarray(labels)
  taus = _check_thresholds(taus, "taus")
  if scores.ndim != 2 or scores.shape != labels.shape:
    raise ValueError(f"scores: expected (v, m) like labels, got scores "
                     f"{scores.shape} and labels {labels.shape}")
  v, t = scores.shape[0], taus.size
  passed = np.searchsorted(taus, scores, side="right")  # taus <= score
  bins = np.arange(v)[:, None] * (t + 1) + passed
  positive = labels == metrics.OCCUPIED

  def predicted(mask):
    hist = np.bincount(bins[mask], minlength=v * (t + 1)).reshape(v, t + 1)
    # Predicted at taus[j] iff the point passes more than j thresholds.
    return np.cumsum(hist[:, ::-1], axis=1)[:, ::-1][:, 1:]

  tp = predicted(positive)
  fp = predicted(~positive)
  fn = positive.sum(axis=1, keepdims=True) - tp
  tn = (~positive).sum(axis=1, keepdims=True) - fp
  return metrics.scores(metrics.Confusion(tp, fp, fn, tn))["iou"]


def sweep_thresholds(scores, labels,
                     uncertain_fn: Callable[[float, float], np.ndarray],
                     taus, taus_u, *, ordered: bool = True
                     ) -> ThresholdSweep:
  """Mean IoU of both regions over a grid of thresholds; the best pair.

  Args:
    scores: `(v, m)` occupied probabilities at the labelled query points
      (sigmoid of the logit, trinary `p(occupied)`, mean over passes).
    labels: `(v, m)` ground truth, 0 free, 1 occupied, 2 uncertain.
    uncertain_fn: `(tau, tau_u) -> (v, m)` boolean uncertain mask of the
      method's rule at those thresholds, e.g.
      `lambda t, tu: gradient_rule(logits, norms, tau=t, tau_u=tu,
      axis=-1).uncertain`.
    taus: `(t,)` increasing occupancy thresholds.
    taus_u: `(u,)` increasing uncertainty thresholds.
    ordered: evaluate only pairs with `tau_u < tau` (the binary, dropout
      and VAE rules need it; the trinary one does not).

  Returns:
    The `ThresholdSweep`.
  """
  labels = np.asarray(labels)
  taus_u = _check_thresholds(taus_u, "taus_u")
  per_view = occupied_iou_curve(scores, labels, taus)
  occupied = _nanmean(per_view, axis=0)
  taus = np.asarray(taus, np.float64)
  target = labels == metrics.UNCERTAIN
  uncertain = np.full((taus.size, taus_u.size), np.nan)
  for i, tau in enumerate(taus):
    for j, tau_u in enumerate(taus_u):
      if ordered and not tau_u < tau:
        continue
      mask = np.asarray(uncertain_fn(float(tau), float(tau_u)), bool)
      if mask.shape != labels.shape:
        raise ValueError(f"uncertain_fn must return a {labels.shape} mask, "
                         f"got {mask.shape}")
      iou = metrics.scores(metrics.confusion(mask, target))["iou"]
      uncertain[i, j] = _nanmean(iou, axis=0)
  if np.isnan(occupied).all():
    raise ValueError("labels: no view has an occupied point or prediction")
  return _with_best(taus, taus_u, occupied, uncertain)


def _with_best(taus, taus_u, occupied, uncertain) -> ThresholdSweep:
  """The sweep of these curves, its best pair chosen as the paper does."""
  best = int(np.nanargmax(occupied))
  row = uncertain[best]
  best_u = float(taus_u[np.nanargmax(row)]) if not np.isnan(row).all() else (
    float("nan"))
  return ThresholdSweep(taus, taus_u, occupied, uncertain,
                        float(taus[best]), best_u)


def write_sweep_csv(path, sweep: ThresholdSweep) -> None:
  """Writes one row per pair: tau, tau_u, occupied_iou, uncertain_iou.

  Args:
    path: output CSV file, written to a temporary name and renamed.
    sweep: the result of `sweep_thresholds`.
  """
  rows = [{"tau": float(tau), "tau_u": float(tau_u),
           "occupied_iou": float(sweep.occupied_iou[i]),
           "uncertain_iou": float(sweep.uncertain_iou[i, j])}
          for i, tau in enumerate(sweep.taus)
          for j, tau_u in enumerate(sweep.taus_u)]
  report.write_csv(path, rows)


def read_sweep_csv(path) -> ThresholdSweep:
  """Reads a sweep back from the CSV `write_sweep_csv` wrote.

  Args:
    path: the CSV (`jaxsc sweep`'s OUT/sweep.csv).

  Returns:
    The `ThresholdSweep`, its best pair chosen again from the curves
    (as `sweep_thresholds` chose it).

  Raises:
    ValueError: naming the file, if it is not such a CSV (missing
      columns, values that are not numbers, a grid with holes).
  """
  import csv

  path = pathlib.Path(path)
  columns = ("tau", "tau_u", "occupied_iou", "uncertain_iou")
  try:
    with open(path, newline="") as f:
      reader = csv.DictReader(f)
      missing = set(columns) - set(reader.fieldnames or ())
      if missing:
        raise ValueError(f"{path}: not a sweep CSV, no column(s) "
                         f"{sorted(missing)}")
      rows = np.array([[float(r[c]) for c in columns] for r in reader])
  except (TypeError, ValueError) as err:
    if str(err).startswith(str(path)):
      raise
    raise ValueError(f"{path}: not a sweep CSV ({err})") from None
  if not len(rows):
    raise ValueError(f"{path}: the sweep CSV has no rows")
  taus, i = np.unique(rows[:, 0], return_inverse=True)
  taus_u, j = np.unique(rows[:, 1], return_inverse=True)
  pairs = set(zip(i.tolist(), j.tolist(), strict=True))
  if len(rows) != taus.size * taus_u.size or len(pairs) != len(rows):
    raise ValueError(f"{path}: the sweep CSV is not a full tau x tau_u grid "
                     f"({len(rows)} rows for {taus.size} x {taus_u.size})")
  occupied = np.full(taus.size, np.nan)
  occupied[i] = rows[:, 2]
  uncertain = np.full((taus.size, taus_u.size), np.nan)
  uncertain[i, j] = rows[:, 3]
  if np.isnan(occupied).all():
    raise ValueError(f"{path}: no occupied IoU is defined")
  return _with_best(taus, taus_u, occupied, uncertain)


def draw_sweep(ax, sweep: ThresholdSweep, tau: float | None = None,
               marks=None) -> None:
  """Draws a sweep's IoU curves on a matplotlib axis.

  Args:
    ax: the axis.
    sweep: the sweep.
    tau: the `tau` whose uncertain row is drawn against `tau_u` (the
      nearest swept one); default `sweep.best_tau`.
    marks: `{label: (tau, tau_u)}` chosen pairs, each marked by dotted
      lines at its thresholds (tau_u NaN: tau only); default the sweep's
      best pair, unlabelled.
  """
  tau = sweep.best_tau if tau is None else float(tau)
  if marks is None:
    marks = {"": (sweep.best_tau, sweep.best_tau_u)}
  ax.plot(sweep.taus, 100 * sweep.occupied_iou, "o-", label="occupied (tau)")
  row = sweep.uncertain_iou[int(np.argmin(np.abs(sweep.taus - tau)))]
  ax.plot(sweep.taus_u, 100 * row, "s-", color="tab:red",
          label=f"uncertain (tau_u, tau={tau:.2f})")
  for (label, (mark_tau, mark_tau_u)), style in zip(
      marks.items(), (":", "--", "-."), strict=False):
    text = f" {label}" if label else ""
    ax.axvline(mark_tau, color="tab:blue", ls=style,
               label=f"tau{text} {mark_tau:.3g}" if label else None)
    if not np.isnan(mark_tau_u):
      ax.axvline(mark_tau_u, color="tab:red", ls=style,
                 label=f"tau_u{text} {mark_tau_u:.3g}" if label else None)
  ax.set_xlabel("threshold")
  ax.set_ylabel("IoU [%]")
  ax.legend(fontsize="small")


def plot_sweep(path, sweep: ThresholdSweep) -> None:
  """Plots IoU against threshold (PNG, or the format of the suffix).

  The occupied IoU against `tau`, the uncertain IoU against `tau_u` at the
  best `tau`, the chosen thresholds marked, as the paper's Fig. "hyper".

  Args:
    path: output image, written to a temporary name and renamed.
    sweep: the result of `sweep_thresholds`.
  """
  # The object API with an explicit Agg canvas leaves pyplot's global
  # backend alone, so plotting works headless and in any process.
  from matplotlib.backends.backend_agg import FigureCanvasAgg
  from matplotlib.figure import Figure

  fig = Figure(figsize=(5, 3.5), tight_layout=True)
  FigureCanvasAgg(fig)
  draw_sweep(fig.add_subplot(), sweep)
  fmt = pathlib.Path(path).suffix.lstrip(".") or "png"
  with atomic.replacing(path) as tmp:
    fig.savefig(tmp, format=fmt)
