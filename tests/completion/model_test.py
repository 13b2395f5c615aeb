"""Tests of jaxsc.completion.model: models by name or path, complete_many.

The model is a tiny random-weight ConvONet: its meshes are blobs, so the
tests assert on frames, grids and fields, with thresholds taken from the
fields' own quantiles so that every region compared is non-trivial.
"""

import dataclasses
import io
import threading
import time
import zipfile

import jax
import numpy as np
import pytest
import scipy.spatial

import jaxsc
from jaxsc.completion import grids, preprocess
from jaxsc.completion import model as model_lib
from jaxsc.geometry import cameras
from jaxsc.io.errors import InputError
from jaxsc.meshing import components
from jaxsc.types import PointCloud

RES = 32


@pytest.fixture(scope="module")
def model(trinary_model_path):
  return jaxsc.load_model(trinary_model_path)


@pytest.fixture(scope="module")
def view(mug_view):
  return mug_view()[1]


@pytest.fixture(scope="module")
def first(model, view):
  return model.complete(points=view.points_cam,
                        camera_to_world=view.camera_to_world, resolution=RES)


def _tau(result, quantile=0.9):
  return float(jax.nn.sigmoid(np.quantile(result.occupied_field, quantile)))


def test_load_model_reads_metadata_and_caches(model, trinary_model_path):
  assert model.num_points == 256 and model.default_method == "trinary"
  assert jaxsc.load_model(str(trinary_model_path)) is model
  assert model.id.startswith("tiny:")


def test_names_resolve_to_assets(monkeypatch, tmp_path, trinary_model_path):
  monkeypatch.setattr(model_lib, "ASSET_DIR", tmp_path)
  with pytest.raises(InputError, match="default model is not installed"):
    jaxsc.load_model("binary")
  (tmp_path / "trinary.npz").write_bytes(trinary_model_path.read_bytes())
  loaded = jaxsc.load_model("trinary")
  assert loaded.name == "trinary" and loaded.num_points == 3000


class _Boom:
  """Unpickling it would create `marker`: proof that code ran."""

  def __init__(self, marker):
    self.marker = str(marker)

  def __reduce__(self):
    return (open, (self.marker, "w"))


def test_bad_model_files_fail_clearly_and_run_no_code(tmp_path,
                                                      trinary_model_path):
  model_path, marker = trinary_model_path, tmp_path / "pickle_ran"
  with pytest.raises(InputError, match="no such model file"):
    jaxsc.load_model(tmp_path / "none.npz")
  (tmp_path / "junk.npz").write_bytes(b"not a zip")
  with pytest.raises(InputError, match="not a readable jaxsc params file"):
    jaxsc.load_model(tmp_path / "junk.npz")
  with zipfile.ZipFile(model_path) as src, zipfile.ZipFile(
      tmp_path / "cut.npz", "w") as dst:
    for item in src.namelist()[1:]:
      dst.writestr(item, src.read(item))
  with pytest.raises(InputError, match="do not match"):
    jaxsc.load_model(tmp_path / "cut.npz")
  with zipfile.ZipFile(model_path) as src, zipfile.ZipFile(
      tmp_path / "evil.npz", "w") as dst:
    for item in src.namelist():
      dst.writestr(item, src.read(item))
    evil = io.BytesIO()
    np.lib.format.write_array(evil, np.array([_Boom(marker)], object),
                              allow_pickle=True)
    dst.writestr("evil.npy", evil.getvalue())
  with pytest.raises(InputError):
    jaxsc.load_model(tmp_path / "evil.npz")
  assert not marker.exists()


def test_result_is_in_the_input_frame(first, view):
  # No cleanup asked: every input point is kept and maps back exactly.
  np.testing.assert_allclose(first.points, view.points_cam, atol=1e-6)
  to_net = np.linalg.inv(first.net_to_output)
  extent = np.ptp(cameras.apply_transform(to_net, first.points), axis=0)
  # The net frame scales the model's 256 kept points to unit extent.
  assert 1.0 - 1e-6 <= extent.max() < 1.1
  assert first.frame == "camera" and first.frame_source == "extrinsic"
  assert first.labels.shape == (RES,) * 3
  assert first.counts["used"] == 256 and first.counts["input"] == len(
    view.points_cam)
  occupied = first.occupied_field >= np.log(
    first.threshold / (1 - first.threshold))
  np.testing.assert_array_equal(first.labels == 1, occupied)
  assert len(first.uncertain_points) == int((first.labels == 2).sum())


def test_rigid_motion_of_the_input_moves_the_meshes(model, view, first):
  tau = _tau(first)
  a = model.complete(points=view.points_cam,
                     camera_to_world=view.camera_to_world, resolution=RES,
                     threshold=tau)
  # A pitch about the camera's (level) x axis keeps the camera's azimuth,
  # so the gravity-aligned input is the same; a translation is free.
  c, s = np.cos(0.3), np.sin(0.3)
  motion = np.array([[1, 0, 0, 0.05], [0, c, -s, -0.02], [0, s, c, 0.1],
                     [0, 0, 0, 1.0]])
  b = model.complete(points=cameras.apply_transform(motion, view.points_cam),
                     camera_to_world=view.camera_to_world @ np.linalg.inv(
                       motion), resolution=RES, threshold=tau)
  assert 0.02 < np.mean(a.labels == 1) < 0.5
  assert np.mean(a.labels == b.labels) > 0.999
  moved = cameras.apply_transform(motion, a.occupied_mesh.vertices)
  distance, _ = scipy.spatial.cKDTree(b.occupied_mesh.vertices).query(moved)
  assert distance.max() < 1e-4
  np.testing.assert_allclose(b.net_to_output, motion @ a.net_to_output,
                             atol=1e-6)


def test_world_frame_and_units(model, view, first):
  world = model.complete(points=view.points_cam * 1000, units="mm",
                         camera_to_world=_mm(view.camera_to_world),
                         frame="world", resolution=RES)
  expected = cameras.apply_transform(view.camera_to_world, view.points_cam)
  np.testing.assert_allclose(world.points, expected * 1000, atol=1e-3)
  assert world.frame == "world" and world.units == "mm"
  np.testing.assert_allclose(world.occupied_field, first.occupied_field,
                             atol=1e-4)
  assert world.volumes["occupied"] == pytest.approx(
    first.volumes["occupied"] * 1e9, rel=1e-3)


def _mm(pose):
  pose = pose.copy()
  pose[:3, 3] *= 1000
  return pose


def test_depth_input_equals_its_points(model, view, first):
  depth = model.complete(depth=view.depth, intrinsics=view.intrinsics,
                         camera_to_world=view.camera_to_world,
                         resolution=RES)
  np.testing.assert_allclose(depth.occupied_field, first.occupied_field,
                             atol=1e-5)


def test_batches_match_single_views_and_compile_once(model, view, first,
                                                     mug_view):
  _, other = mug_view(np.pi / 2)
  items = [{"points": view.points_cam,
            "camera_to_world": view.camera_to_world},
           {"points": other.points_cam,
            "camera_to_world": other.camera_to_world},
           {"points": np.full((10, 3), np.nan)}]
  results = model.complete_many(items, batch_size=2, resolution=RES,
                                return_errors=True)
  np.testing.assert_allclose(results[0].occupied_field, first.occupied_field,
                             atol=1e-5)
  assert isinstance(results[2], InputError)
  assert "only 0 finite points" in str(results[2])
  fields = model.fields(model.settings(resolution=RES))
  before = fields.occupied._cache_size()
  model.complete_many(items[:2] * 2, batch_size=2, resolution=RES)
  assert fields.occupied._cache_size() == before


def test_meshing_overlaps_the_next_batchs_fields(model, view, first,
                                                 monkeypatch):
  events = []
  fields_of, mesh = model_lib.Model.region_grids, model_lib.Model._result

  def timed_fields(self, *args, **kwargs):
    events.append(("fields", threading.current_thread().name,
                   time.perf_counter()))
    return fields_of(self, *args, **kwargs)

  def slow_mesh(self, *args, **kwargs):
    start = time.perf_counter()
    time.sleep(0.3)
    out = mesh(self, *args, **kwargs)
    events.append(("mesh", threading.current_thread().name, start,
                   time.perf_counter()))
    return out

  monkeypatch.setattr(model_lib.Model, "region_grids", timed_fields)
  monkeypatch.setattr(model_lib.Model, "_result", slow_mesh)
  items = [{"points": view.points_cam,
            "camera_to_world": view.camera_to_world}] * 3
  results = model.complete_many(items, batch_size=1, resolution=RES)
  for result in results:
    np.testing.assert_array_equal(result.labels, first.labels)
    np.testing.assert_array_equal(result.occupied_mesh.faces,
                                  first.occupied_mesh.faces)
  fields = [e for e in events if e[0] == "fields"]
  meshes = [e for e in events if e[0] == "mesh"]
  assert len(fields) == len(meshes) == 3
  assert all(name == threading.current_thread().name
             for _, name, _ in fields)
  assert all(name.startswith("jaxsc-meshing") for _, name, *_ in meshes)
  # Batch 2's fields began while batch 1 was still being meshed.
  assert fields[1][2] < meshes[0][3]
  calls = []

  def failing_mesh(self, *args, **kwargs):
    calls.append(1)
    if len(calls) == 2:
      raise RuntimeError("meshing failed")
    return mesh(self, *args, **kwargs)

  monkeypatch.setattr(model_lib.Model, "_result", failing_mesh)
  with pytest.raises(RuntimeError, match="meshing failed"):
    model.complete_many(items, batch_size=1, resolution=RES)


def test_batch_size_defaults_to_the_backend_and_the_views():
  assert model_lib.default_batch_size("cpu") == 1
  assert model_lib.default_batch_size("gpu") == 16
  assert model_lib.default_batch_size("gpu", views=3) == 3
  assert model_lib.default_batch_size("gpu", views=40) == 16
  assert model_lib.default_batch_size("cpu", views=0) == 1


def test_default_batch_never_pads_past_the_inputs(model, view, monkeypatch):
  sizes = []
  fields = model_lib.Model._batch_fields

  def recording(self, views, settings, batch_size):
    sizes.append(batch_size)
    return fields(self, views, settings, batch_size)

  monkeypatch.setattr(model_lib.Model, "_batch_fields", recording)
  # As on an accelerator: a batch of 16 by default.
  monkeypatch.setattr(model_lib, "default_batch_size",
                      lambda backend=None, views=None: min(16, views or 16))
  item = {"points": view.points_cam, "camera_to_world": view.camera_to_world}
  results = model.complete_many([item] * 2, resolution=RES)
  assert sizes == [2]
  assert [r.timings["batch_size"] for r in results] == [2, 2]
  # A generator has no length: the backend's batch, the last one padded.
  sizes.clear()
  list(model.iter_complete((item for _ in range(3)), resolution=RES,
                           batch_size=None))
  assert sizes == [16]


def test_multires_agrees_with_dense(model, view):
  kwargs = dict(points=view.points_cam, camera_to_world=view.camera_to_world,
                resolution=64)
  dense = model.complete(multires=False, **kwargs)
  tau = _tau(dense)
  multi = model.complete(threshold=tau, **kwargs)
  dense = model.complete(multires=False, threshold=tau, **kwargs)
  occupied = (dense.labels == 1, multi.labels == 1)
  iou = (occupied[0] & occupied[1]).sum() / (occupied[0] | occupied[1]).sum()
  assert iou > 0.99


def test_one_pass_fields_are_refined_together_as_each_alone(model, view):
  # A batch of two views, packed rows: the trinary fields refined together
  # (one evaluation per level of the union of their points) equal each
  # field refined on its own.
  settings = model.settings(resolution=64)
  fields = model.fields(settings)
  assert fields.one_pass
  rng = np.random.default_rng(0)
  points = rng.uniform(-0.5, 0.5, (2, model.num_points, 3)).astype(
    np.float32)
  points[1] *= 0.6
  cloud = PointCloud(points=points, mask=np.ones(points.shape[:2], bool))
  together = grids.region_grids(model.params, fields, cloud, settings,
                                model.padding)
  alone = grids.region_grids(
    model.params, dataclasses.replace(fields, one_pass=False), cloud,
    settings, model.padding)
  np.testing.assert_array_equal(together.occupied, alone.occupied)
  np.testing.assert_array_equal(together.uncertain, alone.uncertain)
  assert "both_grids" in together.timings
  assert "occupied_grid" in alone.timings
  assert together.timings["host_syncs"] < alone.timings["host_syncs"]


def test_cleanup_and_input_errors(model, view):
  noisy = np.concatenate([view.points_cam, [[np.nan] * 3, [5.0, 5.0, 5.0]]])
  result = model.complete(
    points=noisy, gravity=(0, 1, 0), resolution=RES,
    cleanup=preprocess.Cleanup(cluster=True))
  assert result.counts["cluster"] == len(view.points_cam)
  assert any("NaN" in w for w in result.warnings)
  with pytest.raises(InputError, match="pass --units mm"):
    model.complete(points=view.points_cam * 1000, resolution=RES)
  with pytest.raises(InputError, match="needs a binary ConvONet"):
    model.complete(points=view.points_cam, method="gradient")
  with pytest.raises(ValueError, match="cannot be refined"):
    model.complete(points=view.points_cam, resolution=48)
  with pytest.raises(ValueError, match="exactly one"):
    model.complete(resolution=RES)


def test_save_writes_every_file(first, tmp_path):
  written = first.save(tmp_path / "out", preview=False)
  names = sorted(p.name for p in written)
  assert names == ["labels.npz", "mesh.ply", "result.json", "scene.glb",
                   "uncertain.ply", "uncertain_points.ply"]
  assert not list((tmp_path / "out").glob(".*"))


def test_gradient_method_with_a_binary_model(random_model, view):
  path = random_model(1, name="binary", metadata={
    "num_points": 256, "threshold": 0.6, "uncertain_threshold": 0.3})
  binary = jaxsc.load_model(path)
  assert binary.default_method == "gradient"
  result = binary.complete(points=view.points_cam, gravity=(0, 1, 0),
                           resolution=16)
  assert (result.threshold, result.uncertain_threshold) == (0.6, 0.3)
  level = np.log(0.3 / 0.7)
  uncertain = (result.uncertain_field >= level) & (result.labels != 1)
  assert uncertain.any()
  np.testing.assert_array_equal(result.labels == 2, uncertain)
  # The official filter keeps components of at least half the largest.
  sizes = np.bincount(components.face_components(result.uncertain_mesh))
  assert (sizes >= 0.5 * sizes.max()).all()
