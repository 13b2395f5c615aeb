"""Named operating points: `safe` by default, `iou` on request, overrides."""

import json
import shutil

import numpy as np
import pytest

from jaxsc.completion import model as model_lib
from jaxsc.data import views
from jaxsc.io.errors import InputError
from jaxsc.shapes import mugs

_POINTS = {"iou": {"threshold": 0.5, "uncertain_threshold": 0.2},
           "safe": {"threshold": 0.5, "uncertain_threshold": 0.05,
                    "handle_recall": 0.96, "volume_ratio": 8.0}}


def _model(tmp_path, **sidecar):
  """The committed trinary weights with a sidecar of our own."""
  path = tmp_path / "m.npz"
  shutil.copy(model_lib.ASSET_DIR / "trinary.npz", path)
  path.with_suffix(".json").write_text(json.dumps(
    {"num_points": 3000, "threshold": 0.5, "uncertain_threshold": 0.2,
     **sidecar}))
  return model_lib.load_model(path)


def test_safe_is_the_default_and_iou_is_the_papers(tmp_path):
  model = _model(tmp_path, operating_points=_POINTS)
  safe = model.settings()
  assert (safe.operating_point, safe.threshold,
          safe.uncertain_threshold) == ("safe", 0.5, 0.05)
  iou = model.settings(operating_point="iou")
  assert (iou.operating_point, iou.uncertain_threshold) == ("iou", 0.2)
  custom = model.settings(uncertain_threshold=0.3)
  assert (custom.operating_point, custom.uncertain_threshold) == (
    "custom", 0.3)


def test_models_without_points_run_at_their_iou_pair(tmp_path):
  model = _model(tmp_path)
  settings = model.settings()
  assert (settings.operating_point, settings.uncertain_threshold) == (
    "iou", 0.2)
  with pytest.raises(InputError, match="no 'safe' operating point"):
    model.settings(operating_point="safe")
  with pytest.raises(ValueError, match="operating_point must be one of"):
    model.settings(operating_point="fast")


@pytest.mark.parametrize("points,match", [
  ({"safe": {"threshold": "high", "uncertain_threshold": 0.1}},
   "needs numbers"),
  ({"safe": {"threshold": 0.5, "uncertain_threshold": 1.5}},
   "uncertain_threshold must be a probability"),
  ([1, 2], "must be a JSON object")])
def test_bad_points_name_the_sidecar(tmp_path, points, match):
  model = _model(tmp_path, operating_points=points)
  with pytest.raises(InputError, match=match) as err:
    model.settings(operating_point="safe")
  assert "m.json" in str(err.value)


def test_the_safe_point_widens_the_region_and_is_recorded(tmp_path):
  model = _model(tmp_path, operating_points=_POINTS)
  view = views.synthesize_view_at(mugs.make_mug(1), np.pi, 0.6, 0.6)
  results = {point: model.complete(
    points=view.points_cam, camera_to_world=np.linalg.inv(
      view.world_to_camera), operating_point=point, resolution=32)
    for point in ("safe", "iou")}
  safe, iou = results["safe"], results["iou"]
  # trinary: uncertain where p_u >= tau_u and not occupied, so a lower
  # tau_u at the same tau can only add uncertain voxels.
  assert np.all(safe.labels[iou.labels == 2] == 2)
  assert (safe.labels == 2).sum() > (iou.labels == 2).sum()
  assert safe.summary()["thresholds"]["operating_point"] == "safe"
  assert iou.summary()["thresholds"]["uncertain_threshold"] == 0.2


@pytest.mark.parametrize("sidecar,match", [
  ({"num_points": None}, "num_points must be an integer >= 1, got None"),
  ({"num_points": "3000"}, "num_points must be an integer"),
  ({"num_samples": 1}, "num_samples must be an integer >= 2"),
  ({"gradient_of": "entropy"}, "gradient_of must be one of"),
  ({"threshold": "high"}, "threshold must be a number")])
def test_bad_sidecar_values_name_the_file(tmp_path, sidecar, match):
  with pytest.raises(InputError, match=match) as err:
    _model(tmp_path, **sidecar).settings(operating_point="iou")
  assert "m.json" in str(err.value)


def test_a_corrupt_run_config_is_an_error_not_a_default(tmp_path):
  path = tmp_path / "model_best.npz"
  shutil.copy(model_lib.ASSET_DIR / "trinary.npz", path)
  (tmp_path / "config.json").write_text('{"data": {"num_points": ')
  with pytest.raises(InputError, match="corrupt training-run config"):
    model_lib.load_model(path)
