"""The true uncertain region's mesh, rebuilt on a grid, and its CD.

The session's small dataset: its test split holds one view with a region
(a hidden handle) and one whose handle is visible.
"""

import math

import numpy as np
import pytest
import trimesh

from jaxsc.data import dataset as dataset_lib
from jaxsc.data import pipeline
from jaxsc.evaluation import metrics, uncertain_truth, views

CELLS = 32


@pytest.fixture(scope="module")
def truth(small_dataset):
  return uncertain_truth.UncertainTruth(small_dataset, cells=CELLS)


@pytest.fixture(scope="module")
def elements(small_dataset):
  config = pipeline.PipelineConfig(batch_size=1, num_points=256,
                                   trinary=True, augment=None)
  ds = pipeline.evaluation_dataset(small_dataset, "novel_view", "test",
                                   config)
  return {e["status"]: e for e in (ds[i] for i in range(len(ds)))}


def test_the_mesh_holds_the_labelled_points_in_the_net_frame(truth,
                                                              elements):
  element = elements["ok"]
  mesh = truth.net_mesh(element)
  assert len(mesh.faces) and mesh.is_watertight and mesh.volume > 0
  labels, points = element["labels"], element["queries"]
  inside = mesh.contains(points)
  # The stored labels keep a shell to the nearest body *query* (4000 here,
  # sparse), the grid to the nearest body node: a few labelled points near
  # the body fall just outside; nothing else lies inside.
  assert inside[labels == 2].mean() > 0.8
  assert inside[labels != 2].mean() < 0.01
  # Its node spacing bounds the error: half a cell of the object's size.
  region, grid, _ = truth.canonical_region(int(element["view"]))
  assert region.shape == (grid.resolution,) * 3
  assert grid.voxel_size <= 1.0 / CELLS + 1e-12


def test_a_view_without_a_region_has_no_mesh(truth, elements):
  mesh = truth.net_mesh(elements["handle_visible"])
  assert len(mesh.faces) == 0


def test_region_cd_is_zero_for_the_truth_and_grows_with_a_shift(
    truth, elements, small_dataset):
  element = elements["ok"]
  region = truth.net_mesh(element)
  solid = views.GroundTruth(small_dataset).net_mesh(element)
  extent = metrics.normalization(solid.vertices)[1]

  def cd(mesh):
    return metrics.chamfer_l1(mesh, region, num_samples=5000,
                              reference=solid.vertices)

  assert cd(region) == 0.0
  shifted = []
  for d in (0.02, 0.05, 0.1):
    moved = trimesh.Trimesh(region.vertices + [0.0, 0.0, d * extent],
                            region.faces, process=False)
    shifted.append(cd(moved))
    # Each sample moves by d object sizes: no pair is farther apart.
    assert 0 < shifted[-1] <= d
  assert shifted[0] < shifted[1] < shifted[2]
  assert shifted[2] > 0.02
  empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int))
  assert cd(empty) == metrics.EMPTY_CHAMFER
  no_region = truth.net_mesh(elements["handle_visible"])
  assert math.isnan(metrics.chamfer_l1(region, no_region,
                                       reference=solid.vertices))


def test_a_view_that_does_not_synthesise_again_is_refused(
    truth, elements, monkeypatch):
  seeds = uncertain_truth.generation.object_seeds
  monkeypatch.setattr(uncertain_truth.generation, "object_seeds",
                      lambda config, obj: (None, seeds(config, obj + 7)[1]))
  # A fresh one: the shared one may hold the view's region already.
  fresh = uncertain_truth.UncertainTruth(truth.root, cells=CELLS)
  with pytest.raises(dataset_lib.DatasetError, match="synthesise again"):
    fresh.canonical_region(int(elements["ok"]["view"]))
  with pytest.raises(ValueError, match="cells"):
    uncertain_truth.UncertainTruth(truth.root, cells=2)


def test_each_views_region_is_labelled_once(truth, elements, monkeypatch):
  view = int(elements["ok"]["view"])
  first = truth.canonical_region(view)
  # A second call must not render or label again.
  monkeypatch.setattr(uncertain_truth.generation, "random_view", None)
  again = truth.canonical_region(view)
  assert again[0] is first[0]
  monkeypatch.undo()
  small = uncertain_truth.UncertainTruth(truth.root, cells=CELLS,
                                         region_cache_size=1)
  small.canonical_region(view)
  other = int(elements["handle_visible"]["view"])
  small.canonical_region(other)
  assert list(small._regions) == [other]
