"""Tests of jaxsc.io.capture: one input file as camera-frame metres."""

import json

import numpy as np
import pytest
from PIL import Image

from jaxsc.geometry import cameras, frames
from jaxsc.io import capture, clouds
from jaxsc.io.errors import InputError


@pytest.fixture
def view(table_view):
  """The conftest's mug on a table, under this module's short name."""
  return table_view


def _object(view):
  return view.points_cam[~view.table_mask].astype(np.float64)


def _intrinsics(view):
  k = view.intrinsics
  return [str(v) for v in (k.fx, k.fy, k.cx, k.cy)]


def _write_depth(tmp_path, view):
  mm = np.rint(view.depth * 1000).astype(np.uint16)
  Image.fromarray(mm).save(tmp_path / "d.png")
  mask = np.zeros(view.depth.shape, np.uint8)
  pixels = view.pixels[~view.table_mask]
  mask[pixels[:, 1], pixels[:, 0]] = 255
  Image.fromarray(mask).save(tmp_path / "d_mask.png")


@pytest.mark.parametrize("name", ["v.ply", "v.pcd", "v.xyz", "v.npy"])
def test_cloud_files_read_as_the_same_points(tmp_path, view, name):
  clouds.write_cloud(tmp_path / name, _object(view))
  got = capture.load_capture(tmp_path / name)
  assert got.kind == "cloud" and got.name == "v"
  np.testing.assert_allclose(got.points, _object(view), atol=1e-6)


def test_depth_png_with_mask_gives_the_object_points(tmp_path, view):
  _write_depth(tmp_path, view)
  got = capture.load_capture(tmp_path / "d.png", intrinsics=_intrinsics(view),
                             mask=tmp_path / "d_mask.png")
  assert got.kind == "depth" and got.intrinsics == view.intrinsics
  assert len(got.points) == len(_object(view))
  # Millimetre quantisation moves each point by at most 0.5 mm in depth.
  assert np.abs(got.points - _object(view)).max() < 1e-3


def test_npy_shape_decides_depth_or_cloud(tmp_path, view):
  np.save(tmp_path / "depth.npy", view.depth)
  np.save(tmp_path / "cloud.npy", _object(view))
  got = capture.load_capture(tmp_path / "depth.npy",
                             intrinsics=_intrinsics(view))
  assert got.kind == "depth" and len(got.points) == len(view.points_cam)
  assert capture.load_capture(tmp_path / "cloud.npy").kind == "cloud"


def test_units_scale_points_and_pose_translation(tmp_path, view):
  clouds.write_cloud(tmp_path / "mm.ply", _object(view) * 1000)
  pose_mm = view.camera_to_world.copy()
  pose_mm[:3, 3] *= 1000
  got = capture.load_capture(tmp_path / "mm.ply", units="mm",
                             camera_to_world=pose_mm)
  np.testing.assert_allclose(got.points, _object(view), atol=1e-6)
  np.testing.assert_allclose(got.camera_to_world, view.camera_to_world,
                             atol=1e-9)
  assert got.unit_scale == 1e-3 and got.frame_source == "extrinsic"


def test_sidecar_supplies_what_flags_do_not(tmp_path, view):
  _write_depth(tmp_path, view)
  k = view.intrinsics
  (tmp_path / "d.json").write_text(json.dumps({
    "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                   "width": k.width, "height": k.height},
    "camera_to_world": view.camera_to_world.tolist(),
    "mask": "d_mask.png"}))
  got = capture.load_capture(tmp_path / "d.png")
  assert got.frame_source == "sidecar" and not got.warnings
  assert len(got.points) == len(_object(view))
  np.testing.assert_allclose(got.camera_to_gravity, view.camera_to_gravity,
                             atol=1e-9)
  flagged = capture.load_capture(tmp_path / "d.png", gravity=[0, 1, 0])
  assert flagged.frame_source == "gravity"


def test_no_orientation_assumes_upright_and_says_so(tmp_path, view):
  clouds.write_cloud(tmp_path / "v.ply", _object(view))
  got = capture.load_capture(tmp_path / "v.ply")
  assert got.frame_source == "assumed upright"
  assert any("upright" in w for w in got.warnings)
  np.testing.assert_allclose(
    got.camera_to_gravity,
    frames.camera_to_gravity_from_gravity(frames.UPRIGHT_GRAVITY))


def test_depth_without_intrinsics(tmp_path, view):
  _write_depth(tmp_path, view)
  with pytest.raises(InputError, match="needs intrinsics") as err:
    capture.load_capture(tmp_path / "d.png")
  assert str(err.value).startswith(str(tmp_path / "d.png"))


def test_mask_of_the_wrong_size(tmp_path, view):
  _write_depth(tmp_path, view)
  Image.fromarray(np.zeros((10, 10), np.uint8)).save(tmp_path / "small.png")
  with pytest.raises(InputError, match="mask is 10x10"):
    capture.load_capture(tmp_path / "d.png", intrinsics=_intrinsics(view),
                         mask=tmp_path / "small.png")


@pytest.mark.parametrize("kwargs,problem", [
  (dict(mask="m.png"), "depth images only"),
  (dict(camera_to_world=np.eye(4), gravity=[0, 1, 0]), "not both"),
])
def test_conflicting_options(tmp_path, view, kwargs, problem):
  clouds.write_cloud(tmp_path / "v.ply", _object(view))
  with pytest.raises(InputError, match=problem):
    capture.load_capture(tmp_path / "v.ply", **kwargs)


def test_unknown_and_missing_inputs(tmp_path):
  with pytest.raises(InputError, match="unknown input format '.obj'"):
    capture.load_capture(tmp_path / "mesh.obj")
  with pytest.raises(InputError, match="no such file"):
    capture.load_capture(tmp_path / "none.ply")


def test_backprojection_matches_the_camera_model(view):
  got = capture.make_capture("depth", depth_m=view.depth,
                             intrinsics=view.intrinsics)
  expected, _ = cameras.backproject(view.depth, view.intrinsics)
  np.testing.assert_allclose(got.points, expected)
