"""Tests of `jaxsc complete`, run in-process: formats, errors, exit codes."""

import json
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest
import trimesh
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.dirname(__file__)))

import completion_helpers  # noqa: E402

import jaxsc  # noqa: E402
from jaxsc.cli import complete, complete_inputs  # noqa: E402
from jaxsc.geometry import cameras  # noqa: E402
from jaxsc.io import clouds  # noqa: E402

RES = "--resolution=32"
# One batch size for every run, so the runs share one compiled encoder.
BATCH = "--batch_size=4"


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
  path = tmp_path_factory.mktemp("model") / "tiny.npz"
  return completion_helpers.write_random_model(
    path, completion_helpers.tiny_config(3), metadata={"num_points": 256})


@pytest.fixture(scope="module")
def view():
  return completion_helpers.mug_view(with_table=True)[1]


def _object_mask(view):
  mask = np.zeros(view.depth.shape, bool)
  pixels = view.pixels[~view.table_mask]
  mask[pixels[:, 1], pixels[:, 0]] = True
  return mask


@pytest.fixture(scope="module")
def points(view):
  """The object's points from the depth in whole millimetres, so a 16-bit
  PNG holds exactly the points every other format holds."""
  depth = (np.rint(view.depth * 1000) / 1000).astype(np.float32)
  return cameras.backproject(depth, view.intrinsics, _object_mask(view))[0]


@pytest.fixture(scope="module")
def reference(model_path, view, points):
  """The API's result for the view, at a tau where its occupied region is a
  proper part of the cube."""
  model = jaxsc.load_model(model_path)
  kwargs = dict(points=points, camera_to_world=view.camera_to_world,
                resolution=32)
  tau = float(jax.nn.sigmoid(np.quantile(
    model.complete(**kwargs).occupied_field, 0.9)))
  return model.complete(threshold=tau, **kwargs)


def _run(*args):
  return completion_helpers.run_command(complete.run, "jaxsc complete",
                                        *args)


def _sidecar(path, view, **extra):
  data = {"camera_to_world": view.camera_to_world.tolist(), **extra}
  path.with_suffix(".json").write_text(json.dumps(data))


def _write_inputs(folder, view, points):
  """The view as PLY, PCD, 16-bit PNG + mask, and NPY, with sidecars."""
  folder.mkdir()
  for name in ("v_ply.ply", "v_pcd.pcd", "v_npy.npy"):
    clouds.write_cloud(folder / name, points)
    _sidecar(folder / name, view)
  Image.fromarray(np.rint(view.depth * 1000).astype(np.uint16)).save(
    folder / "v_png.png")
  Image.fromarray(_object_mask(view).astype(np.uint8)).save(
    folder / "v_png_mask.png")
  k = view.intrinsics
  _sidecar(folder / "v_png.png", view, mask="v_png_mask.png", intrinsics={
    "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width,
    "height": k.height})


def _iou(a: trimesh.Trimesh, b: trimesh.Trimesh, rng) -> float:
  lo = np.minimum(a.bounds[0], b.bounds[0])
  hi = np.maximum(a.bounds[1], b.bounds[1])
  points = rng.uniform(lo, hi, (20000, 3))
  inside_a, inside_b = a.contains(points), b.contains(points)
  return (inside_a & inside_b).sum() / (inside_a | inside_b).sum()


def test_every_format_gives_the_api_result(tmp_path, model_path, view,
                                           points, reference):
  _write_inputs(tmp_path / "in", view, points)
  code = _run(tmp_path / "in", "-o", tmp_path / "out", "--model", model_path,
              RES, "--threshold", reference.threshold, BATCH,
              "--nopreview", "--quiet")
  assert code == 0
  rng = np.random.default_rng(0)
  assert len(reference.occupied_mesh.faces) > 100
  for name in ("v_ply", "v_pcd", "v_png", "v_npy"):
    folder = tmp_path / "out" / name
    mesh = trimesh.load(folder / "mesh.ply")
    summary = json.loads((folder / "result.json").read_text())
    assert summary["frame"]["orientation_from"] == "sidecar"
    assert summary["model"]["id"] == reference.model["id"]
    assert summary["thresholds"]["threshold"] == pytest.approx(
      reference.threshold)
    assert _iou(mesh, reference.occupied_mesh, rng) > 0.99, name


def test_outputs_and_the_upright_assumption(tmp_path, model_path, view,
                                            capsys):
  clouds.write_cloud(tmp_path / "scan.ply", view.points_cam[~view.table_mask])
  code = _run(tmp_path / "scan.ply", "-o", tmp_path / "out", "--model",
              model_path, RES, BATCH, "--frame", "world")
  assert code == 0
  folder = tmp_path / "out" / "scan"
  assert sorted(p.name for p in folder.iterdir()) == [
    "labels.npz", "mesh.ply", "preview.png", "result.json", "scene.glb",
    "uncertain.ply", "uncertain_points.ply"]
  summary = json.loads((folder / "result.json").read_text())
  assert summary["frame"]["output"] == "gravity-aligned"
  assert any("assumed an upright camera" in w for w in summary["warnings"])
  assert "assumed an upright camera" in capsys.readouterr().err
  scene = trimesh.load(folder / "scene.glb")
  assert "points" in scene.geometry


# What a `jaxsc complete` process must never import: trimesh with the
# scipy and networkx it brings is most of a second of a warm start.
_HEAVY = ("trimesh", "scipy.sparse", "scipy.spatial", "networkx")


def test_a_completing_process_imports_no_trimesh_or_scipy(tmp_path,
                                                          model_path, view):
  clouds.write_cloud(tmp_path / "scan.ply", view.points_cam)
  code = ("import sys; from jaxsc.cli import main; sys.argv = ['jaxsc', "
          f"'complete', {str(tmp_path / 'scan.ply')!r}, '-o', "
          f"{str(tmp_path / 'out')!r}, '--model', {str(model_path)!r}, "
          f"{RES!r}, '--quiet']\n"
          "try:\n  main.run()\nexcept SystemExit as e:\n  assert not e.code\n"
          f"print([m for m in {_HEAVY!r} if m in sys.modules])")
  env = dict(os.environ, JAX_PLATFORMS="cpu", JAXSC_COMPILATION_CACHE="off",
             JAX_DISABLE_MOST_OPTIMIZATIONS="1")
  out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                       capture_output=True, text=True, timeout=300)
  assert out.stdout.strip().splitlines()[-1] == "[]", out.stderr
  folder = tmp_path / "out" / "scan"
  assert (folder / "preview.png").is_file()
  scene = trimesh.load(folder / "scene.glb")
  assert {"occupied", "points"} <= set(scene.geometry)
  mesh = trimesh.load(folder / "mesh.ply", process=False)
  assert len(mesh.faces) > 0 and mesh.is_watertight


def test_vector_flags_and_units(tmp_path, model_path, view):
  points = view.points_cam[~view.table_mask] * 1000
  clouds.write_cloud(tmp_path / "mm.xyz", points)
  pose = view.camera_to_world.copy()
  pose[:3, 3] *= 1000
  code = _run(tmp_path / "mm.xyz", "-o", tmp_path / "out", "--model",
              model_path, RES, BATCH, "--units", "mm", "--extrinsic",
              *pose.ravel(), "--nopreview", "--quiet")
  assert code == 0
  summary = json.loads((tmp_path / "out" / "mm" / "result.json").read_text())
  assert summary["frame"]["orientation_from"] == "extrinsic"
  assert summary["volumes"]["unit"] == "mm^3"
  vertices = trimesh.load(tmp_path / "out" / "mm" / "mesh.ply").vertices
  # Output in the input's millimetres: near the cloud, not 1000x off.
  assert np.abs(vertices.mean(0) - points.mean(0)).max() < 200


def test_bad_inputs_fail_one_by_one(tmp_path, model_path, view, capsys):
  good = view.points_cam[~view.table_mask]
  clouds.write_cloud(tmp_path / "good.ply", good)
  (tmp_path / "mesh.obj").write_text("v 0 0 0\n")
  (tmp_path / "corrupt.pcd").write_text("VERSION .7\nFIELDS x y z\n")
  clouds.write_cloud(tmp_path / "empty.ply", np.zeros((0, 3)))
  nan = good.copy()
  nan[::2] = np.nan
  clouds.write_cloud(tmp_path / "some_nan.ply", nan)
  clouds.write_cloud(tmp_path / "all_nan.ply", np.full((300, 3), np.nan))
  clouds.write_cloud(tmp_path / "in_mm.ply", good * 1000)
  Image.fromarray(np.rint(view.depth * 1000).astype(np.uint16)).save(
    tmp_path / "depth.png")
  Image.fromarray(np.rint(view.depth * 1000).astype(np.uint16)).save(
    tmp_path / "masked.png")
  Image.fromarray(np.ones((5, 5), np.uint8)).save(tmp_path / "small.png")
  _sidecar(tmp_path / "masked.png", view, mask="small.png",
           intrinsics={"fx": 500, "fy": 500, "cx": 320, "cy": 240})
  expected = {
    "missing.ply": "no such file", "mesh.obj": "unknown input format",
    "corrupt.pcd": "corrupt header", "empty.ply": "is empty",
    "all_nan.ply": "only 0 finite points", "in_mm.ply": "--units mm",
    "depth.png": "needs intrinsics", "masked.png": "mask is 5x5"}
  code = _run(*(tmp_path / n for n in ["good.ply", "some_nan.ply",
                                       *expected]),
              "-o", tmp_path / "out", "--model", model_path, RES, BATCH,
              "--nopreview")
  assert code == 1
  err = capsys.readouterr().err
  lines = [line for line in err.splitlines() if line.startswith("error: ")]
  assert len(lines) == len(expected)
  for name, problem in expected.items():
    (line,) = [x for x in lines if x.startswith(f"error: {tmp_path / name}")]
    assert problem in line, line
  assert "dropped" in err and "some_nan.ply" in err
  # .lock: the run's hold on the folder (atomic.exclusive).
  assert sorted(p.name for p in (tmp_path / "out").iterdir()
                if p.name != ".lock") == ["good", "some_nan", "summary.json"]
  summary = json.loads((tmp_path / "out" / "summary.json").read_text())
  assert (summary["inputs"], summary["done"], summary["failed"]) == (
    2 + len(expected), 2, len(expected))
  views = {view["name"]: view for view in summary["views"]}
  assert views["good"] == {"name": "good", "status": "done",
                           "input": str(tmp_path / "good.ply")}
  for name, problem in expected.items():
    assert problem in views[pathlib.Path(name).stem]["error"]


def test_model_errors(tmp_path, model_path, view, capsys):
  clouds.write_cloud(tmp_path / "v.ply", view.points_cam[~view.table_mask])
  assert _run(tmp_path / "v.ply", "-o", tmp_path / "o", "--model",
              tmp_path / "none.npz") == 1
  assert "no such model file" in capsys.readouterr().err
  (tmp_path / "bad.npz").write_bytes(b"PK garbage")
  assert _run(tmp_path / "v.ply", "-o", tmp_path / "o", "--model",
              tmp_path / "bad.npz") == 1
  assert "not a readable jaxsc params file" in capsys.readouterr().err
  assert _run(tmp_path / "v.ply", "-o", tmp_path / "o", "--model",
              model_path, "--method", "gradient") == 1
  assert "needs a binary ConvONet" in capsys.readouterr().err


@pytest.mark.parametrize("args", [
  [],
  ["v.ply", "--resolution=48"],
  ["v.ply", "--no_such_flag"],
  ["v.ply", "w.ply", "--mask", "m.png"],
  ["v.ply", "--threshold", "1.5"],
  ["v.ply", "--crop", "1", "2", "3"],
])
def test_usage_errors_exit_2(tmp_path, model_path, args, capsys):
  args = [tmp_path / a if a.endswith(".ply") else a for a in args]
  assert _run(*args, "-o", tmp_path / "o", "--model", model_path) == 2
  assert "jaxsc complete:" in capsys.readouterr().err


def test_vector_flag_joining():
  argv = ["p", "--intrinsics", "1", "-2.5", "3e2", "4", "in.ply",
          "--gravity=0,1,0", "--extrinsic", "pose.json"]
  assert complete.command.join_vector_flags(argv, complete.VECTOR_FLAGS) == [
    "p", "--intrinsics=1,-2.5,3e2,4", "in.ply", "--gravity=0,1,0",
    "--extrinsic", "pose.json"]
  assert complete_inputs.split_values("1,2 3") == ["1", "2", "3"]
  assert complete_inputs.split_values("k.json") == ["k.json"]


def test_output_names_never_collide():
  paths = [pathlib.Path(p) for p in ("a.ply", "a.pcd", "a_2.ply", "b.ply",
                                     "x/a.npy")]
  names = complete_inputs.output_names(paths)
  assert names == ["a", "a_3", "a_2", "b", "a_4"]
  assert len(set(names)) == len(names)


def test_view_serves_the_first_completed_result(tmp_path, model_path, view,
                                                monkeypatch, capsys):
  from jaxsc.cli import view as view_cli

  served = []
  monkeypatch.setattr(view_cli, "serve",
                      lambda folder, **_: served.append(folder) or 0)
  cloud = view.points_cam[~view.table_mask]
  clouds.write_cloud(tmp_path / "b.ply", cloud)
  clouds.write_cloud(tmp_path / "c.ply", cloud)
  out = tmp_path / "out"
  code = _run(tmp_path / "a.ply", tmp_path / "b.ply", tmp_path / "c.ply",
              "-o", out, "--model", model_path, RES, BATCH, "--nopreview",
              "--view", "--carve")
  assert code == 1  # a.ply is missing; b and c completed
  assert served == [out / "b"]
  assert "showing b; the others: jaxsc view" in capsys.readouterr().out
  served.clear()
  assert _run(tmp_path / "a.ply", "-o", out, "--model", model_path, RES,
              "--view") == 1
  assert not served
  assert "--view: no input completed" in capsys.readouterr().err
  assert _run("--watch", tmp_path, "-o", out, "--model", model_path,
              "--view") == 2
