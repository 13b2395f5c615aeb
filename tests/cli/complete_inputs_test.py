"""Tests of `jaxsc complete`'s inputs as cameras and robots give them:
camera_info intrinsics, --depth_scale, --pose, --accelerometer, capture
folders with masks and colour images."""

import json

import completion_helpers
import jax
import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

import jaxsc
from jaxsc.cli import complete, complete_inputs
from jaxsc.geometry import cameras, frames
from jaxsc.io import clouds

RES = "--resolution=32"
BATCH = "--batch_size=4"
TUM = 5000.0  # TUM RGB-D depth units per metre


@pytest.fixture
def model_path(trinary_model_path):
  """The conftest's random-weight trinary model (256 input points)."""
  return trinary_model_path


@pytest.fixture
def view(table_view):
  """The conftest's mug on a table; read it, never write it."""
  return table_view


def _object_mask(view):
  mask = np.zeros(view.depth.shape, bool)
  pixels = view.pixels[~view.table_mask]
  mask[pixels[:, 1], pixels[:, 0]] = True
  return mask


def _tf(pose):
  """x y z qx qy qz qw of a 4x4 pose, as `tf2_echo` prints it."""
  return [*pose[:3, 3], *Rotation.from_matrix(pose[:3, :3]).as_quat()]


def _run(*args):
  return completion_helpers.run_command(complete.run, "jaxsc complete",
                                        *args)


def _camera_info(path, view, model="plumb_bob", coefficients=(0,) * 5):
  k = view.intrinsics
  path.write_text(
    f"image_width: {k.width}\nimage_height: {k.height}\n"
    f"camera_matrix:\n  rows: 3\n  cols: 3\n"
    f"  data: [{k.fx}, 0, {k.cx}, 0, {k.fy}, {k.cy}, 0, 0, 1]\n"
    f"distortion_model: {model}\n"
    f"distortion_coefficients:\n  rows: 1\n  cols: {len(coefficients)}\n"
    f"  data: {list(coefficients)}\n")
  return path


def test_tum_folder_with_camera_info_pose_mask_and_colour(
    tmp_path, model_path, view, capsys):
  folder = tmp_path / "in"
  folder.mkdir()
  raw = np.rint(view.depth * TUM).astype(np.uint16)
  Image.fromarray(raw).save(folder / "d.png")
  Image.fromarray(_object_mask(view).astype(np.uint8) * 255).save(
    folder / "d_mask.png")
  Image.fromarray(np.zeros((*view.depth.shape, 3), np.uint8)).save(
    folder / "rgb.png")
  info = _camera_info(tmp_path / "camera_info.yaml", view)

  # The API on the same points, at a tau that makes a proper mesh.
  points = cameras.backproject(raw / TUM, view.intrinsics,
                               _object_mask(view))[0]
  model = jaxsc.load_model(model_path)
  kwargs = dict(points=points, camera_to_world=view.camera_to_world,
                resolution=32)
  tau = float(jax.nn.sigmoid(np.quantile(
    model.complete(**kwargs).occupied_field, 0.9)))
  reference = model.complete(threshold=tau, **kwargs)

  code = _run(folder, "-o", tmp_path / "out", "--model", model_path, RES,
              BATCH, "--threshold", tau, "--nopreview", "--intrinsics",
              info, "--depth_scale", TUM, "--pose",
              *_tf(view.camera_to_world))
  assert code == 0
  err = capsys.readouterr().err
  (note,) = [line for line in err.splitlines() if line.startswith("note:")]
  assert "skipped 1 colour image(s) (rgb.png)" in note
  assert sorted(p.name for p in (tmp_path / "out").iterdir()
                if p.name != ".lock") == ["d", "summary.json"]
  summary = json.loads((tmp_path / "out" / "d" / "result.json").read_text())
  assert summary["frame"]["orientation_from"] == "extrinsic"
  # The pairing masked the table away: as many points as the object has.
  assert summary["points"]["input"] == len(points)
  np.testing.assert_allclose(summary["normalisation"]["camera_to_gravity"],
                             view.camera_to_gravity, atol=1e-6)
  mesh = trimesh.load(tmp_path / "out" / "d" / "mesh.ply")
  np.testing.assert_allclose(mesh.bounds, reference.occupied_mesh.bounds,
                             atol=1e-4)


def test_accelerometer_is_negated_gravity(tmp_path, model_path, view):
  clouds.write_cloud(tmp_path / "v.ply", view.points_cam[~view.table_mask])
  down = view.camera_to_world[2, :3]  # world z in camera coordinates: up
  reading = 9.7 * down  # an accelerometer at rest reads +g, up
  code = _run(tmp_path / "v.ply", "-o", tmp_path / "out", "--model",
              model_path, RES, BATCH, "--nopreview", "--quiet",
              "--accelerometer", *reading)
  assert code == 0
  summary = json.loads((tmp_path / "out" / "v" / "result.json").read_text())
  assert summary["frame"]["orientation_from"] == "gravity"
  np.testing.assert_allclose(
    summary["normalisation"]["camera_to_gravity"],
    frames.camera_to_gravity_from_gravity(-down), atol=1e-9)
  np.testing.assert_allclose(summary["normalisation"]["camera_to_gravity"],
                             view.camera_to_gravity, atol=1e-6)


def test_unsupported_distortion_fails_naming_file_and_model(
    tmp_path, model_path, view, capsys):
  Image.fromarray(np.rint(view.depth * 1000).astype(np.uint16)).save(
    tmp_path / "d.png")
  info = _camera_info(tmp_path / "fisheye.yaml", view, "equidistant",
                      (0.1, 0.01, 0.0, 0.0))
  code = _run(tmp_path / "d.png", "-o", tmp_path / "out", "--model",
              model_path, RES, BATCH, "--intrinsics", info)
  assert code == 1
  (line,) = [x for x in capsys.readouterr().err.splitlines()
             if x.startswith("error: ")]
  assert str(tmp_path / "d.png") in line and str(info) in line
  assert "'equidistant' is not supported" in line


@pytest.mark.parametrize("args,problem", [
  (["--pose", *[0] * 6, 1, "--extrinsic", *np.eye(4).ravel()],
   "--extrinsic and --pose"),
  (["--pose", 0, 0, 0, 0, 0, 0.1, 0.9], "--pose: the quaternion"),
  (["--pose", 0, 0, 0, 1, 1, 1, 1], "has norm 2"),
  (["--pose", 1, 2, 3], "expected 7 numbers"),
  (["--accelerometer", 0, -1, 0], "magnitude 1 m/s^2"),
  (["--accelerometer", 0, -9.8, 0, "--gravity", 0, 1, 0],
   "--gravity and --accelerometer"),
  (["--depth_scale", 0.001], "its inverse: 1000"),
  (["--depth_scale", 0], "units per metre"),
])
def test_usage_errors_exit_2(tmp_path, model_path, args, problem, capsys):
  clouds.write_cloud(tmp_path / "v.ply", np.random.default_rng(0).normal(
    size=(300, 3)) * 0.05 + (0, 0, 0.6))
  assert _run(tmp_path / "v.ply", *args, "-o", tmp_path / "o", "--model",
              model_path) == 2
  err = capsys.readouterr().err
  assert "jaxsc complete:" in err and problem in err
  assert not (tmp_path / "o").exists()


def test_folder_expansion_pairs_masks_and_notes_colour(tmp_path):
  for name in ("a.png", "b.png"):
    Image.fromarray(np.zeros((4, 4), np.uint16)).save(tmp_path / name)
  Image.fromarray(np.zeros((4, 4), np.uint8)).save(tmp_path / "a_mask.png")
  for name in ("c0.jpg", "c1.png", "c2.png", "c3.png"):
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / name)
  notes = []
  paths = complete_inputs.expand_inputs([str(tmp_path)], complete.INPUTS, notes)
  assert [p.name for p in paths] == ["a.png", "b.png"]
  assert notes == [f"{tmp_path}: skipped 4 colour image(s) (c0.jpg, c1.png, "
                   f"c2.png and 1 more): depth images are 16-bit"]
  again = complete_inputs.expand_inputs([str(tmp_path)], complete.INPUTS)
  assert again == paths
