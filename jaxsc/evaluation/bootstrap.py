"""Bootstrap confidence intervals of means over views.

  rows = views.evaluate_views(model, "data/mugs", split="test")
  intervals = bootstrap.bootstrap_intervals(metrics.metric_entries(rows))
  intervals["occupied/iou"]  # Interval(mean, lo, hi, views)

A table's figure is a mean over test views, so its uncertainty is that of
the views drawn: the percentile bootstrap resamples the views with
replacement (Efron and Tibshirani, "An Introduction to the Bootstrap",
1993, ch. 13) and reads the interval off the resampled means. Seeded, so
the same rows give the same intervals.

Views of one object are not independent draws (eight views of one mug
share its shape and its handle), so resampling views one by one makes the
interval too narrow. With `groups` (each row's object) whole objects are
resampled instead, every view of a drawn object with it: the cluster
bootstrap (Davison and Hinkley, "Bootstrap Methods and their Application",
1997, sec. 3.8).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np


class Interval(NamedTuple):
  """A mean over views with its bootstrap confidence interval.

  Attributes:
    mean: the mean of the defined (non-NaN) values.
    lo, hi: the interval's bounds (NaN without bootstrap or values).
    views: how many views have a defined value.
  """

  mean: float
  lo: float
  hi: float
  views: int


def bootstrap_intervals(rows: Sequence[Mapping[str, float]],
                        samples: int = 1000, seed: int = 0,
                        confidence: float = 0.95,
                        groups: Sequence | np.ndarray | None = None
                        ) -> dict[str, Interval]:
  """Means over views with percentile-bootstrap intervals.

  Views are resampled with replacement, `samples` times, the same draws
  for every metric (so intervals of one column are jointly drawn); each
  resample's mean ignores NaN as `mean_metrics` does, and the interval is
  the central `confidence` share of the resampled means. A view with NaN
  stays in the draw, so the number of defined values varies between
  resamples as it would between test sets.

  Args:
    rows: per-view metric dicts.
    samples: resamples; 0 gives the means with NaN bounds.
    seed: seeds the draws (the same seed, the same intervals).
    confidence: e.g. 0.95.
    groups: `(v,)` each row's cluster (its object, say): whole clusters are
      resampled, as many as there are; None resamples the rows themselves.

  Returns:
    `{key: Interval}` in the keys' first-seen order.
  """
  if not isinstance(samples, int | np.integer) or samples < 0:
    raise ValueError(f"samples must be an integer >= 0, got {samples!r}")
  if not 0 < confidence < 1:
    raise ValueError(f"confidence must be in (0, 1), got {confidence}")
  keys = list(dict.fromkeys(k for row in rows for k in row))
  values = np.array([[row.get(k, np.nan) for k in keys] for row in rows],
                    np.float64).reshape(len(rows), len(keys))
  defined = ~np.isnan(values)
  count = defined.sum(0)
  total = np.where(defined, values, 0.0)
  with np.errstate(invalid="ignore", divide="ignore"):
    means = total.sum(0) / count
  lo = hi = np.full(len(keys), np.nan)
  if samples and len(rows):
    total, defined = _cluster_sums(total, defined, groups)
    draws = np.random.default_rng(seed).integers(
      0, len(total), size=(samples, len(total)))
    # Sums and counts per draw, not a (samples, views, keys) array.
    with np.errstate(invalid="ignore", divide="ignore"):
      resampled = (np.stack([total[d].sum(0) for d in draws])
                   / np.stack([defined[d].sum(0) for d in draws]))
    tail = 50.0 * (1.0 - confidence)
    lo, hi = _nan_percentiles(resampled, (tail, 100.0 - tail))
  return {k: Interval(float(means[i]), float(lo[i]), float(hi[i]),
                      int(count[i])) for i, k in enumerate(keys)}


def stratified_interval(values: np.ndarray, *,
                        strata: np.ndarray | None = None,
                        weights: Mapping[str, float] | None = None,
                        groups: np.ndarray | None = None,
                        samples: int = 1000, seed: int = 0,
                        confidence: float = 0.95) -> Interval:
  """A post-stratified mean of `values` with its bootstrap interval.

  The mean is `sum_s w_s mean_s / sum_s w_s` over the strata present (a
  sample's share of a stratum need not be the population's: a validation
  split with 2 jugs in 42 handled objects under-weights the hardest kind),
  and each resample draws every stratum's clusters (`groups`, or the values
  themselves) with replacement, as many as the stratum has. Without
  `strata` or `weights` this is the plain (cluster) bootstrap of the mean.

  Args:
    values: `(v,)` floats; NaN values are left out.
    strata: `(v,)` each value's stratum (e.g. its shape kind), or None.
    weights: `{stratum: population share}`; strata present but missing
      here weigh 0; None weighs each by its share of the values.
    groups: `(v,)` each value's cluster (its object), or None.
    samples: resamples; 0 gives the mean with NaN bounds.
    seed: seeds the draws.
    confidence: the central share of the resampled means, in (0, 1).

  Returns:
    The `Interval` (`views`: the defined values).
  """
  if not 0 < confidence < 1:
    raise ValueError(f"confidence must be in (0, 1), got {confidence}")
  values = np.asarray(values, np.float64)
  keep = ~np.isnan(values)
  strata = np.zeros(len(values), int) if strata is None else np.asarray(
    strata)
  groups = np.arange(len(values)) if groups is None else np.asarray(groups)
  values, strata, groups = values[keep], strata[keep], groups[keep]
  names = list(dict.fromkeys(strata.tolist()))
  if weights is None:
    share = np.array([np.mean(strata == n) for n in names])
  else:
    share = np.array([float(weights.get(n, 0.0)) for n in names])
  if not len(values) or share.sum() <= 0:
    return Interval(math.nan, math.nan, math.nan, int(len(values)))
  share = share / share.sum()
  sums = [_cluster_sums(values[strata == n, None],
                        np.ones((int(np.sum(strata == n)), 1), bool),
                        groups[strata == n]) for n in names]

  mean = float(sum(w * t.sum() / c.sum()
                   for w, (t, c) in zip(share, sums, strict=True)))
  if not samples:
    return Interval(mean, math.nan, math.nan, int(len(values)))
  rng = np.random.default_rng(seed)
  resampled = np.zeros(samples)
  for w, (t, c) in zip(share, sums, strict=True):
    draws = rng.integers(0, len(t), size=(samples, len(t)))
    resampled += w * t[draws, 0].sum(1) / c[draws, 0].sum(1)
  tail = 50.0 * (1.0 - confidence)
  lo, hi = np.percentile(resampled, (tail, 100.0 - tail))
  return Interval(mean, float(lo), float(hi), int(len(values)))


def _cluster_sums(total: np.ndarray, defined: np.ndarray,
                  groups) -> tuple[np.ndarray, np.ndarray]:
  """`(c, k)` sums of values and of defined counts per cluster (in the
  order of first appearance); the rows themselves without `groups`."""
  if groups is None:
    return total, defined.astype(np.int64)
  groups = np.asarray(groups)
  if groups.shape != (len(total),):
    raise ValueError(f"groups must name one cluster per row: {len(total)} "
                     f"rows, groups of shape {groups.shape}")
  _, first, inverse = np.unique(groups, return_index=True,
                                return_inverse=True)
  order = np.argsort(np.argsort(first))
  inverse = order[inverse.reshape(-1)]
  sums = np.zeros((len(first), total.shape[1]))
  counts = np.zeros((len(first), total.shape[1]), np.int64)
  np.add.at(sums, inverse, total)
  np.add.at(counts, inverse, defined)
  return sums, counts


def _nan_percentiles(values: np.ndarray, qs) -> tuple[np.ndarray, ...]:
  """Percentiles over axis 0 ignoring NaN; NaN where a column has none."""
  out = np.full((len(qs), values.shape[1]), np.nan)
  some = ~np.isnan(values).all(0)
  if some.any():
    out[:, some] = np.nanpercentile(values[:, some], qs, axis=0)
  return tuple(out)
