"""`jaxsc complete --formats`: the mesh files written, a bad format's usage
error, and `--skip_existing` judging a folder by the files it needs."""

import json
import pathlib

import completion_helpers
import jsonschema
import numpy as np
import pytest

from jaxsc.cli import complete
from jaxsc.completion.result import CompletionResult
from jaxsc.io import clouds

ARGS = ("--resolution=32", "--batch_size=4", "--nopreview", "--quiet")


def _run(*args):
  return completion_helpers.run_command(complete.run, "jaxsc complete",
                                        *args)


@pytest.fixture(scope="module")
def scan(mug_view, tmp_path_factory):
  view = mug_view(with_table=True)[1]
  path = tmp_path_factory.mktemp("in") / "scan.ply"
  clouds.write_cloud(path, view.points_cam[~view.table_mask])
  return path


def _listing(folder):
  return sorted(p.name for p in folder.iterdir())


def test_every_format_and_the_planner_files(scan, trinary_model_path,
                                            tmp_path):
  out = tmp_path / "out"
  assert _run(scan, "-o", out, "--model", trinary_model_path,
              "--formats", "ply,obj,stl,glb", *ARGS) == 0
  folder = out / "scan"
  assert _listing(folder) == sorted([
    "mesh.ply", "uncertain.ply", "mesh.obj", "uncertain.obj", "mesh.stl",
    "uncertain.stl", "scene.glb", "labels.npz", "uncertain_points.ply",
    "result.json"])
  summary = json.loads((folder / "result.json").read_text())
  assert sorted(summary["files"]) == _listing(folder)
  schema = json.loads((pathlib.Path(__file__).parents[2] / "docs"
                       / "result.schema.json").read_text())
  jsonschema.validate(summary, schema)
  loaded = CompletionResult.load(folder)
  assert loaded.labels.shape == (32, 32, 32)
  assert loaded.query(np.full((1, 3), 1e3)).labels.tolist() == [0]


def test_default_formats_are_ply_and_the_scene(scan, trinary_model_path,
                                               tmp_path):
  assert _run(scan, "-o", tmp_path, "--model", trinary_model_path,
              *ARGS) == 0
  assert _listing(tmp_path / "scan") == [
    "labels.npz", "mesh.ply", "result.json", "scene.glb", "uncertain.ply",
    "uncertain_points.ply"]


@pytest.mark.parametrize("formats", ["ply,xyz", "", "gltf"])
def test_unknown_format_is_a_usage_error(scan, trinary_model_path, tmp_path,
                                         capsys, formats):
  code = _run(scan, "-o", tmp_path / "o", "--model", trinary_model_path,
              f"--formats={formats}", *ARGS)
  assert code == 2
  err = capsys.readouterr().err
  assert err.startswith("jaxsc complete: --formats:"), err
  assert "ply,obj,off,stl,glb" in err
  assert not (tmp_path / "o" / "scan").exists()


def test_skip_existing_needs_the_files_of_these_formats(
    scan, trinary_model_path, tmp_path):
  out = tmp_path / "out"
  base = (scan, "-o", out, "--model", trinary_model_path, "--skip_existing",
          *ARGS)
  assert _run(*base, "--formats", "obj") == 0
  stamp = (out / "scan" / "result.json").stat().st_mtime_ns
  assert _run(*base, "--formats", "obj") == 0  # complete: skipped
  assert (out / "scan" / "result.json").stat().st_mtime_ns == stamp
  # Asked for STL, the OBJ-only folder is not complete: it is redone.
  assert _run(*base, "--formats", "stl") == 0
  assert (out / "scan" / "result.json").stat().st_mtime_ns != stamp
  assert "mesh.stl" in _listing(out / "scan")
  assert "mesh.obj" not in _listing(out / "scan")
