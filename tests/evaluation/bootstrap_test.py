"""Bootstrap intervals: coverage of the mean, shrinking, determinism."""

import math

import numpy as np
import pytest

from jaxsc.evaluation import bootstrap, views


def _rows(n, seed=0):
  rng = np.random.default_rng(seed)
  return [{"a/iou": float(v), "a/cd": float(c)}
          for v, c in zip(rng.uniform(0.2, 0.9, n), rng.gamma(2.0, 0.05, n),
                          strict=True)]


def test_intervals_hold_the_mean_and_are_seeded():
  rows = _rows(60)
  out = bootstrap.bootstrap_intervals(rows, samples=500, seed=3)
  for key in ("a/iou", "a/cd"):
    value = out[key]
    mean = np.mean([r[key] for r in rows])
    assert value.mean == pytest.approx(mean)
    assert value.lo < value.mean < value.hi and value.views == 60
    # About two standard errors either side.
    se = np.std([r[key] for r in rows], ddof=1) / math.sqrt(60)
    assert (value.hi - value.lo) == pytest.approx(2 * 1.96 * se, rel=0.25)
  assert bootstrap.bootstrap_intervals(rows, 500, seed=3) == out
  assert bootstrap.bootstrap_intervals(rows, 500, seed=4) != out


def test_intervals_shrink_with_more_views():
  widths = []
  for n in (20, 80, 320):
    value = bootstrap.bootstrap_intervals(_rows(n, seed=n), 400)["a/iou"]
    widths.append(value.hi - value.lo)
  # The standard error falls as 1 / sqrt(n): halves per fourfold views.
  assert widths[0] > widths[1] > widths[2]
  assert widths[2] / widths[0] == pytest.approx(0.25, rel=0.35)


def test_undefined_values_and_no_resampling():
  rows = [{"u/iou": math.nan, "o/iou": 0.5}, {"u/iou": 0.25, "o/iou": 1.0},
          {"u/iou": 0.75, "o/iou": 0.0}, {"o/iou": 0.5}]
  out = bootstrap.bootstrap_intervals(rows, samples=200)
  assert out["u/iou"].views == 2 and out["u/iou"].mean == 0.5
  assert out["o/iou"].views == 4
  assert 0.25 <= out["u/iou"].lo <= 0.5 <= out["u/iou"].hi <= 0.75
  off = bootstrap.bootstrap_intervals(rows, samples=0)
  assert off["o/iou"].mean == 0.5 and math.isnan(off["o/iou"].lo)
  none = bootstrap.bootstrap_intervals([{"x/iou": math.nan}] * 3, 50)
  assert math.isnan(none["x/iou"].mean) and math.isnan(none["x/iou"].hi)
  assert none["x/iou"].views == 0
  with pytest.raises(ValueError, match="samples"):
    bootstrap.bootstrap_intervals(rows, samples=-1)
  with pytest.raises(ValueError, match="confidence"):
    bootstrap.bootstrap_intervals(rows, confidence=1.0)


def test_whole_objects_are_resampled_with_groups():
  # Eight identical views per object: resampling views counts 160 draws
  # where there are 20, and the interval comes out far too narrow.
  objects = _rows(20, seed=5)
  rows = [row for row in objects for _ in range(8)]
  groups = np.repeat(np.arange(20) * 7 + 3, 8)
  by_view = bootstrap.bootstrap_intervals(rows, 1000)["a/iou"]
  by_object = bootstrap.bootstrap_intervals(rows, 1000, groups=groups)["a/iou"]
  alone = bootstrap.bootstrap_intervals(objects, 1000)["a/iou"]
  assert by_object.mean == pytest.approx(alone.mean)
  assert by_object.views == 160
  width = lambda i: i.hi - i.lo  # noqa: E731
  assert width(by_object) == pytest.approx(width(alone), rel=0.2)
  assert width(by_view) == pytest.approx(width(alone) / math.sqrt(8),
                                         rel=0.25)
  # One group per row is the plain bootstrap, draw for draw.
  assert bootstrap.bootstrap_intervals(
    objects, 300, groups=np.arange(20)) == bootstrap.bootstrap_intervals(
      objects, 300)
  with pytest.raises(ValueError, match="one cluster per row"):
    bootstrap.bootstrap_intervals(rows, 10, groups=np.arange(5))


def test_a_stratified_mean_weighs_strata_by_the_population():
  values = np.r_[np.full(18, 1.0), 0.4, 0.6]
  kinds = np.array(["mug"] * 18 + ["jug"] * 2)
  plain = bootstrap.stratified_interval(values, samples=500)
  # As sampled, the jugs are a tenth; the population's half makes them
  # pull the mean to the middle of the two kinds' means.
  assert plain.mean == pytest.approx(0.95)
  weighed = bootstrap.stratified_interval(
    values, strata=kinds, weights={"mug": 0.5, "jug": 0.5, "bowl": 0.2},
    samples=500)
  assert weighed.mean == pytest.approx(0.75) and weighed.views == 20
  # The jug stratum's two values are all it knows: it resamples those.
  assert weighed.lo == pytest.approx(0.7, abs=1e-9)
  assert weighed.hi == pytest.approx(0.8, abs=1e-9)
  # Without strata: the bootstrap of the mean, draw for draw.
  rows = _rows(40, seed=2)
  iou = np.array([r["a/iou"] for r in rows])
  same = bootstrap.stratified_interval(iou, samples=300, seed=1)
  old = bootstrap.bootstrap_intervals(rows, 300, seed=1)["a/iou"]
  assert same == pytest.approx(old)
  assert math.isnan(bootstrap.stratified_interval(
    values, strata=kinds, weights={"bowl": 1.0}).mean)


def test_evaluation_intervals_resample_the_objects_of_the_views():
  rows = [{"view": 8 * o + j, "object": o, "occupied/iou": r["a/iou"]}
          for o, r in enumerate(_rows(12, seed=9)) for j in range(8)]
  by_object = views.view_intervals(rows, 500)["occupied/iou"]
  by_view = views.view_intervals(rows, 500, by_object=False)["occupied/iou"]
  assert by_object.mean == pytest.approx(by_view.mean)
  assert (by_object.hi - by_object.lo) > 2 * (by_view.hi - by_view.lo)
  # Rows that do not name their object resample views.
  unnamed = [{k: v for k, v in row.items() if k != "object"} for row in rows]
  assert views.view_intervals(unnamed, 500)["occupied/iou"] == by_view
