"""Tests of the procedural mug family."""

import collections
import dataclasses
import json
import time

import numpy as np
import pytest
import scipy.spatial
import trimesh

from jaxsc.shapes import mugs

SEEDS = range(200)


@pytest.fixture(scope="module")
def family():
  start = time.perf_counter()
  shapes = [mugs.make_mug(seed) for seed in SEEDS]
  return shapes, (time.perf_counter() - start) / len(SEEDS)


def _genus(mesh):
  return (2 - mesh.euler_number) // 2


def test_every_mug_is_one_watertight_solid(family):
  for shape in family[0]:
    mesh = shape.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent, shape.name
    assert mesh.volume > 0, shape.name
    assert mesh.body_count == 1, shape.name


def test_handles_make_a_hole_and_plain_mugs_have_none(family):
  for shape in family[0]:
    handled = shape.params["handle"] != "none"
    assert (shape.handle_mesh is not None) == handled
    if handled:
      assert _genus(shape.mesh) >= 1, shape.name
      assert shape.handle_angle == 0.0
    else:
      assert _genus(shape.mesh) == 0, shape.name
      assert shape.handle_angle is None


def test_canonical_frame(family):
  for shape in family[0]:
    bounds = shape.mesh.bounds
    np.testing.assert_allclose(bounds[0] + bounds[1], 0.0, atol=1e-9)
    assert np.max(bounds[1] - bounds[0]) == pytest.approx(1.0)
    np.testing.assert_array_equal(shape.up, [0, 0, 1])
    np.testing.assert_array_equal(shape.axis_dir, [0, 0, 1])
    # The body is mirror-symmetric about y = 0 and the handle lies in it.
    assert shape.axis_point[1] == pytest.approx(0.0, abs=1e-6)


def test_handle_is_towards_plus_x_and_outside_the_body(family):
  for shape in family[0]:
    if shape.handle_mesh is None:
      continue
    handle = shape.handle_mesh
    assert handle.is_watertight and handle.volume > 0, shape.name
    centre = handle.center_mass
    assert centre[0] > shape.axis_point[0] + 0.2, shape.name
    assert abs(centre[1]) < 0.02, shape.name
    if shape.params["seed"] < 50:
      # The handle's solid is part of the mug's solid. Area-weighted samples
      # 1e-4 inside its surface: the end caps lie on the body's outer wall,
      # where the boolean's coincident faces (and their slivers, whose
      # normals are noise) leave a set of measure ~0 either way
      # (manifold3d 4.0 puts 1 of 500 samples there for seed 18).
      points, face = trimesh.sample.sample_surface(
        handle, 500, seed=int(shape.params["seed"]))
      inside = shape.mesh.contains(points - 1e-4 * handle.face_normals[face])
      assert inside.mean() >= 0.995, shape.name
    # Its farthest point sets the mug's +x extent.
    assert handle.bounds[1, 0] == pytest.approx(shape.mesh.bounds[1, 0])


def test_axis_is_the_body_axis(family):
  # The body is revolved in 64 segments: turning it by one segment about
  # its axis maps its vertices (away from the handle) onto vertices.
  for shape in family[0][:40]:
    vertices = shape.mesh.vertices
    far = vertices[vertices[:, 0] < shape.axis_point[0] - 0.1]
    turn = shape.rotation(2 * np.pi / mugs.SEGMENTS)
    turned = far @ turn[:3, :3].T + turn[:3, 3]
    distance, _ = scipy.spatial.cKDTree(vertices).query(turned)
    assert np.median(distance) < 1e-6, shape.name


def test_triangle_counts_and_time(family):
  shapes, seconds_per_mug = family
  faces = [len(shape.mesh.faces) for shape in shapes]
  assert 1_000 <= min(faces) and max(faces) <= 25_000
  assert seconds_per_mug < 0.2


def test_parameters_spread_over_their_ranges():
  params = [mugs.sample_mug_params(seed) for seed in SEEDS]
  for field, allowed in (("profile", mugs.PROFILES), ("rim", mugs.RIMS),
                         ("handle", mugs.HANDLES),
                         ("section", mugs.SECTIONS)):
    counts = collections.Counter(getattr(p, field) for p in params)
    assert set(counts) == set(allowed), field
  share_plain = np.mean([p.handle == "none" for p in params])
  assert 0.04 < share_plain < 0.2

  def spread(values):
    values = np.asarray(values)
    return (values.max() - values.min()) / values.mean()

  assert spread([p.radius for p in params]) > 0.4
  assert spread([p.height / p.radius for p in params]) > 0.6
  assert spread([p.wall / p.radius for p in params]) > 0.6
  assert spread([p.bottom / p.height for p in params]) > 0.6
  handled = [p for p in params if p.handle != "none"]
  assert spread([p.thickness / p.radius for p in handled]) > 0.6
  assert spread([p.reach / p.radius for p in handled]) > 0.5
  assert spread([(p.top - p.low) / p.height for p in handled]) > 0.4
  assert spread([p.top / p.height for p in handled]) > 0.2
  assert np.mean([p.foot > 0 for p in params]) > 0.3
  tapers = [p.taper for p in params if p.profile != "straight"]
  assert min(tapers) < -0.1 and max(tapers) > 0.2


def test_same_seed_same_mug_different_seeds_different():
  a, b = mugs.make_mug(11), mugs.make_mug(11)
  np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
  np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
  assert a.params == b.params
  c = mugs.make_mug(12)
  assert a.params != c.params
  assert a.mesh.volume != pytest.approx(c.mesh.volume)


def test_params_are_json_and_rebuild_the_mug():
  shape = mugs.make_mug(5)
  encoded = json.loads(json.dumps(shape.params))
  fields = {f.name for f in dataclasses.fields(mugs.MugParams)}
  rebuilt = mugs.build_mug(
      mugs.MugParams(**{k: v for k, v in encoded.items() if k in fields}))
  np.testing.assert_allclose(rebuilt.mesh.vertices, shape.mesh.vertices)


def test_handle_path_stays_clear_of_self_intersection():
  # The tube folds where the path bends tighter than half its thickness.
  for seed in range(60):
    p = mugs.sample_mug_params(seed)
    if p.handle == "none":
      continue
    path = mugs.handle_path(p)
    a, b, c = path[:-2], path[1:-1], path[2:]
    # Curvature of the circle through three consecutive points.
    cross = np.abs(np.cross(b - a, c - a))
    sides = (np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - b, axis=1)
             * np.linalg.norm(c - a, axis=1))
    curvature = 2 * cross / sides
    assert np.max(curvature) * 0.5 * p.thickness < 1.0, seed


def test_bad_input_is_refused():
  with pytest.raises(ValueError, match="seed"):
    mugs.sample_mug_params(-1)
  good = mugs.sample_mug_params(0)
  with pytest.raises(ValueError, match="profile"):
    dataclasses.replace(good, profile="cubic")
  with pytest.raises(ValueError, match="wall"):
    dataclasses.replace(good, wall=good.radius)
