"""Threshold sweeps against brute force, the best pair, CSV and plot."""

import csv
import os
import tempfile

import numpy as np
import pytest
from absl.testing import absltest

from jaxsc.evaluation import metrics, thresholds


def _views(seed=0, num_views=4, num_points=300):
  rng = np.random.default_rng(seed)
  labels = rng.choice(3, size=(num_views, num_points), p=[0.6, 0.3, 0.1])
  # Occupied points score about 0.7, the rest about 0.3; the uncertain
  # score is high only on uncertain points.
  occ = np.where(labels == 1, 0.7, 0.3) + rng.uniform(-0.05, 0.05,
                                                      labels.shape)
  unc = np.where(labels == 2, 0.15, 0.05) + rng.uniform(-0.01, 0.01,
                                                        labels.shape)
  return labels, occ, unc


class OccupiedCurveTest(absltest.TestCase):

  def test_matches_brute_force(self):
    rng = np.random.default_rng(1)
    labels = rng.choice(3, size=(5, 200))
    scores = rng.random((5, 200))
    taus = np.linspace(0.05, 0.95, 19)
    curve = thresholds.occupied_iou_curve(scores, labels, taus)
    for j, tau in enumerate(taus):
      want = metrics.scores(metrics.confusion(scores >= tau,
                                              labels == 1))["iou"]
      np.testing.assert_allclose(curve[:, j], want, rtol=1e-12)

  def test_rejects_unsorted_thresholds(self):
    with pytest.raises(ValueError, match="increasing"):
      thresholds.occupied_iou_curve(np.zeros((1, 3)), np.zeros((1, 3)),
                                    [0.5, 0.2])


class SweepTest(absltest.TestCase):

  def setUp(self):
    super().setUp()
    self.labels, self.occ, self.unc = _views()
    self.calls = []

    def uncertain_fn(tau, tau_u):
      self.calls.append((tau, tau_u))
      return (self.unc >= tau_u) & (self.occ < tau)

    self.sweep = thresholds.sweep_thresholds(
      self.occ, self.labels, uncertain_fn, taus=[0.2, 0.5, 0.8],
      taus_u=[0.03, 0.1, 0.3, 0.6])

  def test_best_pair_separates_the_classes(self):
    self.assertEqual(self.sweep.best_tau, 0.5)
    self.assertEqual(self.sweep.best_tau_u, 0.1)
    self.assertAlmostEqual(self.sweep.occupied_iou[1], 1.0)
    self.assertAlmostEqual(self.sweep.uncertain_iou[1, 1], 1.0)

  def test_only_ordered_pairs_are_evaluated(self):
    self.assertNotIn((0.2, 0.3), self.calls)
    self.assertLen(self.calls, 2 + 3 + 4)
    self.assertTrue(np.isnan(self.sweep.uncertain_iou[0, 2:]).all())

  def test_writes_csv_and_plot(self):
    with tempfile.TemporaryDirectory() as tmp:
      csv_path = os.path.join(tmp, "sweep.csv")
      png_path = os.path.join(tmp, "sweep.png")
      thresholds.write_sweep_csv(csv_path, self.sweep)
      thresholds.plot_sweep(png_path, self.sweep)
      with open(csv_path) as f:
        rows = list(csv.DictReader(f))
      self.assertLen(rows, 12)
      best = [r for r in rows if (r["tau"], r["tau_u"]) == ("0.5", "0.1")]
      self.assertAlmostEqual(float(best[0]["uncertain_iou"]), 1.0)
      with open(png_path, "rb") as f:
        self.assertEqual(f.read(8), b"\x89PNG\r\n\x1a\n")
      self.assertCountEqual(os.listdir(tmp), ["sweep.csv", "sweep.png"])

  def test_rejects_wrong_mask_shape(self):
    with pytest.raises(ValueError, match="uncertain_fn"):
      thresholds.sweep_thresholds(self.occ, self.labels,
                                  lambda t, tu: np.zeros(3, bool), [0.5],
                                  [0.1])


if __name__ == "__main__":
  absltest.main()
