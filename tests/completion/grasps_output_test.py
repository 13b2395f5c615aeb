"""`CompletionResult.grasps` and the grasp files of a saved result.

The result is synthetic, built from known solids so that its grasps mean
something: a 7 cm wide, 10 cm tall cylinder standing on z = 0 (the
occupied region) and a box beside its +x side where a hidden handle would
be (the uncertain region), on a 48^3 grid over a 25 cm cube, in a z-up
world frame.
"""

import json
import pathlib

import jsonschema
import numpy as np
import pytest
import trimesh

from jaxsc.completion import grasps as grasps_lib
from jaxsc.completion import result as result_lib
from jaxsc.completion.result import CompletionResult
from jaxsc.grasping import collision
from jaxsc.grasping import gripper as gripper_lib
from jaxsc.shapes import occupancy

RES = 48
SCALE = 0.1  # metres per net unit
RADIUS, HEIGHT = 0.035, 0.1
SCHEMA = pathlib.Path(__file__).parents[2] / "docs" / "result.schema.json"
FAST = dict(num_samples=150, num_approaches=6)


def _solids():
  body = trimesh.creation.cylinder(RADIUS, HEIGHT, sections=48)
  body.apply_translation([0.0, 0.0, HEIGHT / 2])
  handle = trimesh.creation.box((0.03, 0.03, 0.06))
  handle.apply_translation([RADIUS + 0.02, 0.0, HEIGHT / 2])
  return body, handle


def synthetic_result(units: str = "m", frame: str = "world"
                     ) -> CompletionResult:
  """A result of the module docstring's solids, in `units`."""
  body, handle = _solids()
  factor = {"m": 1.0, "mm": 1000.0}[units]
  centre = np.array([0.0, 0.0, HEIGHT / 2])
  net_to_output = np.diag([SCALE * factor] * 3 + [1.0])
  net_to_output[:3, 3] = centre * factor
  bounds = result_lib.grid_bounds(1.5)
  to_output = result_lib.lookup.index_to_output(bounds, RES, net_to_output)
  ijk = np.stack(np.meshgrid(*[np.arange(RES)] * 3, indexing="ij"),
                 -1).reshape(-1, 3)
  metres = (ijk @ to_output[:3, :3].T + to_output[:3, 3]) / factor
  inside = [occupancy.OccupancyOracle(m, 64).contains(metres).reshape(
    (RES,) * 3) for m in (body, handle)]
  labels = np.where(inside[0], 1, np.where(inside[1], 2, 0)).astype(
    np.uint8)
  # The camera looks from -x: the points are the body's -x half.
  points = trimesh.sample.sample_surface(body, 600, seed=0)[0]
  points = points[points[:, 0] < -0.01]
  scaled = [m.copy().apply_scale(factor) for m in (body, handle)]
  return CompletionResult(
    source="cylinder", occupied_surface=scaled[0], uncertain_surface=scaled[1],
    uncertain_points=np.argwhere(labels == 2) @ to_output[:3, :3].T
    + to_output[:3, 3], points=points * factor,
    labels=labels,
    occupied_field=np.where(inside[0], 5.0, -5.0).astype(np.float32),
    uncertain_field=np.where(labels == 2, 5.0, -5.0).astype(np.float32),
    grid_bounds=bounds, net_to_output=net_to_output, center=centre,
    scale=SCALE, camera_to_gravity=np.eye(4), method="trinary",
    threshold=0.5, uncertain_threshold=0.5,
    model={"id": "synthetic:0", "path": "none", "arch": "conv_onet_grid",
           "num_classes": 3}, frame=frame, frame_source="camera_to_world",
    units=units, counts={"input": len(points), "finite": len(points)})


@pytest.fixture(scope="module")
def result():
  return synthetic_result()


@pytest.fixture(scope="module")
def everything(result):
  return result.grasps(10_000, avoid="none", **FAST)


@pytest.fixture(scope="module")
def safe(result):
  return result.grasps(10_000, avoid="uncertain", **FAST)


def test_grasps_close_across_the_cylinder(everything):
  g = everything.grasps
  assert len(g) > 20
  assert everything.frame == "world" and everything.units == "m"
  np.testing.assert_allclose(g.widths, 2 * RADIUS, atol=4e-3)
  radial = np.linalg.norm(g.contacts[..., :2], axis=-1)
  np.testing.assert_allclose(radial, RADIUS, atol=2e-3)
  rotations = g.poses[:, :3, :3]
  np.testing.assert_allclose(rotations @ rotations.transpose(0, 2, 1),
                             np.broadcast_to(np.eye(3), rotations.shape),
                             atol=1e-9)
  assert (np.diff(g.scores) <= 1e-12).all()  # best first


def test_avoiding_the_region_drops_exactly_the_grasps_that_enter_it(
    result, everything, safe):
  enters = everything.enters_uncertain
  assert 0 < enters.sum() < len(enters)
  assert not safe.enters_uncertain.any()
  np.testing.assert_array_equal(safe.grasps.poses,
                                everything.grasps.take(~enters).poses)
  # Entering is judged by the hand's lattice against the label grid.
  grid = collision.RegionGrid.from_labels(result.labels,
                                          result.index_to_output)
  hits = collision.grid_collisions(gripper_lib.Gripper(),
                                   everything.grasps.poses,
                                   everything.grasps.widths, grid)
  np.testing.assert_array_equal(hits["uncertain"], enters)


def test_table_is_the_bottom_in_a_z_up_frame_and_none_in_the_camera_frame(
    result, safe):
  assert safe.table_height == pytest.approx(0.0, abs=1e-9)
  hand = gripper_lib.Gripper()
  assert not collision.table_collisions(hand, safe.grasps.poses,
                                        safe.grasps.widths, 0.0).any()
  camera = synthetic_result(frame="camera")
  assert camera.grasps(5, **FAST).table_height is None
  with pytest.raises(ValueError, match="z-up output frame"):
    camera.grasps(5, table_height=0.0, **FAST)
  with pytest.raises(ValueError, match="avoid"):
    result.grasps(5, avoid="handle")


def test_millimetre_results_get_the_same_grasps_in_millimetres(safe):
  mm = synthetic_result(units="mm").grasps(10_000, **FAST)
  assert mm.units == "mm" and mm.table_height == pytest.approx(0.0)
  assert len(mm) == len(safe)
  np.testing.assert_allclose(mm.grasps.poses[:, :3, :3],
                             safe.grasps.poses[:, :3, :3], atol=1e-6)
  np.testing.assert_allclose(mm.grasps.poses[:, :3, 3],
                             1000 * safe.grasps.poses[:, :3, 3], atol=1e-3)
  np.testing.assert_allclose(mm.grasps.widths, 1000 * safe.grasps.widths,
                             atol=1e-3)
  # The drawn hand is the metric one, in millimetres: 8 cm stroke at most.
  hand = mm.meshes(1)[0]
  assert 150 < hand.extents.max() < 260


def test_saved_folder_holds_grasps_json_scene_nodes_and_preview(result,
                                                                tmp_path):
  planned = result.grasps(12, **FAST)
  assert len(planned) == 12
  folder = tmp_path / "view"
  names = result.save(folder, grasps=planned)
  assert folder / "grasps.json" in names
  assert sorted(p.name for p in folder.iterdir()) == sorted(
    result_lib.file_names(preview=True, grasps=True))
  data = json.loads((folder / "grasps.json").read_text())
  assert data["frame"] == "world" and data["units"] == "m"
  assert data["avoid"] == "uncertain"
  assert data["gripper_m"]["max_width"] == 0.08
  assert len(data["grasps"]) == 12
  first = data["grasps"][0]
  np.testing.assert_allclose(first["pose"], planned.grasps.poses[0])
  assert first["enters_uncertain"] is False
  assert set(first) == {"pose", "width", "score", "contacts",
                        "enters_uncertain"}
  summary = json.loads((folder / "result.json").read_text())
  jsonschema.validate(summary, json.loads(SCHEMA.read_text()))
  assert summary["grasps"]["count"] == 12
  assert "grasps.json" in summary["files"]
  scene = trimesh.load(folder / "scene.glb", force="scene")
  assert {f"grasp_{i}" for i in range(grasps_lib.SHOWN)} <= set(
    scene.geometry)
  assert (folder / "preview.png").stat().st_size > 1000
  assert result_lib.is_complete(folder, grasps=True)
  # A folder saved without grasps is not complete for a run that wants them.
  plain = tmp_path / "plain"
  result.save(plain, preview=False)
  assert result_lib.is_complete(plain, preview=False)
  assert not result_lib.is_complete(plain, preview=False, grasps=True)
  loaded = CompletionResult.load(folder)
  assert len(loaded.occupied_mesh.faces) > 0


def test_grasps_json_reads_back_as_written_and_bad_files_are_named(
    everything, tmp_path):
  path = tmp_path / "grasps.json"
  grasps_lib.write_grasps(path, everything)
  back = grasps_lib.read_grasps(path)
  for name in ("poses", "widths", "scores", "contacts"):
    np.testing.assert_allclose(getattr(back.grasps, name),
                               getattr(everything.grasps, name))
  np.testing.assert_array_equal(back.enters_uncertain,
                                everything.enters_uncertain)
  assert back.enters_uncertain.any()  # avoid="none": some enter the box
  assert (back.avoid, back.frame, back.units) == ("none", "world", "m")
  assert back.gripper == everything.gripper
  assert back.table_height == pytest.approx(everything.table_height)
  assert (back.requested, back.num_candidates) == (
    everything.requested, everything.num_candidates)
  assert len(back.meshes(2)) == 2
  data = json.loads(path.read_text())
  data["grasps"][0]["pose"] = [[1.0, 0.0], [0.0, 1.0]]
  path.write_text(json.dumps(data))
  with pytest.raises(grasps_lib.InputError, match="grasps.json.*shape"):
    grasps_lib.read_grasps(path)
  path.write_text("[1, 2")
  with pytest.raises(grasps_lib.InputError, match="corrupt JSON"):
    grasps_lib.read_grasps(path)
  empty = dict(everything.to_json(), grasps=[])
  path.write_text(json.dumps(empty))
  assert len(grasps_lib.read_grasps(path)) == 0
