"""Tests of `jaxsc demo`: no data, two views, outputs and metrics."""

import os
import sys
import types

import numpy as np
import pytest
import scipy.spatial

sys.path.insert(0, os.path.dirname(os.path.dirname(__file__)))

import completion_helpers  # noqa: E402

from jaxsc.cli import command, demo  # noqa: E402
from jaxsc.completion import model as model_lib  # noqa: E402
from jaxsc.geometry import cameras  # noqa: E402


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
  path = tmp_path_factory.mktemp("model") / "tiny.npz"
  return completion_helpers.write_random_model(
    path, completion_helpers.tiny_config(3), metadata={"num_points": 256})


def _run(*args):
  return completion_helpers.run_command(demo.run, "jaxsc demo", *args)


def test_demo_writes_both_views_and_prints_metrics(tmp_path, model_path,
                                                   capsys):
  code = _run("-o", tmp_path, "--model", model_path, "--resolution=32",
              "--num_queries=20000", "--nopreview", "--quiet")
  assert code == 0
  for name, _ in demo.VIEWS:
    assert sorted(p.name for p in (tmp_path / name).iterdir()) == [
      "labels.npz", "mesh.ply", "result.json", "scene.glb", "uncertain.ply",
      "uncertain_points.ply"]
  rows = {line.split()[0]: line.split()
          for line in capsys.readouterr().out.splitlines()
          if line.startswith("handle_")}
  assert rows["handle_hidden"][-1] == "ok"
  assert rows["handle_visible"][-1] == "handle_visible"
  occupied_iou = float(rows["handle_hidden"][1])
  assert 0.0 <= occupied_iou <= 1.0


def test_demo_needs_the_default_model(tmp_path, monkeypatch, capsys):
  monkeypatch.setattr(model_lib, "ASSET_DIR", tmp_path)
  assert _run("-o", tmp_path / "out") == 1
  assert "default model is not installed" in capsys.readouterr().err


def test_ground_truth_and_prediction_share_the_net_frame(model_path):
  _, shape = command.mug_with_handle(1)
  name, view, points = demo.synthesize(shape, 1)[0]
  assert name == "handle_hidden"
  result = model_lib.load_model(model_path).complete(
    points=points, camera_to_world=view.camera_to_world, resolution=32)
  to_net = demo.canonical_to_net(view, result)
  surface = cameras.apply_transform(to_net, shape.mesh.sample(20000))
  net_points = cameras.apply_transform(np.linalg.inv(result.net_to_output),
                                       result.points)
  # The noisy input lies on the mug's surface, in net units (size ~1).
  distance, _ = scipy.spatial.cKDTree(surface).query(net_points)
  assert np.median(distance) < 0.02


def test_predicted_labels_look_up_the_nearest_voxel():
  labels = np.zeros((4, 4, 4), np.uint8)
  labels[3, 0, 1] = 2
  result = types.SimpleNamespace(
    labels=labels, resolution=4,
    grid_bounds=np.array([[-1.0] * 3, [1.0] * 3]))
  points = np.array([[0.75, -0.75, -0.25], [0.0, 0.0, 0.0], [3.0, 0, 0]])
  np.testing.assert_array_equal(demo.predicted_labels(result, points),
                                [2, 0, 0])
