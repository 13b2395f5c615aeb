"""Tests of the widened procedural vessel family."""

import collections
import dataclasses
import json
import time

import numpy as np
import pytest
import scipy.spatial
import trimesh

from jaxsc.shapes import bodies, handles, vessels

PARAM_SEEDS = range(300)


def _genus(mesh):
  return (2 - mesh.euler_number) // 2


def _sample_seeds(split, per_group, groups):
  """Seeds covering each (kind, handle style) of a split, a few apiece."""
  chosen = collections.defaultdict(list)
  for seed in range(400):
    p = vessels.sample_vessel_params(seed, split)
    key = (p.kind, p.handle)
    if key in groups(p) and len(chosen[key]) < per_group:
      chosen[key].append(seed)
  return sorted(s for seeds in chosen.values() for s in seeds)


@pytest.fixture(scope="module")
def family():
  train = _sample_seeds("train", 4, lambda p: {(p.kind, p.handle)})
  stress = _sample_seeds("stress", 6, lambda p: {("mug", "triangle"),
                                                 ("jug", "triangle"),
                                                 ("bowl", "none"),
                                                 ("tumbler", "none")})
  start = time.perf_counter()
  shapes = [vessels.make_vessel(s) for s in train]
  shapes += [vessels.make_vessel(s, "stress") for s in stress]
  return shapes, (time.perf_counter() - start) / len(shapes)


def test_the_sample_covers_every_kind_and_style(family):
  keys = {(s.params["kind"], s.params["handle"]) for s in family[0]}
  assert {k for k, _ in keys} == set(vessels.KINDS)
  assert {h for _, h in keys} == set(vessels.STYLES)


def test_every_vessel_is_one_watertight_solid(family):
  for shape in family[0]:
    mesh = shape.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent, shape.name
    assert mesh.volume > 0, shape.name
    assert mesh.body_count == 1, shape.name
    # Canonical frame: bbox-centred, unit max extent, z up.
    bounds = mesh.bounds
    np.testing.assert_allclose(bounds[0] + bounds[1], 0.0, atol=1e-9)
    assert np.max(bounds[1] - bounds[0]) == pytest.approx(1.0)
    np.testing.assert_array_equal(shape.axis_dir, [0, 0, 1])


def test_handles_are_part_of_the_solid_towards_plus_x(family):
  for shape in family[0]:
    p = shape.params
    if p["kind"] not in vessels.HANDLED:
      assert shape.handle_mesh is None and shape.handle_angle is None
      assert _genus(shape.mesh) == 0, shape.name
      continue
    handle = shape.handle_mesh
    assert shape.handle_angle == 0.0
    assert handle.is_watertight and handle.volume > 0, shape.name
    assert handle.center_mass[0] > shape.axis_point[0] + 0.2, shape.name
    assert abs(handle.center_mass[1]) < 0.02, shape.name
    # A closed loop makes a hole; an open hook touches the body only at
    # its top.
    if p["handle"] == "hook":
      assert _genus(shape.mesh) == 0, shape.name
    else:
      assert _genus(shape.mesh) >= 1, shape.name
    # Area-weighted samples just inside the handle's surface lie inside
    # the solid (the end caps on the body wall: a set of measure ~0).
    points, face = trimesh.sample.sample_surface(handle, 400, seed=p["seed"])
    inside = shape.mesh.contains(points - 1e-4 * handle.face_normals[face])
    assert inside.mean() >= 0.99, shape.name
    assert handle.bounds[1, 0] == pytest.approx(shape.mesh.bounds[1, 0])


def test_plain_bodies_are_symmetric_about_the_axis(family):
  # Without a warp the body is revolved in SEGMENTS steps: turning it by
  # one step maps its vertices (away from a handle) onto vertices.
  plain = [s for s in family[0]
           if s.params["uneven"] == 0 and s.params["spout"] == 0]
  assert len(plain) >= 5
  for shape in plain[:12]:
    vertices = shape.mesh.vertices
    far = vertices[vertices[:, 0] < shape.axis_point[0] - 0.1]
    turn = shape.rotation(2 * np.pi / vessels.SEGMENTS)
    turned = far @ turn[:3, :3].T + turn[:3, 3]
    distance, _ = scipy.spatial.cKDTree(vertices).query(turned)
    assert np.median(distance) < 1e-6, shape.name


def test_triangle_counts(family):
  # The cost per object is measured, not asserted (a shared machine's
  # timings drift): see the module docstring of jaxsc.shapes.vessels.
  shapes, _ = family
  faces = [len(shape.mesh.faces) for shape in shapes]
  assert 2_000 <= min(faces) and max(faces) <= 30_000


def test_kind_shares():
  params = [vessels.sample_vessel_params(s) for s in PARAM_SEEDS]
  counts = collections.Counter(p.kind for p in params)
  assert set(counts) == set(vessels.KINDS)
  assert counts["jug"] / len(params) >= 0.05
  plain = counts["cup"] + counts["tumbler"] + counts["bowl"]
  assert plain / len(params) >= 0.15
  for p in params:
    assert (p.handle == "none") == (p.kind not in vessels.HANDLED)
    assert (p.spout > 0) == (p.kind == "jug")
  styles = collections.Counter(p.handle for p in params)
  assert set(styles) == set(vessels.STYLES) - set(vessels.HELD_OUT_STYLES)


def test_train_ranges():
  params = [vessels.sample_vessel_params(s) for s in PARAM_SEEDS]
  for p in params:
    lo, hi = vessels.TRAIN_ASPECT[p.kind]
    assert lo <= p.aspect <= hi, p.seed
    lo, hi = vessels.TRAIN_WALL[p.kind]
    assert lo <= p.wall_share <= hi, p.seed
    assert 0.02 <= p.wall_share <= 0.065
    assert 0.05 <= p.size_m <= 0.25
    assert p.handle not in vessels.HELD_OUT_STYLES
    assert not {"held_out_style", "extreme_aspect", "extreme_wall"} & set(
        vessels.shape_tags(p))
  vessels_ = [p for p in params if p.kind != "bowl"]
  aspects = [p.aspect for p in vessels_]
  assert min(aspects) < 0.75 and max(aspects) > 1.45
  sizes = [p.size_m for p in params]
  assert min(sizes) < 0.06 and max(sizes) > 0.22
  assert {p.profile for p in params} == set(bodies.PROFILES)
  assert {p.foot for p in params} == set(bodies.FEET)
  assert {p.rim for p in params} == set(bodies.RIMS)
  assert 0.4 < np.mean([p.uneven > 0 for p in params]) < 0.8
  handled = [p for p in params if p.handle != "none"]
  centres = [(p.top + p.low) / 2 / p.height for p in handled
             if p.handle != "hook"]
  assert min(centres) < 0.4 and max(centres) > 0.6
  reach = [p.reach / p.radius for p in handled]
  assert min(reach) < 0.5 and max(reach) > 1.0
  span = [(p.top - p.low) / p.height for p in handled]
  assert min(span) < 0.3 and max(span) > 0.7
  tags = collections.Counter(t for p in params for t in vessels.shape_tags(p))
  for tag in ("thin-walled", "squat", "tall", "open_handle", "low_handle",
              "high_handle", "spout", "uneven"):
    assert tags[tag] >= 5, tag


def test_stress_split_leaves_the_train_ranges():
  params = [vessels.sample_vessel_params(s, "stress") for s in PARAM_SEEDS]
  counts = collections.Counter()
  for p in params:
    tags = set(vessels.shape_tags(p))
    lo, hi = vessels.TRAIN_ASPECT[p.kind]
    wide_aspect = not lo <= p.aspect <= hi
    lo, hi = vessels.TRAIN_WALL[p.kind]
    wide_wall = not 0.02 <= p.wall_share <= 0.065
    held_out = p.handle in vessels.HELD_OUT_STYLES
    assert wide_aspect or wide_wall or held_out, p.seed
    assert ("extreme_aspect" in tags) == wide_aspect
    assert ("extreme_wall" in tags) == (not lo <= p.wall_share <= hi)
    assert ("held_out_style" in tags) == held_out
    if wide_aspect and p.kind != "bowl":
      assert 0.6 <= p.aspect <= 1.8 and not 0.7 <= p.aspect <= 1.5
    assert 0.015 <= p.wall_share <= 0.08
    counts.update(tags & {"extreme_aspect", "extreme_wall",
                          "held_out_style"})
  assert min(counts.values()) >= 30, counts
  # The same seed in the two splits gives different objects.
  assert vessels.sample_vessel_params(3) != params[3]


def test_same_seed_same_vessel():
  for seed, split in ((4, "train"), (5, "train"), (0, "stress")):
    a = vessels.make_vessel(seed, split)
    b = vessels.make_vessel(seed, split)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
    assert a.params == b.params
  assert vessels.make_vessel(4).name == "vessel_00004"
  assert vessels.make_vessel(0, "stress").name == "vessel_stress_00000"
  assert vessels.make_vessel(4).mesh.volume != pytest.approx(
      vessels.make_vessel(6).mesh.volume)


def test_params_are_json_and_rebuild_the_vessel():
  shape = vessels.make_vessel(5)  # a jug: uneven, with a spout
  encoded = json.loads(json.dumps(shape.params))
  assert encoded["family"] == "procedural_vessel"
  assert encoded["kind"] == "jug" and "spout" in encoded["tags"]
  fields = {f.name for f in dataclasses.fields(vessels.VesselParams)}
  rebuilt = vessels.build_vessel(vessels.VesselParams(
      **{k: v for k, v in encoded.items() if k in fields}))
  np.testing.assert_allclose(rebuilt.mesh.vertices, shape.mesh.vertices)


def test_spout_is_opposite_the_handle():
  for seed in (5, 28, 42):
    p = vessels.sample_vessel_params(seed)
    assert p.kind == "jug"
    shape = vessels.build_vessel(p)
    v = shape.mesh.vertices - shape.axis_point
    rim = v[v[:, 2] > v[:, 2].max() - 0.1]
    scale = shape.params["scale"]
    sideways = np.abs(rim[:, 1]).max()
    assert -rim[:, 0].min() > sideways + 0.5 * p.spout * p.radius * scale
    # It rises at least as high as the rest of the rim.
    front = rim[rim[:, 0] < -sideways]
    side = rim[np.abs(rim[:, 1]) > 0.9 * sideways]
    assert front[:, 2].max() >= side[:, 2].max()


def test_uneven_surface_stays_within_its_amplitude():
  p = next(vessels.sample_vessel_params(s) for s in range(100)
           if vessels.sample_vessel_params(s).kind == "tumbler"
           and vessels.sample_vessel_params(s).uneven > 0.005)
  even = dataclasses.replace(p, uneven=0.0)
  a = bodies.body_section(even).revolve(vessels.SEGMENTS)
  vertices = handles.to_trimesh(a, "body").vertices
  warped = bodies.uneven_warp(p, vertices)
  r0 = np.hypot(*vertices[:, :2].T)
  keep = r0 > 0.1 * p.radius
  ratio = np.hypot(*warped[keep, :2].T) / r0[keep]
  assert np.abs(ratio - 1).max() <= p.uneven + 1e-12
  assert np.abs(ratio - 1).max() > 0.3 * p.uneven
  np.testing.assert_array_equal(warped[:, 2], vertices[:, 2])


def test_handle_paths_stay_clear_of_self_intersection():
  # The tube folds where the path bends tighter than half its thickness.
  seen = set()
  for split in vessels.SPLITS:
    for seed in range(150):
      p = vessels.sample_vessel_params(seed, split)
      if p.handle == "none":
        continue
      seen.add(p.handle)
      path, scale = handles.handle_path(
          p, lambda z, p=p: bodies.outer_radius(p, z))
      a, b, c = path[:-2], path[1:-1], path[2:]
      cross = np.abs((b - a)[:, 0] * (c - a)[:, 1]
                     - (b - a)[:, 1] * (c - a)[:, 0])
      sides = (np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - b, axis=1)
               * np.linalg.norm(c - a, axis=1))
      curvature = 2 * cross / sides
      assert np.max(curvature * scale[1:-1]) * 0.5 * p.thickness < 1.0, (
          split, seed)
      if p.handle == "hook":  # the free tip keeps clear of the body
        tip = path[-1, 0] - bodies.outer_radius(p, path[-1:, 1])[0]
        assert tip > 0.5 * p.thickness, (split, seed)
  assert seen == set(handles.STYLES)


def test_shape_tags_follow_the_params():
  p = vessels.sample_vessel_params(0)
  squat = dataclasses.replace(p, height=0.7 * 2 * p.radius)
  assert "squat" in vessels.shape_tags(squat)
  assert "tall" not in vessels.shape_tags(squat)
  tall = dataclasses.replace(p, height=1.45 * 2 * p.radius)
  assert "tall" in vessels.shape_tags(tall)
  thin = dataclasses.replace(p, wall=0.025 * 2 * p.radius)
  assert "thin-walled" in vessels.shape_tags(thin)
  assert vessels.shape_tags(p)[0] == p.kind


def test_bad_input_is_refused():
  with pytest.raises(ValueError, match="seed"):
    vessels.sample_vessel_params(-1)
  with pytest.raises(ValueError, match="split"):
    vessels.sample_vessel_params(0, "test")
  good = vessels.sample_vessel_params(0)
  with pytest.raises(ValueError, match="profile"):
    dataclasses.replace(good, profile="cubic")
  with pytest.raises(ValueError, match="wall"):
    dataclasses.replace(good, wall=good.radius)
  with pytest.raises(ValueError, match="handle"):
    dataclasses.replace(good, kind="bowl")
