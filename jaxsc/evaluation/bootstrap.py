"""Bootstrap confidence intervals of means over views.

  rows = views.evaluate_views(model, "data/mugs", split="test")
  intervals = bootstrap.bootstrap_intervals(metrics.metric_entries(rows))
  intervals["occupied/iou"]  # Interval(mean, lo, hi, views)

A table's figure is a mean over test views, so its uncertainty is that of
the views drawn: the percentile bootstrap resamples the views with
replacement (Efron and Tibshirani, "An Introduction to the Bootstrap",
1993, ch. 13) and reads the interval off the resampled means. Seeded, so
the same rows give the same intervals.
"""

from __future__ import annotations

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
                        confidence: float = 0.95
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
    draws = np.random.default_rng(seed).integers(
      0, len(rows), size=(samples, len(rows)))
    # Sums and counts per draw, not a (samples, views, keys) array.
    with np.errstate(invalid="ignore", divide="ignore"):
      resampled = (np.stack([total[d].sum(0) for d in draws])
                   / np.stack([defined[d].sum(0) for d in draws]))
    tail = 50.0 * (1.0 - confidence)
    lo, hi = _nan_percentiles(resampled, (tail, 100.0 - tail))
  return {k: Interval(float(means[i]), float(lo[i]), float(hi[i]),
                      int(count[i])) for i, k in enumerate(keys)}


def _nan_percentiles(values: np.ndarray, qs) -> tuple[np.ndarray, ...]:
  """Percentiles over axis 0 ignoring NaN; NaN where a column has none."""
  out = np.full((len(qs), values.shape[1]), np.nan)
  some = ~np.isnan(values).all(0)
  if some.any():
    out[:, some] = np.nanpercentile(values[:, some], qs, axis=0)
  return tuple(out)
