"""Tests of jaxsc.evaluation.views and .sweeps: per-view metrics, Chamfer,
threshold sweeps.

A tiny dataset (2 mugs x 4 views, every view from the side hiding the
handle, so most carry an uncertain region) and tiny random-weight ConvONets.
Random weights give blobs, so thresholds are taken from the outputs' own
quantiles to make every compared region a proper part of the points.
"""

import json

import numpy as np
import pytest
import scipy.spatial

import jaxsc
from jaxsc import completion
from jaxsc.completion import methods
from jaxsc.data import pipeline
from jaxsc.evaluation import metrics, sweeps, uncertain_truth, views
from jaxsc.meshing import marching
from jaxsc.types import PointCloud
from jaxsc.uncertainty import rules

RES = 32


@pytest.fixture(scope="module")
def root(small_dataset):
  return small_dataset


@pytest.fixture(scope="module")
def trinary(trinary_model_path):
  return jaxsc.load_model(trinary_model_path)


@pytest.fixture(scope="module")
def binary(random_model):
  # This module's own file: the sweep test stores thresholds beside it.
  return jaxsc.load_model(random_model(
    1, seed=3, metadata={"num_points": 256, "note": "kept"}))


def _elements(model, root, split="test"):
  ds = pipeline.evaluation_dataset(root, "novel_view", split,
                                   views.pipeline_config(model))
  return [ds[i] for i in range(len(ds))]


def _trinary_probs(model, element):
  """Softmax of the model at a view's queries, computed step by step."""
  fns, params = model.functions, model.params
  cloud = PointCloud(points=element["points"][None],
                     mask=element["mask"][None])
  logits = np.asarray(fns.logits(params, fns.encode(params, cloud),
                                 element["queries"][None]), np.float64)[0]
  probs = np.exp(logits - logits.max(-1, keepdims=True))
  return logits, probs / probs.sum(-1, keepdims=True)


def test_select_views_and_protocols():
  np.testing.assert_array_equal(views.select_views(10, None),
                                np.arange(10))
  np.testing.assert_array_equal(views.select_views(10, 3), [0, 4, 9])
  np.testing.assert_array_equal(views.select_views(3, 7), [0, 1, 2])
  assert views.protocol_name("instance") == "novel_instance"
  with pytest.raises(ValueError, match="protocol"):
    views.protocol_name("views")
  with pytest.raises(ValueError, match="max_views"):
    views.select_views(5, 0)


def test_view_batches_pad_clouds_and_queries(trinary, root):
  config = views.pipeline_config(trinary)
  batches = list(views.view_batches(root, "view", "test", config,
                                         batch_size=3))
  (batch,) = batches
  elements = _elements(trinary, root)
  assert [e["view"] for e in batch.elements] == [e["view"] for e in elements]
  assert batch.cloud.points.shape == (3, 256, 3)
  np.testing.assert_array_equal(batch.cloud.points[2], elements[-1]["points"])
  counts = [len(e["labels"]) for e in elements]
  assert list(batch.counts) == counts and counts[0] != counts[1]
  for i, element in enumerate(elements):
    np.testing.assert_array_equal(batch.queries[i, :counts[i]],
                                  element["queries"])
    np.testing.assert_array_equal(batch.queries[i, counts[i]:],
                                  element["queries"][-1:].repeat(
                                    max(counts) - counts[i], 0))


def test_point_metrics_are_the_trinary_rule_at_the_queries(trinary, root):
  elements = _elements(trinary, root)
  probs = [_trinary_probs(trinary, e)[1] for e in elements]
  every = np.concatenate(probs)
  tau = float(np.quantile(every[:, 1], 0.7))
  tau_u = float(np.quantile(every[:, 2], 0.7))
  rows = views.evaluate_views(
    trinary, root, split="test", threshold=tau, uncertain_threshold=tau_u,
    chamfer=False, batch_size=1)
  assert [r["view"] for r in rows] == [int(e["view"]) for e in elements]
  for row, element, p in zip(rows, elements, probs, strict=True):
    occupied = p[:, 1] >= tau
    uncertain = (p[:, 2] >= tau_u) & ~occupied
    expected = metrics.view_metrics(element["labels"], occupied, uncertain)
    assert row["num_queries"] == len(element["labels"])
    assert row["num_uncertain"] == int(np.sum(element["labels"] == 2))
    assert row["method"] == "trinary" and row["threshold"] == tau
    for key, value in expected.items():
      assert row[key] == pytest.approx(float(value), abs=2e-3,
                                       nan_ok=True), key
    assert np.isnan(row["occupied/chamfer_l1"])
  # Non-trivial regions, so the comparison above means something.
  assert 0 < rows[0]["considered/ger"] < 1
  assert any(0 < r["uncertain/recall"] < 1 for r in rows)
  means = views.mean_view_metrics(rows)
  assert "model" not in means and means["occupied/iou"] == pytest.approx(
    np.mean([r["occupied/iou"] for r in rows]))


def test_ground_truth_is_in_the_views_net_frame(trinary, root):
  truth = views.GroundTruth(root)
  for element in _elements(trinary, root):
    mesh = truth.net_mesh(element)
    labels, points = element["labels"], element["queries"]
    inside = mesh.contains(points)
    assert inside[labels == 1].mean() > 0.97
    assert inside[labels == 0].mean() < 0.03
    # The (noisy) input cloud lies on the object's surface.
    surface = metrics.sample_surface(mesh.vertices, mesh.faces, 20000,
                                     np.random.default_rng(0))
    cloud = element["points"][element["mask"]]
    distance = scipy.spatial.cKDTree(surface).query(cloud)[0]
    assert np.median(distance) < 0.02


def test_chamfer_scores_the_occupied_mesh(trinary, root):
  element = _elements(trinary, root)[0]
  _, probs = _trinary_probs(trinary, element)
  tau = float(np.quantile(probs[:, 1], 0.8))
  rows = views.evaluate_views(
    trinary, root, split="test", threshold=tau, resolution=RES,
    chamfer_samples=4000, uncertain_cells=24, max_views=1, batch_size=1)
  settings = trinary.settings(threshold=tau, resolution=RES)
  grids = trinary.region_grids(PointCloud(
    points=element["points"][None], mask=element["mask"][None]), settings)
  mesh = marching.extract_mesh(grids.occupied[0],
                               grids.fields.occupied_level, padding=1.5)
  truth = views.GroundTruth(root).net_mesh(element)
  (row,) = rows
  assert row["occupied/faces"] == len(mesh.faces) > 0
  assert row["occupied/chamfer_l1"] == pytest.approx(
    metrics.chamfer_l1(mesh, truth, num_samples=4000), rel=1e-3)
  # The uncertain region's mesh against the true one, in object sizes.
  _, uncertain = completion.region_meshes(
    grids.occupied[0], grids.uncertain[0], grids.fields, settings,
    padding=1.5)
  region = uncertain_truth.UncertainTruth(root, 24).net_mesh(element)
  assert element["status"] == "ok" and len(region.faces) > 0
  assert row["uncertain/faces"] == len(uncertain.faces)
  assert row["uncertain/chamfer_l1"] == pytest.approx(metrics.chamfer_l1(
    uncertain, region, num_samples=4000, reference=truth.vertices),
    rel=1e-3)
  assert row["num_predicted_occupied"] > 0
  # A mesh that is the ground truth scores 0 through the same normaliser.
  assert metrics.chamfer_l1(truth, truth, num_samples=4000) == 0.0


def _quantile_grid(values, qs):
  return tuple(np.unique(np.round(np.quantile(values, qs), 4)))


def test_sweep_matches_the_evaluation_at_every_pair(binary, root):
  outputs = sweeps.collect_outputs(binary, root, split="test",
                                   batch_size=2)
  assert outputs.method == "gradient" and outputs.gradient_of == "logit"
  real = np.arange(outputs.labels.shape[1])[None] < outputs.counts[:, None]
  scores = outputs.scores()
  taus = _quantile_grid(scores[real], (0.6, 0.9))
  taus_u = _quantile_grid(scores[real], (0.2, 0.4))
  sweep = sweeps.sweep_outputs(outputs, taus, taus_u)
  assert len(taus) == len(taus_u) == 2
  for i, j in ((0, 0), (1, 1)):
    tau, tau_u = taus[i], taus_u[j]
    # Padding is never predicted, whatever the thresholds.
    assert not outputs.uncertain(tau, tau_u)[~real].any()
    rows = views.evaluate_views(
      binary, root, split="test", threshold=tau, uncertain_threshold=tau_u,
      chamfer=False, batch_size=2)
    means = views.mean_view_metrics(rows)
    assert 0 < means["uncertain/iou"] < 1
    assert sweep.occupied_iou[i] == pytest.approx(means["occupied/iou"])
    assert sweep.uncertain_iou[i, j] == pytest.approx(means["uncertain/iou"])
  assert (scores[~real] < min(taus)).all()
  assert sweep.best_tau == taus[int(np.nanargmax(sweep.occupied_iou))]
  # Carving the seen-free space: the sweep and the evaluation still agree.
  carved = sweeps.collect_outputs(binary, root, split="test", batch_size=2,
                                  carve=True)
  assert carved.carved.any()
  tau, tau_u = taus[0], taus_u[0]
  assert not (carved.uncertain(tau, tau_u) & carved.carved).any()
  means = views.mean_view_metrics(views.evaluate_views(
    binary, root, split="test", threshold=tau, uncertain_threshold=tau_u,
    chamfer=False, batch_size=2, carve=True))
  assert sweeps.sweep_outputs(carved, taus, taus_u).uncertain_iou[
    0, 0] == pytest.approx(means["uncertain/iou"])


def test_trinary_sweep_applies_the_trinary_rule(trinary, root):
  outputs = sweeps.collect_outputs(trinary, root, split="test",
                                   batch_size=2)
  elements = _elements(trinary, root)
  for v, element in enumerate(elements):
    count = outputs.counts[v]
    logits, probs = _trinary_probs(trinary, element)
    np.testing.assert_allclose(outputs.scores()[v, :count], probs[:, 1],
                               atol=1e-4)
    for tau, tau_u in ((0.3, 0.4), (0.5, 0.2)):
      fast = outputs.uncertain(tau, tau_u)[v, :count]
      rule = rules.trinary_rule(logits, tau=tau, tau_u=tau_u).uncertain
      assert (fast != rule).mean() < 1e-3
      assert not outputs.uncertain(tau, tau_u)[v, count:].any()
  sweep = sweeps.sweep_outputs(outputs, taus=(0.3, 0.6),
                               taus_u=(0.2, 0.5, 0.7))
  # The trinary thresholds are independent: every pair is evaluated.
  assert not np.isnan(sweep.uncertain_iou).all(axis=0).any()


def test_gradient_sweep_keeps_the_better_gradient_and_stores_it(binary,
                                                               root):
  taus, taus_u = (0.3, 0.5, 0.7), (0.05, 0.2, 0.5)
  result = sweeps.sweep_split(binary, root, split="test", taus=taus,
                              taus_u=taus_u, batch_size=2)
  assert set(result.sweeps) == {"logit", "prob"}
  logit, prob = result.sweeps["logit"], result.sweeps["prob"]
  np.testing.assert_array_equal(logit.occupied_iou, prob.occupied_iou)
  # Pairs with tau_u >= tau are not the gradient rule's.
  assert np.isnan(logit.uncertain_iou[0, 2])
  ious = {of: sweeps.best_uncertain_iou(s)
          for of, s in result.sweeps.items()}
  better = "prob" if ious["prob"] > ious["logit"] else "logit"
  assert result.gradient_of == better and result.sweep is result.sweeps[
    better]
  assert result.num_views == 2
  # The safe pair keeps the tuned tau (a lower one swells the mesh).
  assert result.safe is not None and result.safe.threshold == result.best[0]
  path = sweeps.store_thresholds(binary, result, {"split": "test"})
  data = json.loads(path.read_text())
  assert data["note"] == "kept" and data["num_points"] == 256
  assert data["gradient_of"] == better
  assert data["tuned_on"]["split"] == "test"
  assert not list(path.parent.glob("*.tmp"))
  reloaded = jaxsc.load_model(binary.path)
  settings = reloaded.settings()
  assert (settings.threshold, settings.uncertain_threshold) == result.best
  assert reloaded.metadata["gradient_of"] == better


def test_variance_sweep_refuses_a_band_above_one_half():
  outputs = sweeps.PointOutputs(
    "dropout", np.zeros((1, 4), np.uint8), np.zeros((1, 4), np.float32),
    np.zeros((1, 4), np.float32), np.zeros((1, 1), np.float32),
    np.array([4]))
  with pytest.raises(ValueError, match="below 0.5"):
    sweeps.sweep_outputs(outputs, taus=(0.6, 0.8), taus_u=(0.2, 0.55))


def test_region_meshes_is_the_complete_path(trinary, root):
  """`region_meshes` filters only the methods the official code does."""
  settings = trinary.settings(resolution=RES)
  fields = trinary.fields(settings)
  big = np.full((RES,) * 3, -5.0, np.float32)
  big[4:8, 4:8, 4:8] = 5.0
  values = big.copy()
  values[20:22, 20:22, 20:22] = 5.0
  occupied, uncertain = completion.region_meshes(values, values, fields,
                                                 settings, padding=1.5)
  assert len(uncertain.faces) == len(occupied.faces)
  gradient = methods.region_fields(trinary.functions, "trinary", 0.5, 0.2)
  _, filtered = completion.region_meshes(
    values, values, gradient,
    completion.Settings("gradient", 0.5, 0.2, resolution=RES), padding=1.5)
  assert 0 < len(filtered.faces) < len(uncertain.faces)
  # Second path: the trinary mesh is both cubes', the filtered one is the
  # big cube's alone (the small one is under half its size).
  both = marching.extract_mesh(values, fields.uncertain_level, padding=1.5)
  alone = marching.extract_mesh(big, gradient.uncertain_level, padding=1.5)
  assert len(uncertain.faces) == len(both.faces)
  assert uncertain.volume == pytest.approx(both.volume)
  assert len(filtered.faces) == len(alone.faces)
  assert filtered.volume == pytest.approx(alone.volume)


@pytest.fixture(scope="module")
def mixed_root(tmp_path_factory):
  """Two mugs x 4 views, half drawn from each view distribution."""
  from jaxsc.data import generation, queries
  from jaxsc.data.dataset import DatasetConfig

  config = DatasetConfig(
    num_objects=2, views_per_object=4, seed=1, hidden_fraction=0.5,
    queries=queries.QueryConfig(num_uniform=300, num_surface=0))
  path = str(tmp_path_factory.mktemp("mixed"))
  generation.write_dataset(path, config, workers=1, progress=False)
  return path


def test_split_positions_tell_the_view_distributions_apart(mixed_root):
  from jaxsc.data import dataset as dataset_lib

  dataset = dataset_lib.Dataset(mixed_root)
  hidden = views.split_positions(mixed_root, "instance", "train", "hidden")
  uniform = views.split_positions(mixed_root, "instance", "train", "uniform")
  every = views.split_positions(mixed_root, "instance", "train")
  np.testing.assert_array_equal(np.sort(np.r_[hidden, uniform]), every)
  assert len(hidden) and len(uniform)
  # The stored camera angles show where each view was drawn from.
  indices = dataset.split("novel_instance", "train")
  lo, hi = np.deg2rad(dataset.config.hidden_view.azimuth_deg)
  top = np.deg2rad(dataset.config.hidden_view.elevation_deg[1])
  outside = {True: 0, False: 0}
  for positions, drawn in ((hidden, True), (uniform, False)):
    for i in indices[positions]:
      obj, j = divmod(int(i), dataset.views_per_object)
      with dataset._reader(obj) as reader:
        azimuth = reader["views/handle_azimuth"][j]
        elevation = reader["views/elevation"][j]
      outside[drawn] += not (lo <= azimuth <= hi and elevation <= top + 1e-6)
  # Hidden draws all lie in the hidden range; most uniform ones do not.
  assert outside[True] == 0 and outside[False] > len(uniform) // 2, outside
  with pytest.raises(ValueError, match="distribution"):
    views.split_positions(mixed_root, "instance", "train", "side")
