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


def test_mask_beside_a_depth_image_is_paired(tmp_path, view):
  _write_depth(tmp_path, view)  # d.png and d_mask.png
  got = capture.load_capture(tmp_path / "d.png", intrinsics=_intrinsics(view))
  assert len(got.points) == len(_object(view))
  # An explicit mask wins over the pair.
  everything = np.full(view.depth.shape, 255, np.uint8)
  Image.fromarray(everything).save(tmp_path / "all.png")
  full = capture.load_capture(tmp_path / "d.png", intrinsics=_intrinsics(view),
                              mask=tmp_path / "all.png")
  assert len(full.points) == len(view.points_cam)
  # A cloud has no mask, so a *_mask.png beside it is no error.
  clouds.write_cloud(tmp_path / "v.ply", _object(view))
  Image.fromarray(everything).save(tmp_path / "v_mask.png")
  assert len(capture.load_capture(tmp_path / "v.ply").points) == len(
    _object(view))


def test_capture_folder_pairs_masks_and_skips_colour_images(tmp_path, view):
  _write_depth(tmp_path, view)
  Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "rgb.png")
  Image.fromarray(np.zeros((4, 4, 4), np.uint8)).save(tmp_path / "a.png")
  Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "rgb.jpg")
  clouds.write_cloud(tmp_path / "v.ply", _object(view))
  (tmp_path / "d.json").write_text("{}")
  (tmp_path / "notes.txt").write_text("not an input")
  inputs, colour = capture.folder_inputs(tmp_path)
  assert [p.name for p in inputs] == ["d.png", "v.ply"]
  assert [p.name for p in colour] == ["a.png", "rgb.jpg", "rgb.png"]
  # Given by name, a colour image fails as what it is.
  with pytest.raises(InputError, match="a colour image"):
    capture.load_capture(tmp_path / "rgb.png", intrinsics=_intrinsics(view))


@pytest.mark.parametrize("scale", [5000.0, 1000.0, 4000.0])
def test_depth_scale_sets_the_png_unit(tmp_path, view, scale):
  raw = np.rint(view.depth * scale).astype(np.uint16)
  Image.fromarray(raw).save(tmp_path / "tum.png")
  got = capture.load_capture(tmp_path / "tum.png", depth_scale=scale,
                             intrinsics=_intrinsics(view))
  assert len(got.points) == len(view.points_cam)
  assert np.abs(got.points - view.points_cam).max() < 1 / scale
  np.save(tmp_path / "raw.npy", raw.astype(np.float32))
  arrays = capture.load_capture(tmp_path / "raw.npy", depth_scale=scale,
                                intrinsics=_intrinsics(view))
  np.testing.assert_allclose(arrays.points, got.points, atol=1e-6)


def test_depth_scale_default_and_bad_values(tmp_path, view):
  _write_depth(tmp_path, view)
  kwargs = dict(intrinsics=_intrinsics(view), mask=tmp_path / "d_mask.png")
  default = capture.load_capture(tmp_path / "d.png", **kwargs)
  millimetres = capture.load_capture(tmp_path / "d.png", depth_scale=1000,
                                     **kwargs)
  np.testing.assert_array_equal(default.points, millimetres.points)
  with pytest.raises(InputError, match="its inverse: 1000") as err:
    capture.load_capture(tmp_path / "d.png", depth_scale=0.001, **kwargs)
  assert str(err.value).startswith(str(tmp_path / "d.png"))
  for bad in (0, -5, float("nan"), "x"):
    with pytest.raises(InputError, match="units per metre"):
      capture.load_capture(tmp_path / "d.png", depth_scale=bad, **kwargs)


class _Open3DCloud:
  """What `open3d.geometry.PointCloud` offers: `.points`, a sequence that
  `np.asarray` turns into `(n, 3)` (a `Vector3dVector`)."""

  def __init__(self, points):
    self.points = [tuple(p) for p in points]

  def has_points(self):
    return bool(self.points)


class _TrimeshCloud:
  """What `trimesh.PointCloud` offers: `.vertices` `(n, 3)`."""

  def __init__(self, points):
    self.vertices = np.asarray(points)


def test_point_cloud_objects_are_duck_typed(view):
  import trimesh

  from jaxsc import types
  from jaxsc.completion import prepare

  points = _object(view)
  padded = np.concatenate([points, np.full((5, 3), 1e3)])
  mask = np.arange(len(padded)) < len(points)
  for cloud in (_Open3DCloud(points), _TrimeshCloud(points),
                trimesh.PointCloud(points),
                types.PointCloud(points=padded, mask=mask)):
    got = prepare.to_capture({"points": cloud}, "m")
    np.testing.assert_allclose(got.points, points, atol=1e-12)
    assert got.kind == "cloud"
  with pytest.raises(InputError, match=r"expected an \(n, 3\)"):
    prepare.to_capture({"points": _TrimeshCloud(points[:, :2])}, "m")


def test_load_capture_is_jaxsc_io_api(tmp_path, view):
  import jaxsc.io

  clouds.write_cloud(tmp_path / "v.ply", _object(view))
  assert jaxsc.io.load_capture is capture.load_capture
  assert jaxsc.io.load_capture(tmp_path / "v.ply").kind == "cloud"
