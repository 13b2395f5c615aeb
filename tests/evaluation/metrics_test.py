"""Metrics against hand counts and closed forms."""

import csv
import math
import os
import tempfile

import numpy as np
import pytest
import trimesh
from absl.testing import absltest

from jaxsc.evaluation import metrics, report


def _hand_view():
  """20 points: 6 occupied, 4 uncertain, 10 free, with known predictions."""
  labels = np.array([1] * 6 + [2] * 4 + [0] * 10)
  # GT occupied: 3 predicted occupied, 1 uncertain, 2 free.
  # GT uncertain: 2 predicted uncertain, 1 occupied, 1 free.
  # GT free: 1 predicted occupied, 2 uncertain, 7 free.
  pred = np.array([1, 1, 1, 2, 0, 0] + [2, 2, 1, 0] + [1, 2, 2] + [0] * 7)
  return labels, pred == 1, pred == 2


def _sphere(radius, centre=(0.0, 0.0, 0.0)):
  mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
  return trimesh.Trimesh(mesh.vertices + np.asarray(centre), mesh.faces,
                         process=False)


class VolumetricTest(absltest.TestCase):

  def test_perfect_prediction(self):
    labels = np.random.default_rng(0).choice(3, size=(3, 500))
    out = metrics.view_metrics(labels, labels == 1, labels == 2)
    for key in ("iou", "precision", "recall", "f1"):
      np.testing.assert_array_equal(out[f"occupied/{key}"], 1.0)
      np.testing.assert_array_equal(out[f"uncertain/{key}"], 1.0)
    for key in ("gcr", "gmr", "ger"):
      np.testing.assert_array_equal(out[f"considered/{key}"], 0.0)

  def test_hand_counted_confusion(self):
    out = metrics.view_metrics(*_hand_view())
    want = {"occupied/iou": 3 / 8, "occupied/precision": 3 / 5,
            "occupied/recall": 3 / 6, "occupied/f1": 6 / 11,
            "uncertain/iou": 2 / 7, "uncertain/precision": 2 / 5,
            "uncertain/recall": 2 / 4, "uncertain/f1": 4 / 9,
            "considered/gcr": 3 / 8, "considered/gmr": 1 / 4,
            "considered/ger": 3 / 10,
            "ignored/gcr": 6 / 9, "ignored/gmr": 1 / 4,
            "ignored/ger": 1 / 10}
    self.assertEqual(set(out), set(want))
    for key, value in want.items():
      self.assertAlmostEqual(float(out[key]), value, msg=key)

  def test_ger_counts_a_double_false_positive_once(self):
    labels = np.array([0, 0, 1])
    occ = np.array([True, False, True])
    risks = metrics.grasp_risks(labels, occ, np.array([True, False, False]))
    self.assertAlmostEqual(float(risks["ger"]), 1 / 2)

  def test_confusion_between_regions_is_not_a_miss(self):
    labels = np.array([1, 1, 2, 2, 0])
    occ = np.array([False, True, True, False, False])
    unc = np.array([True, False, False, True, False])
    risks = metrics.grasp_risks(labels, occ, unc)
    self.assertEqual(float(risks["gcr"]), 0.0)
    self.assertEqual(float(risks["gmr"]), 0.0)

  def test_batch_of_views_matches_one_by_one(self):
    rng = np.random.default_rng(1)
    labels = rng.choice(3, size=(4, 100))
    occ, unc = rng.random((2, 4, 100)) < 0.3
    batched = metrics.view_metrics(labels, occ, unc)
    for v in range(4):
      single = metrics.view_metrics(labels[v], occ[v], unc[v])
      for key, value in single.items():
        np.testing.assert_allclose(batched[key][v], value)

  def test_undefined_ratios_are_nan(self):
    out = metrics.region_metrics(np.zeros(5, int), np.zeros(5, bool),
                                 np.zeros(5, bool))
    self.assertTrue(math.isnan(out["uncertain/iou"]))
    self.assertTrue(math.isnan(out["uncertain/precision"]))

  def test_an_empty_prediction_counts_as_a_failure(self):
    labels = np.array([1, 1, 2, 2, 0, 0])
    none = np.zeros(6, bool)
    out = metrics.view_metrics(labels, none, none)
    for region in ("occupied", "uncertain"):
      for key in ("iou", "precision", "recall", "f1"):
        self.assertEqual(float(out[f"{region}/{key}"]), 0.0, (region, key))
    # No grasp can be trusted: the miss risk is total; all is collision.
    self.assertEqual(float(out["considered/gmr"]), 1.0)
    self.assertEqual(float(out["considered/gcr"]), 1.0)
    self.assertEqual(float(out["considered/ger"]), 0.0)
    # It enters the mean instead of being dropped.
    right = metrics.view_metrics(labels, labels == 1, labels == 2)
    means = metrics.mean_metrics([{k: float(v) for k, v in r.items()}
                                  for r in (out, right)])
    self.assertEqual(means["uncertain/precision"], 0.5)
    self.assertEqual(means["considered/gmr"], 0.5)

  def test_rejects_bad_labels_and_shapes(self):
    with pytest.raises(ValueError, match="labels"):
      metrics.view_metrics(np.array([0, 3]), np.zeros(2, bool),
                           np.zeros(2, bool))
    with pytest.raises(ValueError, match="pred_uncertain"):
      metrics.view_metrics(np.zeros(2, int), np.zeros(2, bool),
                           np.zeros(3, bool))


class ChamferTest(absltest.TestCase):

  def test_identical_meshes_give_zero(self):
    mesh = _sphere(0.4)
    self.assertEqual(metrics.chamfer_l1(mesh, mesh), 0.0)

  def test_concentric_spheres_give_the_radius_gap(self):
    # GT radius 0.5: extent 1, so CD-L1 is the gap 0.1 in GT units.
    cd = metrics.chamfer_l1(_sphere(0.6), _sphere(0.5), num_samples=20_000)
    np.testing.assert_allclose(cd, 0.1, rtol=0.02)

  def test_invariant_to_the_frame_of_both_meshes(self):
    cd = metrics.chamfer_l1(_sphere(0.6, (0.1, 0, 0)), _sphere(0.5),
                            num_samples=20_000)
    moved = metrics.chamfer_l1(_sphere(1.8, (2.3, -1, 4)),
                               _sphere(1.5, (2.0, -1, 4)),
                               num_samples=20_000)
    np.testing.assert_allclose(moved, cd, rtol=1e-6)

  def test_an_empty_side_is_a_failure_or_undefined(self):
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int))
    # An empty prediction of a true surface fails at one object size ...
    self.assertEqual(metrics.chamfer_l1(empty, _sphere(0.5)),
                     metrics.EMPTY_CHAMFER)
    # ... worse than a clearly wrong one; no true surface: undefined.
    self.assertLess(metrics.chamfer_l1(_sphere(0.2, (0.3, 0, 0)),
                                       _sphere(0.5), num_samples=5000),
                    metrics.EMPTY_CHAMFER)
    self.assertTrue(math.isnan(metrics.chamfer_l1(_sphere(0.5), empty)))
    self.assertTrue(math.isnan(metrics.chamfer_l1(empty, empty)))

  def test_region_cd_is_normalised_by_the_object(self):
    # A spherical region (radius 0.1) shifted by d inside an object of
    # size 2: a surface point at angle theta to the shift is d |cos theta|
    # from the other sphere, d / 2 on average over the sphere, so CD-L1 is
    # d / 2 / 2 object sizes (normalised by the region: d / 2 / 0.2).
    region, object_vertices = _sphere(0.1), _sphere(1.0).vertices
    self.assertEqual(metrics.chamfer_l1(region, region,
                                        reference=object_vertices), 0.0)
    for d in (0.02, 0.05, 0.1):
      moved = metrics.chamfer_l1(_sphere(0.1, (d, 0, 0)), region,
                                 num_samples=20_000,
                                 reference=object_vertices)
      np.testing.assert_allclose(moved, d / 4.0, rtol=0.1)

  def test_samples_are_uniform_on_the_surface(self):
    square = (np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]),
              np.array([[0, 1, 2], [0, 2, 3]]))
    points = metrics.sample_surface(*square, 40_000,
                                    np.random.default_rng(0))
    np.testing.assert_allclose(points[:, :2].mean(0), 0.5, atol=0.01)
    np.testing.assert_allclose(points[:, :2].var(0), 1 / 12, atol=0.003)


class ReportTest(absltest.TestCase):

  def test_summary_table_layout(self):
    results = {"trinary": {"occupied/iou": 0.7883, "uncertain/iou": 0.3105,
                           "considered/ger": 0.0283},
               "binary": {"occupied/iou": 0.79, "uncertain/iou": 0.0932,
                          "considered/ger": 0.0473,
                          "occupied/chamfer_l1": 0.0277}}
    table = report.summary_table(results)
    lines = table.splitlines()
    self.assertIn("occupied region", table)
    self.assertIn("uncertainty considered", table)
    iou = next(line for line in lines if line.startswith("IoU"))
    self.assertEqual(iou.split(), ["IoU", "↑", "78.83", "79.00*", "|",
                                   "31.05*", "9.32"])
    cd = next(line for line in lines if line.startswith("CD"))
    self.assertEqual(cd.split(), ["CD", "↓", "-", "2.77*", "|", "-", "-"])
    ger = next(line for line in lines if line.startswith("GER"))
    self.assertEqual(ger.split()[-2:], ["2.83*", "4.73"])

  def test_mean_and_csv(self):
    rows = [{"view": 0, "occupied/iou": 0.5, "uncertain/iou": math.nan},
            {"view": 1, "occupied/iou": 1.0, "uncertain/iou": 0.25}]
    means = metrics.mean_metrics(rows)
    self.assertEqual(means["occupied/iou"], 0.75)
    self.assertEqual(means["uncertain/iou"], 0.25)
    with tempfile.TemporaryDirectory() as tmp:
      path = os.path.join(tmp, "views.csv")
      report.write_csv(path, rows)
      with open(path) as f:
        back = list(csv.DictReader(f))
      self.assertEqual(os.listdir(tmp), ["views.csv"])
    self.assertEqual([float(r["occupied/iou"]) for r in back], [0.5, 1.0])
    self.assertTrue(math.isnan(float(back[0]["uncertain/iou"])))


if __name__ == "__main__":
  absltest.main()
