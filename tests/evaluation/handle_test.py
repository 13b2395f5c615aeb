"""Handle coverage: the metric, the safe operating point, stored handles."""

import dataclasses

import numpy as np
import pytest

from jaxsc.data import dataset, generation, queries
from jaxsc.evaluation import metrics, sweeps
from jaxsc.shapes import vessels
from jaxsc.shapes.occupancy import OccupancyOracle


def _scene(m=400, seed=0):
  """Labels with a handle block, as the dataset stores them."""
  rng = np.random.default_rng(seed)
  labels = np.zeros(m, np.uint8)
  labels[:200] = 1                      # body and handle: occupied
  handle = np.zeros(m, bool)
  handle[150:200] = True                # 50 handle points inside the solid
  rng.shuffle(order := np.arange(m))
  return labels[order], handle[order]


def test_handle_recall_of_truth_body_and_a_known_region():
  labels, handle = _scene()
  truth = metrics.handle_coverage(labels, handle, labels == 1,
                                  np.zeros_like(handle))
  assert truth["handle/recall"] == 1.0 and truth["handle/recall_mesh"] == 1.0
  body = (labels == 1) & ~handle
  none = metrics.handle_coverage(labels, handle, body, np.zeros_like(handle))
  assert none["handle/recall"] == 0.0
  # The handle predicted uncertain, plus 50 free points: ratio 100 / 50.
  free = np.flatnonzero(labels == 0)[:50]
  region = handle.copy()
  region[free] = True
  got = metrics.handle_coverage(labels, handle, body, region)
  assert got["handle/recall"] == 1.0
  assert got["handle/recall_uncertain"] == 1.0
  assert got["handle/recall_mesh"] == 0.0
  assert got["handle/volume_ratio"] == pytest.approx(2.0)
  assert got["handle/body_ratio"] == pytest.approx(100 / 200)
  assert got["handle/true_volume_ratio"] == 0.0


def test_true_volume_ratio_counts_the_true_uncertain_region():
  labels, handle = _scene()
  # 150 free points become truly uncertain: 3 x the 50 handle points,
  # whatever is predicted.
  labels[np.flatnonzero(labels == 0)[:150]] = 2
  for region in (np.zeros_like(handle), labels == 2, labels != 1):
    got = metrics.handle_coverage(labels, handle, labels == 1, region)
    assert got["handle/true_volume_ratio"] == pytest.approx(3.0)
  exact = metrics.handle_coverage(labels, handle, labels == 1, labels == 2)
  assert exact["handle/volume_ratio"] == pytest.approx(3.0)


def test_no_handle_gives_nan_recall_and_a_body_ratio():
  labels, _ = _scene()
  got = metrics.handle_coverage(labels, np.zeros(len(labels), bool),
                                labels == 1, labels == 0)
  assert np.isnan(got["handle/recall"])
  assert got["handle/body_ratio"] == pytest.approx(200 / 200)


def _outputs(v=6, m=400):
  """Trinary rule inputs: p(uncertain) high on the handle, and noise."""
  rng = np.random.default_rng(3)
  rows = [_scene(m, seed=i) for i in range(v)]
  labels = np.stack([r[0] for r in rows])
  handle = np.stack([r[1] for r in rows])
  body = (labels == 1) & ~handle
  p_occ = np.where(body, 0.9, 0.05) + 0.02 * rng.random((v, m))
  p_unc = np.where(handle, rng.uniform(0.2, 0.7, (v, m)),
                   rng.uniform(0.0, 0.5, (v, m)))
  return sweeps.PointOutputs(
    "trinary", labels, p_occ.astype(np.float32), p_unc.astype(np.float32),
    np.zeros((v, 1), np.float32), np.full(v, m), None, handle,
    np.ones(v, bool))


def test_safe_point_meets_its_recall_at_least_volume():
  outputs = _outputs()
  taus, taus_u = (0.3, 0.5, 0.7), (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
  safe = sweeps.safe_point(outputs, taus, taus_u, target=0.95)
  assert safe.met and safe.handle_recall >= 0.95
  # Brute force: no pair that meets the target has less volume.
  for tau in taus:
    for tau_u in taus_u:
      occupied = outputs.scores() >= tau
      uncertain = outputs.uncertain(tau, tau_u) & ~occupied
      cover = metrics.handle_coverage(outputs.labels, outputs.handle,
                                      occupied, uncertain)
      if np.mean(cover["handle/recall"]) >= 0.95:
        assert np.mean(cover["handle/volume_ratio"]) >= (
          safe.volume_ratio - 1e-9)


def test_a_confident_safe_point_keeps_a_margin_over_the_target():
  outputs = _outputs()
  taus_u = (0.2, 0.24, 0.28, 0.32)
  plain = sweeps.safe_point(outputs, (0.5,), taus_u, target=0.9)
  sure = sweeps.safe_point(outputs, (0.5,), taus_u, target=0.9,
                           confidence=0.9)
  # The plain mean just meets the target (0.91); its lower bound does not.
  assert plain.met and plain.uncertain_threshold == 0.24
  assert plain.confidence == 0.0 and plain.recall_bound >= 0.9
  # With confidence it takes the next lower tau_u: more recall, bought with
  # more volume, and a bound that reaches the target.
  assert sure.met and sure.uncertain_threshold == 0.2
  assert sure.recall_bound >= 0.9 and sure.confidence == 0.9
  assert sure.handle_recall > plain.handle_recall
  assert sure.volume_ratio > plain.volume_ratio
  recalls = np.array([1.0, 0.9, 0.8, 1.0])
  assert sweeps.recall_bound(recalls, 0.0) == pytest.approx(0.925)
  assert 0.8 <= sweeps.recall_bound(recalls, 0.9) < 0.925


def test_the_safe_bound_resamples_objects_whose_views_fail_together():
  outputs = _outputs()
  recalls = np.array([1.0, 1.0, 1.0, 0.8, 0.8, 0.8])
  objects = np.array([4, 4, 4, 9, 9, 9])
  # Two objects, not six views: the bound falls to the worse object's.
  assert sweeps.recall_bound(recalls, 0.9, objects) == pytest.approx(0.8)
  assert sweeps.recall_bound(recalls, 0.9) > 0.8
  taus_u = (0.2, 0.24, 0.28, 0.32)
  known = dataclasses.replace(outputs, objects=np.array([0, 0, 1, 1, 2, 2]))
  by_object = sweeps.safe_point(known, (0.5,), taus_u, target=0.9,
                                confidence=0.9)
  by_view = sweeps.safe_point(known, (0.5,), taus_u, target=0.9,
                              confidence=0.9, by_object=False)
  assert by_object.resampled == "objects" and by_object.num_objects == 3
  assert by_view.resampled == "views" and by_view.num_objects == 3
  assert by_object.recall_bound <= by_view.recall_bound
  assert by_object.uncertain_threshold <= by_view.uncertain_threshold
  # Outputs that do not know their objects resample views.
  assert sweeps.safe_point(outputs, (0.5,), taus_u, target=0.9,
                           confidence=0.9).resampled == "views"


def test_the_safe_bound_weighs_kinds_as_the_family_has_them():
  outputs = _outputs()
  # Two of six views are jugs, whose handles the region covers less.
  kinds = np.array(["mug", "mug", "jug", "mug", "mug", "jug"])
  p_unc = np.where(kinds[:, None] == "jug", 0.5, 1.0) * outputs.second
  jugs = dataclasses.replace(outputs, second=p_unc.astype(np.float32),
                             kinds=kinds, objects=np.arange(6))
  taus_u = (0.1, 0.14, 0.18, 0.22, 0.26)
  as_sampled = sweeps.safe_point(jugs, (0.5,), taus_u, target=0.85,
                                 confidence=0.9)
  family = sweeps.safe_point(jugs, (0.5,), taus_u, target=0.85,
                             confidence=0.9,
                             kind_weights={"mug": 0.2, "jug": 0.6,
                                           "bowl": 0.2})
  assert as_sampled.kind_weights is None
  # Renormalised over the kinds the split has.
  assert family.kind_weights == pytest.approx({"jug": 0.75, "mug": 0.25})
  assert family.met and family.recall_bound >= 0.85
  # Jugs weigh three times their share of the split: a lower tau_u.
  assert family.uncertain_threshold < as_sampled.uncertain_threshold
  assert family.volume_ratio > as_sampled.volume_ratio


def test_safe_point_falls_back_to_highest_recall_and_says_so():
  outputs = _outputs()
  safe = sweeps.safe_point(outputs, (0.5,), (0.65, 0.7), target=0.95)
  assert not safe.met and safe.uncertain_threshold == 0.65


def test_no_hidden_handle_gives_no_safe_point():
  outputs = dataclasses.replace(_outputs(), hidden=np.zeros(6, bool))
  assert sweeps.safe_point(outputs) is None


def test_vessel_datasets_store_the_handle_part(tmp_path):
  config = dataset.DatasetConfig(
    num_objects=2, views_per_object=2, family="vessels",
    queries=dataclasses.replace(queries.QueryConfig(), num_uniform=4000,
                                num_surface=500))
  generation.write_dataset(str(tmp_path), config, workers=1,
                           progress=False)
  data = dataset.Dataset(str(tmp_path))
  manifest = dataset.read_manifest(str(tmp_path))
  handled = 0
  for obj, source in enumerate(manifest["sources"]):
    assert source["kind"] == "procedural_vessel"
    record = data.object(obj)
    shape = vessels.make_vessel(source["seed"], source["split"])
    assert record.meta["params"]["kind"] == shape.params["kind"]
    if shape.handle_mesh is None:
      assert record.handle is None
      continue
    inside = OccupancyOracle(shape.handle_mesh).contains(record.queries)
    np.testing.assert_array_equal(record.handle, inside & record.occupancy)
    assert record.handle.any()
    handled += 1
  assert handled


def test_coverage_tables_group_by_handle_and_kind():
  from jaxsc.evaluation import report

  rows = [{"column": "c", "handle_view": "hidden", "kind": "mug",
           "handle/recall": 1.0, "occupied/iou": 0.5},
          {"column": "c", "handle_view": "hidden", "kind": "jug",
           "handle/recall": 0.5, "occupied/iou": 0.7},
          {"column": "c", "handle_view": "none", "kind": "cup",
           "handle/recall": float("nan"), "occupied/iou": 0.9}]
  groups = report.grouped_means(rows, "handle_view")
  assert groups["hidden"]["handle/recall"] == 0.75
  assert groups["hidden"]["views"] == 2
  assert np.isnan(groups["none"]["handle/recall"])
  text = report.coverage_markdown(rows)
  assert "| c | hidden | 2 | 60.0 | - | 75.0 |" in text
  assert "| c | cup | 1 | 90.0 |" in text
