"""The planner's outputs of a result: labels.npz, uncertain_points.ply,
query, load, to_open3d, mesh formats and result.json's schema.

The model is a tiny random-weight ConvONet, so tau comes from the occupied
field's own quantile: the occupied region is then a proper part of the
grid with a boundary to look up.
"""

import json
import pathlib
import sys
import types

import jax
import jsonschema
import numpy as np
import pytest
import scipy.ndimage
import trimesh

import jaxsc
from jaxsc.completion import result as result_lib
from jaxsc.completion.result import CompletionResult
from jaxsc.io import clouds
from jaxsc.io.errors import InputError

RES = 32
SCHEMA = pathlib.Path(__file__).parents[2] / "docs" / "result.schema.json"


@pytest.fixture(scope="module")
def result(trinary_model_path, mug_view):
  model = jaxsc.load_model(trinary_model_path)
  view = mug_view()[1]
  kwargs = dict(points=view.points_cam, camera_to_world=view.camera_to_world,
                resolution=RES)
  tau = float(jax.nn.sigmoid(np.quantile(
    model.complete(**kwargs).occupied_field, 0.9)))
  return model.complete(threshold=tau, **kwargs)


@pytest.fixture(scope="module")
def folder(result, tmp_path_factory):
  out = tmp_path_factory.mktemp("saved") / "view"
  result.save(out, preview=False)
  return out


def _centres(result):
  """`(r^3, 3)` output-frame voxel centres, in the grids' flat order."""
  r = result.resolution
  ijk = np.stack(np.meshgrid(*[np.arange(r)] * 3, indexing="ij"), -1)
  m = result.index_to_output
  return ijk.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]


def _interior_vertices(result, mesh):
  """Vertices off the grid's outer layer of voxels, where marching cubes
  meets the padding's cliff (the field jumps to -1e6 within a voxel)."""
  inverse = np.linalg.inv(result.index_to_output)
  index = mesh.vertices @ inverse[:3, :3].T + inverse[:3, 3]
  keep = ((index > 1e-3) & (index < result.resolution - 1 - 1e-3)).all(1)
  return mesh.vertices[keep]


def test_labels_npz_holds_grids_probabilities_and_transform(result, folder):
  with np.load(folder / "labels.npz", allow_pickle=False) as data:
    arrays = {k: data[k] for k in data.files}
  assert sorted(arrays) == ["index_to_output", "labels", "occupied",
                            "uncertain"]
  assert arrays["labels"].dtype == np.uint8
  assert arrays["occupied"].dtype == arrays["uncertain"].dtype == np.float16
  assert arrays["index_to_output"].dtype == np.float64
  np.testing.assert_array_equal(arrays["labels"], result.labels)
  assert set(np.unique(result.labels)) == {0, 1, 2}
  np.testing.assert_allclose(arrays["occupied"],
                             jax.nn.sigmoid(result.occupied_field),
                             atol=1e-3)
  # Thresholding the stored probabilities gives the stored labels.
  labels = arrays["labels"]
  occupied = arrays["occupied"].astype(np.float64)
  uncertain = arrays["uncertain"].astype(np.float64)
  assert (occupied[labels == 1] >= result.threshold - 1e-3).all()
  assert (occupied[labels != 1] < result.threshold + 1e-3).all()
  tau_u = result.uncertain_threshold
  assert (uncertain[labels == 2] >= tau_u - 1e-3).all()
  assert (uncertain[labels == 0] < tau_u).all()
  # index_to_output: grid index -> the output-frame voxel centre.
  m = arrays["index_to_output"]
  ijk = np.argwhere(labels == 2)
  np.testing.assert_allclose(ijk @ m[:3, :3].T + m[:3, 3],
                             result.uncertain_points, atol=1e-5)
  np.testing.assert_allclose(m, result.index_to_output)
  assert not list(folder.glob(".*"))


def test_stored_probabilities_are_the_sigmoid_or_zero_below_half_normal():
  from jaxsc.completion import lookup

  rng = np.random.default_rng(0)
  field = np.concatenate([
    rng.normal(-12.0, 4.0, 20000), rng.normal(0.0, 6.0, 2000),
    np.linspace(-11.0, -8.5, 4999),
    [np.inf, -np.inf, 0.0, 50.0, -50.0]]).astype(np.float32)
  field = field.reshape(-1, 4)
  got = lookup.probabilities(field)
  assert got.dtype == np.float16 and got.shape == field.shape
  exact = 1.0 / (1.0 + np.exp(-field.astype(np.float64)))
  half_normal = np.finfo(np.float16).smallest_normal
  small = exact < half_normal
  assert (got[small & (exact < 0.99 * half_normal)] == 0).all()
  np.testing.assert_allclose(got[~small], exact[~small], rtol=1e-3)
  assert (got[~small] >= half_normal).all()
  # Mostly near values take the one-pass path: the same bits for the same
  # values (the field's far values and infinities among them).
  near = np.linspace(-3.0, 3.0, 3 * field.size).astype(np.float32)
  dense = lookup.probabilities(np.concatenate([field.ravel(), near]))
  assert dense[:field.size].tobytes() == got.ravel().tobytes()


def test_uncertain_points_ply_has_a_probability_per_point(result, folder):
  path = folder / "uncertain_points.ply"
  points = clouds.read_cloud(path)
  np.testing.assert_allclose(points, result.uncertain_points, atol=1e-5)
  data = path.read_bytes()
  head, body = data.split(b"end_header\n", 1)
  assert b"format binary_little_endian 1.0" in head
  assert b"property float probability" in head
  rows = np.frombuffer(body, [(n, "<f4") for n in ("x", "y", "z",
                                                   "probability")])
  assert len(rows) == len(result.uncertain_points) > 0
  np.testing.assert_allclose(rows["probability"],
                             result.uncertain_probabilities, atol=1e-3)
  # Trinary: p(uncertain), which reaches tau_u in the region.
  assert (rows["probability"] >= result.uncertain_threshold - 1e-3).all()
  assert (rows["probability"] <= 1).all()


def test_query_at_mesh_vertices_is_on_the_boundary(result, folder):
  vertices = _interior_vertices(result, result.occupied_mesh)
  assert len(vertices) > 100
  loaded = CompletionResult.load(folder)
  for source in (result, loaded):
    found = source.query(vertices)
    assert found.labels.shape == found.occupied.shape == (len(vertices),)
    assert found.labels.dtype == np.uint8
    np.testing.assert_allclose(found.occupied, result.threshold, atol=2e-3)


def test_query_inside_far_and_at_voxel_centres(result):
  found = result.query(_centres(result))
  # At the voxel centres the labels are the grid's.
  np.testing.assert_array_equal(found.labels, result.labels.ravel())
  deep = scipy.ndimage.binary_erosion(result.labels == 1, iterations=2)
  assert deep.any()
  inside = result.query(_centres(result)[deep.ravel()])
  assert (inside.labels == 1).all()
  assert (inside.occupied > result.threshold).all()
  # Between voxel centres deep inside: still occupied.
  between = (_centres(result)[deep.ravel()]
             + 0.5 * result.index_to_output[:3, :3].sum(1))
  assert (result.query(between).labels == 1).mean() > 0.95
  lo, hi = result.occupied_mesh.bounds
  far = np.array([hi + 10 * (hi - lo), lo - 10 * (hi - lo), [1e6] * 3])
  outside = result.query(far)
  np.testing.assert_array_equal(outside.labels, 0)
  np.testing.assert_array_equal(outside.occupied, 0)
  np.testing.assert_array_equal(outside.uncertain, 0)
  with pytest.raises(ValueError, match=r"\(n, 3\)"):
    result.query(np.zeros((4, 2)))
  with pytest.raises(ValueError, match="NaN"):
    result.query(np.full((1, 3), np.nan))


def test_load_round_trips(result, folder):
  loaded = CompletionResult.load(folder)
  np.testing.assert_array_equal(loaded.labels, result.labels)
  for name in ("net_to_output", "grid_bounds", "center", "camera_to_gravity",
               "index_to_output"):
    np.testing.assert_allclose(getattr(loaded, name), getattr(result, name))
  assert (loaded.threshold, loaded.uncertain_threshold, loaded.method,
          loaded.frame, loaded.units, loaded.source, loaded.model) == (
    result.threshold, result.uncertain_threshold, result.method,
    result.frame, result.units, result.source, result.model)
  assert loaded.volumes == result.volumes
  # float16 probabilities: the logits agree where they are not saturated.
  plain = np.abs(result.occupied_field) < 6
  np.testing.assert_allclose(loaded.occupied_field[plain],
                             result.occupied_field[plain], atol=0.02)
  np.testing.assert_allclose(loaded.uncertain_points, result.uncertain_points,
                             atol=1e-5)
  np.testing.assert_allclose(loaded.points, result.points, atol=1e-5)
  assert len(loaded.occupied_mesh.faces) == len(result.occupied_mesh.faces)
  assert len(loaded.uncertain_mesh.faces) == len(result.uncertain_mesh.faces)
  rng = np.random.default_rng(0)
  lo, hi = result.occupied_mesh.bounds
  points = rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo),
                       (5000, 3))
  a, b = result.query(points), loaded.query(points)
  assert (a.labels == b.labels).mean() > 0.99
  np.testing.assert_allclose(a.occupied, b.occupied, atol=2e-3)
  np.testing.assert_allclose(a.uncertain, b.uncertain, atol=2e-3)
  # Saved again, the loaded result writes the same record.
  again = json.loads(json.dumps(loaded.summary()))
  before = result.summary()
  for key in ("thresholds", "frame", "volumes", "meshes", "method"):
    assert again[key] == before[key]


def test_load_names_the_bad_file(result, folder, tmp_path):
  with pytest.raises(InputError, match="result.json: no such file"):
    CompletionResult.load(tmp_path)
  copy = tmp_path / "copy"
  result.save(copy, preview=False, formats=("ply",))
  (copy / "labels.npz").write_bytes(b"PK not a zip")
  with pytest.raises(InputError, match="labels.npz: corrupt"):
    CompletionResult.load(copy)
  np.savez(copy / "labels.npz", labels=np.array([{"a": 1}], object))
  with pytest.raises(InputError, match="never unpickled"):
    CompletionResult.load(copy)
  with np.load(folder / "labels.npz") as data:
    arrays = {k: data[k] for k in data.files}
  np.savez(copy / "labels.npz", **dict(arrays, labels=arrays["labels"] + 3))
  with pytest.raises(InputError, match="labels: expected uint8 values"):
    CompletionResult.load(copy)
  moved = arrays["index_to_output"].copy()
  moved[:3, 3] += 1.0
  np.savez(copy / "labels.npz", **dict(arrays, index_to_output=moved))
  with pytest.raises(InputError, match="disagrees with result.json"):
    CompletionResult.load(copy)
  np.savez(copy / "labels.npz", **arrays)
  summary = json.loads((copy / "result.json").read_text())
  del summary["thresholds"]
  (copy / "result.json").write_text(json.dumps(summary))
  with pytest.raises(InputError, match="not a jaxsc result.json"):
    CompletionResult.load(copy)
  (copy / "result.json").write_text("[" * 100000)
  with pytest.raises(InputError, match="corrupt JSON"):
    CompletionResult.load(copy)


def test_formats_choose_the_mesh_files(result, tmp_path):
  written = result.save(tmp_path / "v", preview=False,
                        formats=("obj", "stl", "STL"))
  names = ["mesh.obj", "uncertain.obj", "mesh.stl", "uncertain.stl",
           "labels.npz", "uncertain_points.ply", "result.json"]
  assert [p.name for p in written] == names
  assert sorted(p.name for p in (tmp_path / "v").iterdir()) == sorted(names)
  summary = json.loads((tmp_path / "v" / "result.json").read_text())
  assert summary["files"] == names
  stl = trimesh.load(tmp_path / "v" / "mesh.stl", force="mesh")
  np.testing.assert_allclose(stl.volume, result.occupied_mesh.volume,
                             rtol=1e-4)
  assert result_lib.is_complete(tmp_path / "v", ("obj", "stl"), False)
  assert not result_lib.is_complete(tmp_path / "v", ("obj", "stl"), True)
  assert not result_lib.is_complete(tmp_path / "v")  # no ply, no glb
  assert result_lib.FILES == (
    "mesh.ply", "uncertain.ply", "scene.glb", "labels.npz",
    "uncertain_points.ply", "preview.png", "result.json")
  with pytest.raises(ValueError, match=r"unknown mesh format\(s\) \['xyz'\]"):
    result.save(tmp_path / "w", formats=("ply", "xyz"))
  with pytest.raises(ValueError, match="at least one"):
    result_lib.check_formats([])
  assert not (tmp_path / "w").exists()


def test_a_failed_preview_keeps_the_folder_as_it_was(result, tmp_path,
                                                    monkeypatch):
  # The preview is drawn beside the other files' writing; its failure
  # still fails the save and leaves the earlier result whole.
  from jaxsc.completion import preview

  out = tmp_path / "v"
  result.save(out, formats=("ply",))
  before = {p.name: p.read_bytes() for p in out.iterdir()}
  assert "preview.png" in before

  def broken(path, result, grasps=()):
    raise OSError("disk full")

  monkeypatch.setattr(preview, "write_preview", broken)
  with pytest.raises(OSError, match="disk full"):
    result.save(out, formats=("ply",))
  assert {p.name: p.read_bytes() for p in out.iterdir()} == before
  assert sorted(p.name for p in tmp_path.iterdir()) == ["v"]


def test_result_json_matches_its_schema(folder):
  schema = json.loads(SCHEMA.read_text())
  jsonschema.Draft202012Validator.check_schema(schema)
  assert schema["$schema"].endswith("/draft/2020-12/schema")
  summary = json.loads((folder / "result.json").read_text())
  validator = jsonschema.Draft202012Validator(schema)
  validator.validate(summary)
  # Field by field: every property the file holds has a description.
  def described(node, instance, path):
    assert node.get("description"), path
    for key, value in instance.items() if isinstance(instance, dict) else ():
      child = node.get("properties", {}).get(key)
      if child is not None:
        described(child, value, f"{path}.{key}")
  described(schema, summary, "result")
  assert set(schema["required"]) == set(summary)
  # Not vacuous: a missing field, a wrong type and an unknown key fail.
  for broken in ({k: v for k, v in summary.items() if k != "thresholds"},
                 dict(summary, resolution="32"), dict(summary, extra=1)):
    assert not validator.is_valid(broken)


def test_binary_model_stores_its_band_probability(random_model, mug_view,
                                                  tmp_path):
  """The gradient rule's uncertain field is the occupancy logit in its
  region: the file says so, and queries still find the region."""
  path = random_model(1, name="binary", metadata={
    "num_points": 256, "threshold": 0.6, "uncertain_threshold": 0.3})
  binary = jaxsc.load_model(path)
  view = mug_view()[1]
  result = binary.complete(points=view.points_cam, gravity=(0, 1, 0),
                           resolution=16)
  assert (result.labels == 2).any()
  result.save(tmp_path / "b", preview=False)
  summary = json.loads((tmp_path / "b" / "result.json").read_text())
  assert summary["probabilities"]["uncertain"].startswith("p(occupied)")
  jsonschema.validate(summary, json.loads(SCHEMA.read_text()))
  probability = result.uncertain_probabilities
  # Inside the band [tau_u, tau) of p(occupied).
  assert (probability >= 0.3 - 1e-3).all() and (probability < 0.6).all()
  found = CompletionResult.load(tmp_path / "b").query(
    result.uncertain_points)
  assert (found.labels == 2).mean() > 0.99


class _Geometry:
  """Stands in for open3d's TriangleMesh and PointCloud."""

  def __init__(self, *arrays):
    self.arrays = [np.asarray(a) for a in arrays]
    self.color, self.normals = None, False

  def compute_vertex_normals(self):
    self.normals = True

  def paint_uniform_color(self, rgb):
    self.color = tuple(rgb)


def test_to_open3d(result, monkeypatch):
  monkeypatch.setitem(sys.modules, "open3d", None)
  with pytest.raises(ImportError, match="pip install open3d"):
    result.to_open3d()
  fake = types.SimpleNamespace(
    utility=types.SimpleNamespace(Vector3dVector=np.asarray,
                                  Vector3iVector=np.asarray),
    geometry=types.SimpleNamespace(TriangleMesh=_Geometry,
                                   PointCloud=_Geometry))
  monkeypatch.setitem(sys.modules, "open3d", fake)
  geometries = result.to_open3d()
  assert sorted(geometries) == ["occupied", "points", "uncertain",
                                "uncertain_points"]
  vertices, faces = geometries["occupied"].arrays
  np.testing.assert_allclose(vertices, result.occupied_mesh.vertices)
  np.testing.assert_array_equal(faces, result.occupied_mesh.faces)
  assert geometries["occupied"].normals
  assert geometries["uncertain"].color == (1.0, 0.0, 0.0)
  np.testing.assert_allclose(geometries["points"].arrays[0], result.points)
  np.testing.assert_allclose(geometries["uncertain_points"].arrays[0],
                             result.uncertain_points)
