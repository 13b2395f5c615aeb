"""`jaxsc complete --grasps N --avoid uncertain|none`: grasps.json beside
the meshes, the grasps in scene.glb and result.json, `--skip_existing`
asking for grasps.json, and the flags' usage errors.

The model is a tiny random-weight one, so the grasps are only checked for
what the command promises of any completion (counts, frame, schema), not
for being good; tests/completion/grasps_output_test.py checks them on a
known solid.
"""

import json
import pathlib

import completion_helpers
import jsonschema
import numpy as np
import pytest

from jaxsc.cli import complete
from jaxsc.io import clouds

ARGS = ("--resolution=32", "--batch_size=4", "--nopreview", "--quiet")
SCHEMA = pathlib.Path(__file__).parents[2] / "docs" / "result.schema.json"


def _run(*args):
  return completion_helpers.run_command(complete.run, "jaxsc complete",
                                        *args)


@pytest.fixture(scope="module")
def scan(mug_view, tmp_path_factory):
  view = mug_view()[1]
  path = tmp_path_factory.mktemp("in") / "scan.ply"
  clouds.write_cloud(path, view.points_cam)
  return path


def _check_folder(folder, count, avoid):
  summary = json.loads((folder / "result.json").read_text())
  jsonschema.validate(summary, json.loads(SCHEMA.read_text()))
  data = json.loads((folder / "grasps.json").read_text())
  assert data["frame"] == "camera" and data["units"] == "m"
  assert data["avoid"] == avoid and data["requested"] == count
  assert data["table_height"] is None  # the camera frame has no "up"
  assert len(data["grasps"]) <= count
  assert summary["grasps"]["count"] == len(data["grasps"])
  assert "grasps.json" in summary["files"]
  for grasp in data["grasps"]:
    pose = np.array(grasp["pose"])
    np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3),
                               atol=1e-6)
    assert 0 < grasp["width"] <= 0.08
    assert 0 <= grasp["score"] <= 1
  return data


def test_grasps_json_and_skip_existing(scan, trinary_model_path, tmp_path):
  out = tmp_path / "out"
  base = (scan, "-o", out, "--model", trinary_model_path, "--skip_existing",
          *ARGS)
  assert _run(*base) == 0
  assert not (out / "scan" / "grasps.json").exists()
  stamp = (out / "scan" / "result.json").stat().st_mtime_ns
  # A folder without grasps.json is not complete for a run with --grasps.
  assert _run(*base, "--grasps", 6) == 0
  assert (out / "scan" / "result.json").stat().st_mtime_ns != stamp
  data = _check_folder(out / "scan", 6, "uncertain")
  assert not any(g["enters_uncertain"] for g in data["grasps"])
  stamp = (out / "scan" / "result.json").stat().st_mtime_ns
  assert _run(*base, "--grasps", 6) == 0  # complete: skipped
  assert _run(*base) == 0  # grasps are extra: still complete
  assert (out / "scan" / "result.json").stat().st_mtime_ns == stamp


def test_avoid_none_reports_the_uncertain_region(scan, trinary_model_path,
                                                 tmp_path):
  assert _run(scan, "-o", tmp_path, "--model", trinary_model_path,
              "--grasps", 40, "--avoid", "none", *ARGS) == 0
  data = _check_folder(tmp_path / "scan", 40, "none")
  assert all(isinstance(g["enters_uncertain"], bool) for g in data["grasps"])


@pytest.mark.parametrize("flag", ["--avoid=handle", "--grasps=-1"])
def test_bad_grasp_flags_are_usage_errors(scan, trinary_model_path, tmp_path,
                                          capsys, flag):
  code = _run(scan, "-o", tmp_path / "o", "--model", trinary_model_path,
              flag, *ARGS)
  assert code == 2
  assert capsys.readouterr().err.startswith("jaxsc complete:")
  assert not (tmp_path / "o" / "scan").exists()
