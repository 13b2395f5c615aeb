"""Tests of mesh intake: formats, repair, refusals, axis estimation."""

import math

import numpy as np
import pytest
import trimesh

from jaxsc.shapes import meshes, mugs, occupancy

RESOLUTION = 96  # of the voxel repair: small keeps the tests fast


def _open_tube(path, radius, sides=16):
  """A pipe along `path` (l, 3) in the xz plane, both ends left open."""
  tangent = np.gradient(path, axis=0)
  tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
  normal = np.stack([tangent[:, 2], np.zeros(len(path)), -tangent[:, 0]], 1)
  angle = np.linspace(0, 2 * np.pi, sides, endpoint=False)
  rings = path[:, None] + radius * (
      np.cos(angle)[None, :, None] * normal[:, None]
      + np.sin(angle)[None, :, None] * np.array([0.0, 1.0, 0.0]))
  i, j = np.meshgrid(np.arange(len(path) - 1), np.arange(sides),
                     indexing="ij")
  a, b = i * sides + j, i * sides + (j + 1) % sides
  faces = np.concatenate([np.stack([a, b, b + sides], -1).reshape(-1, 3),
                          np.stack([a, b + sides, a + sides], -1)
                          .reshape(-1, 3)])
  return trimesh.Trimesh(rings.reshape(-1, 3), faces, process=False)


def _genus(mesh):
  return (2 - mesh.euler_number) // 2


def _write(path, text):
  path.write_text(text)
  return path


def test_open_tube_handle_becomes_a_solid_handle(tmp_path):
  body = trimesh.creation.cylinder(radius=0.3, height=1.0, sections=48)
  angle = np.linspace(np.pi / 2, -np.pi / 2, 40)
  centre_line = np.stack([0.2 + 0.4 * np.cos(angle), np.zeros(40),
                          0.3 * np.sin(angle)], 1)
  tube = _open_tube(centre_line, 0.06)
  assert not tube.is_watertight
  trimesh.util.concatenate([body, tube]).export(tmp_path / "mug.obj")
  shape = meshes.load_mesh(tmp_path / "mug.obj", resolution=RESOLUTION)
  mesh = shape.mesh
  assert shape.params["repair"] == "voxel"
  assert mesh.is_watertight and mesh.is_winding_consistent
  assert len(mesh.split(only_watertight=False)) == 1
  assert _genus(mesh) == 1
  # Body plus the solid pipe outside it, at the normalised scale (1 / 1).
  handle = math.pi * 0.06**2 * (math.pi * 0.4 - 2 * 0.1)
  assert mesh.volume == pytest.approx(math.pi * 0.09 + handle, rel=0.06)
  # The body's axis, not the bbox centre; the handle towards +x.
  body_axis = -0.5 * (0.66 - 0.3)
  assert shape.axis_point[0] == pytest.approx(body_axis, abs=0.01)
  assert shape.axis_point[1] == pytest.approx(0.0, abs=0.01)
  assert shape.handle_angle == pytest.approx(0.0, abs=0.05)


def test_two_parts_are_both_kept(tmp_path):
  a = trimesh.creation.box([0.4, 0.4, 0.4])
  b = trimesh.creation.icosphere(2, 0.3)
  b.apply_translation([1.0, 0, 0])
  trimesh.util.concatenate([a, b]).export(tmp_path / "two.ply")
  shape = meshes.load_mesh(tmp_path / "two.ply")
  assert shape.params["repair"] == "union"
  assert shape.mesh.is_watertight
  assert len(shape.mesh.split()) == 2
  scale = 1 / 1.5  # max extent: x from -0.2 to 1.3
  assert shape.mesh.volume == pytest.approx((a.volume + b.volume) * scale**3)


def test_overlapping_closed_parts_are_unioned(tmp_path):
  a = trimesh.creation.box([1.0, 0.5, 0.5])
  b = trimesh.creation.box([0.5, 0.5, 1.0])
  b.apply_translation([0.25, 0.0, 0.0])
  trimesh.util.concatenate([a, b]).export(tmp_path / "cross.stl")
  shape = meshes.load_mesh(tmp_path / "cross.stl")
  assert len(shape.mesh.split()) == 1
  assert shape.mesh.volume == pytest.approx(0.25 + 0.25 - 0.125)
  # Parity inside the overlap would call it free; the union does not.
  oracle = occupancy.OccupancyOracle(shape.mesh)
  assert oracle.contains(np.array([[0.25, 0.0, 0.0]]))[0]


def test_holed_mug_is_repaired_close_to_the_original(tmp_path):
  mug = mugs.make_mug(7).mesh
  holed = mug.copy()
  holed.update_faces(np.arange(len(holed.faces)) % 500 != 3)
  assert not holed.is_watertight
  holed.export(tmp_path / "holed.off")
  shape = meshes.load_mesh(tmp_path / "holed.off", resolution=112)
  assert shape.params["repair"] == "voxel"
  assert shape.mesh.is_watertight and _genus(shape.mesh) == 1
  points = np.random.default_rng(0).uniform(-0.55, 0.55, (200_000, 3))
  a = occupancy.OccupancyOracle(mug).contains(points)
  b = occupancy.OccupancyOracle(shape.mesh).contains(points)
  assert (a & b).sum() / (a | b).sum() > 0.9
  assert len(shape.mesh.faces) < 60_000


def test_axis_of_a_mug_saved_y_up_and_moved(tmp_path):
  for seed, turn in ((3, 0.0), (4, 0.0), (8, 0.9), (21, -2.0)):
    shape = mugs.make_mug(seed)
    mesh = shape.mesh.copy()
    mesh.apply_transform(shape.rotation(turn))
    turned_axis = shape.axis_point.copy()  # on the axis: not moved
    moved = mesh.copy()
    moved.apply_scale(0.083)
    moved.apply_translation([0.4, -1.0, 2.0])
    # z-up to y-up: the inverse of what load_mesh(up="y") does.
    moved.apply_transform(trimesh.transformations.rotation_matrix(
        -math.pi / 2, [1, 0, 0]))
    moved.export(tmp_path / f"mug{seed}.obj")
    loaded = meshes.load_mesh(tmp_path / f"mug{seed}.obj", up="y")
    assert loaded.params["repair"] == "union"
    # Same frame once normalised again (the turn moved the bbox centre).
    reference, centre, scale = meshes._normalised(mesh)
    np.testing.assert_allclose(loaded.mesh.bounds, reference.bounds,
                               atol=1e-6)
    expected = (turned_axis - centre) * scale
    assert np.hypot(*(loaded.axis_point - expected)[:2]) < 0.005, seed
    if shape.handle_mesh is None:
      assert loaded.handle_angle is None, seed
    else:
      assert abs(math.remainder(loaded.handle_angle - turn, 2 * math.pi)
                 ) < 0.1, seed


def test_up_axes_rotate_to_z(tmp_path):
  tall = trimesh.creation.box([0.2, 0.3, 1.0])
  tall.export(tmp_path / "z.obj")
  y_up = tall.copy()
  y_up.apply_transform(trimesh.transformations.rotation_matrix(
      -math.pi / 2, [1, 0, 0]))
  y_up.export(tmp_path / "y.obj")
  x_up = tall.copy()
  x_up.apply_transform(trimesh.transformations.rotation_matrix(
      math.pi / 2, [0, 1, 0]))
  x_up.export(tmp_path / "x.obj")
  for name, up in (("z", "z"), ("y", "y"), ("x", "x")):
    extents = meshes.load_mesh(tmp_path / f"{name}.obj", up=up).mesh.extents
    np.testing.assert_allclose(extents, [0.2, 0.3, 1.0], atol=1e-9)
  with pytest.raises(ValueError, match="up"):
    meshes.load_mesh(tmp_path / "z.obj", up="w")


@pytest.mark.parametrize("name, content, reason", [
    ("empty.obj", "", "empty"),
    ("nan.obj", "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "NaN"),
    ("inf.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 inf 0\n3 0 1 2\n", "NaN"),
    ("garbage.stl", "\x00\x01garbage", "empty|readable"),
    ("points.ply", "ply\nformat ascii 1.0\nelement vertex 2\nproperty float "
     "x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 1 1\n",
     "empty"),
    ("flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "degenerate"),
    ("model.glb", "not a mesh", "unsupported"),
])
def test_bad_files_are_refused_by_name(tmp_path, name, content, reason):
  path = _write(tmp_path / name, content)
  with pytest.raises(meshes.MeshError, match=reason) as error:
    meshes.load_mesh(path)
  assert str(path) in str(error.value)


def test_missing_file_is_refused(tmp_path):
  with pytest.raises(meshes.MeshError, match="no such file"):
    meshes.load_mesh(tmp_path / "none.obj")


def test_load_mesh_dir_goes_on_past_bad_files(tmp_path):
  shapenet = tmp_path / "03797390" / "1a2b3c" / "models"
  shapenet.mkdir(parents=True)
  box = trimesh.creation.box([0.5, 1.0, 0.3])  # y-up: tall along y
  box.export(shapenet / "model_normalized.obj")
  trimesh.creation.icosphere(1).export(tmp_path / "ball.stl")
  _write(tmp_path / "broken.obj", "")
  _write(tmp_path / "nan.obj", "v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
  _write(tmp_path / "notes.txt", "not a mesh, not looked at")
  shapes, refused = meshes.load_mesh_dir(tmp_path, up="y")
  assert sorted(s.name for s in shapes) == ["1a2b3c", "ball"]
  tall = next(s for s in shapes if s.name == "1a2b3c")
  np.testing.assert_allclose(tall.mesh.extents, [0.5, 0.3, 1.0])
  assert sorted(path.rsplit("/", 1)[1] for path, _ in refused) == [
      "broken.obj", "nan.obj"]
  assert all(path in reason for path, reason in refused)
  with pytest.raises(meshes.MeshError, match="not a directory"):
    meshes.load_mesh_dir(tmp_path / "ball.stl")


def test_fit_circle_ignores_a_handle():
  rng = np.random.default_rng(1)
  angle = rng.uniform(0, 2 * np.pi, 400)
  ring = np.stack([0.3 + 0.2 * np.cos(angle), -0.1 + 0.2 * np.sin(angle)], 1)
  handle = rng.normal([0.6, -0.1], 0.03, (80, 2))
  centre, radius, roughness = meshes.fit_circle(np.concatenate([ring,
                                                                handle]))
  np.testing.assert_allclose(centre, [0.3, -0.1], atol=1e-6)
  assert radius == pytest.approx(0.2, abs=1e-6)
  assert roughness == pytest.approx(80 / 480, abs=0.02)
