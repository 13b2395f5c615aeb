"""Tests of jaxsc.render.raycast: analytic spheres, planes, ellipsoids."""

import numpy as np
import pytest
import trimesh

from jaxsc.geometry import cameras
from jaxsc.meshing.mesh import Mesh
from jaxsc.render import raycast

_INTR = cameras.KINECT.scaled(0.25)  # 160x120 keeps the tests fast


def _pixel_grid(intr):
  v, u = np.mgrid[0:intr.height, 0:intr.width]
  return np.stack([u.ravel(), v.ravel()], axis=-1)


def _sphere_depth(intr, center_cam, radius):
  """Analytic z-depth of a sphere per pixel: |t d - c| = r, d = (x, y, 1)."""
  rays = cameras.pixel_rays(intr, _pixel_grid(intr))
  a = np.einsum("ij,ij->i", rays, rays)
  b = rays @ center_cam
  disc = b * b - a * (center_cam @ center_cam - radius**2)
  depth = np.where(disc > 0, (b - np.sqrt(np.maximum(disc, 0))) / a, 0.0)
  # Relative margin of each ray from the silhouette (1 = centre, 0 = edge).
  margin = np.sqrt(np.maximum(disc, 0)) / np.abs(b)
  return depth.reshape(intr.shape), margin.reshape(intr.shape)


@pytest.fixture(scope="module")
def unit_sphere():
  return raycast.Renderer(trimesh.creation.icosphere(subdivisions=5))


def _check_sphere(image, intr, center_cam, radius):
  depth, margin = _sphere_depth(intr, center_cam, radius)
  inside = margin > 0.05
  outside = depth == 0
  assert inside.sum() > 200
  assert image.hit[inside].all() and not image.hit[outside].any()
  # The icosphere is inscribed: its faces lie at most r (1 - cos(edge / 2))
  # inside the sphere, 2e-4 r for 5 subdivisions, more along grazing rays.
  np.testing.assert_allclose(image.depth[inside], depth[inside],
                             atol=2e-3 * radius)
  rays = cameras.pixel_rays(intr, _pixel_grid(intr)).reshape(*intr.shape, 3)
  hit_points = rays[inside] * image.depth[inside][:, None]
  normals_ref = (hit_points - center_cam) / radius
  normals_ref /= np.linalg.norm(normals_ref, axis=-1, keepdims=True)
  cos = np.einsum("ij,ij->i", image.normals[inside], normals_ref)
  assert cos.min() > np.cos(np.deg2rad(2.0))


def test_sphere_depth_and_normals_match_closed_form():
  center_cam, radius = np.array([0.02, -0.01, 0.5]), 0.08
  mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
  world_to_camera = np.eye(4)
  world_to_camera[:3, 3] = center_cam
  image = raycast.Renderer(mesh).render(_INTR, world_to_camera)
  assert image.depth.dtype == np.float32 and image.face.dtype == np.int32
  _check_sphere(image, _INTR, center_cam, radius)


def test_object_pose_moves_rays_not_mesh(unit_sphere, monkeypatch):
  builds = []
  original = raycast._EmbreeScene

  class CountingWrap(original):
    def __init__(self, *args, **kwargs):
      builds.append(1)
      super().__init__(*args, **kwargs)

  monkeypatch.setattr(raycast, "_EmbreeScene", CountingWrap)
  renderer = raycast.Renderer(trimesh.creation.icosphere(subdivisions=5))
  world_to_camera = cameras.look_at((0.6, 0.2, 0.3), (0.0, 0.0, 0.0))
  for center_world, radius in [((0.0, 0.0, 0.0), 0.1),
                               ((0.03, -0.02, 0.05), 0.06)]:
    object_to_world = np.diag([radius, radius, radius, 1.0])
    object_to_world[:3, 3] = center_world
    image = renderer.render(_INTR, world_to_camera, object_to_world)
    center_cam = cameras.apply_transform(world_to_camera,
                                         np.asarray(center_world))
    _check_sphere(image, _INTR, center_cam, radius)
  assert len(builds) == 1


def test_plane_depth_and_normals_are_exact():
  plane = trimesh.Trimesh(
    vertices=[[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]],
    faces=[[0, 1, 2], [0, 2, 3]])
  world_to_camera = cameras.look_at((0.4, -0.3, 0.5), (0.0, 0.1, 0.0),
                                    roll=0.2)
  image = raycast.Renderer(plane).render(_INTR, world_to_camera)
  camera_to_world = cameras.invert_rigid(world_to_camera)
  rays_world = cameras.apply_rotation(
    camera_to_world, cameras.pixel_rays(_INTR, _pixel_grid(_INTR)))
  eye_z = camera_to_world[2, 3]
  # Unit-z camera rays: the plane parameter t is the z-depth itself.
  t = -eye_z / rays_world[:, 2]
  expected = np.where(t > 0, t, 0.0).reshape(_INTR.shape)
  assert image.hit.sum() > 0.5 * image.hit.size
  np.testing.assert_allclose(image.depth, expected, rtol=1e-5, atol=1e-6)
  up_cam = world_to_camera[:3, :3] @ (0, 0, 1)
  np.testing.assert_allclose(image.normals[image.hit],
                             np.broadcast_to(up_cam, (image.hit.sum(), 3)),
                             atol=1e-6)


def test_stretched_sphere_normals_follow_ellipsoid_gradient(unit_sphere):
  axes = np.array([0.05, 0.05, 0.09])
  object_to_world = np.diag([*axes, 1.0])
  world_to_camera = cameras.look_at((0.5, 0.1, 0.3), (0.0, 0.0, 0.0))
  image = unit_sphere.render(_INTR, world_to_camera, object_to_world)
  rays = cameras.pixel_rays(_INTR, _pixel_grid(_INTR)).reshape(*_INTR.shape,
                                                               3)
  points_cam = rays[image.hit] * image.depth[image.hit][:, None]
  points_world = cameras.apply_transform(
    cameras.invert_rigid(world_to_camera), points_cam)
  # On the ellipsoid (within tessellation error) ...
  radius = np.linalg.norm(points_world / axes, axis=-1)
  assert np.all(radius < 1.0 + 1e-6) and np.all(radius > 0.99)
  # ... with normals along the gradient (x/a^2, y/b^2, z/c^2), where the
  # surface is not seen at a grazing angle.
  grad = world_to_camera[:3, :3] @ (points_world / axes**2).T
  grad = (grad / np.linalg.norm(grad, axis=0)).T
  cos = np.abs(np.einsum("ij,ij->i", image.normals[image.hit], grad))
  view = np.abs(np.einsum("ij,ij->i", grad, points_cam)) / np.linalg.norm(
    points_cam, axis=-1)
  assert cos[view > 0.3].min() > np.cos(np.deg2rad(3.0))


def test_normals_are_unit_and_face_the_camera(unit_sphere):
  world_to_camera = cameras.look_at((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
  # The camera sits inside the sphere: it sees the inner faces, and the
  # normals must still be turned towards it.
  inside = unit_sphere.render(_INTR, world_to_camera,
                              np.diag([0.5, 0.5, 0.5, 1.0]))
  assert inside.hit.all()
  rays = cameras.pixel_rays(_INTR, _pixel_grid(_INTR)).reshape(*_INTR.shape,
                                                               3)
  for image in (inside, unit_sphere.render(_INTR, cameras.look_at(
      (3.0, 0.0, 0.0), (0.0, 0.0, 0.0)))):
    normals = image.normals[image.hit]
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0,
                               atol=1e-5)
    assert (np.einsum("ij,ij->i", normals, rays[image.hit]) < 0).all()


def test_bbox_window_equals_casting_every_pixel():
  mesh = trimesh.creation.torus(major_radius=0.04, minor_radius=0.012)
  renderer = raycast.Renderer(mesh)
  world_to_camera = cameras.look_at((0.25, -0.1, 0.15), (0.01, 0.0, 0.0),
                                    roll=0.3)
  image = renderer.render(_INTR, world_to_camera)
  camera_to_world = cameras.invert_rigid(world_to_camera)
  rays = cameras.apply_rotation(camera_to_world,
                                cameras.pixel_rays(_INTR, _pixel_grid(_INTR)))
  origins = np.broadcast_to(camera_to_world[:3, 3], rays.shape)
  face = mesh.ray.intersects_first(origins, rays).reshape(_INTR.shape)
  assert (face >= 0).sum() > 200
  np.testing.assert_array_equal(image.hit, face >= 0)


def test_scaled_intrinsics_render_a_coarser_same_view():
  mesh = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
  renderer = raycast.Renderer(mesh)
  world_to_camera = cameras.look_at((0.0, -0.5, 0.0), (0.0, 0.0, 0.0))
  full = renderer.render(cameras.KINECT, world_to_camera)
  coarse = renderer.render(cameras.KINECT.scaled(0.25), world_to_camera)
  assert coarse.depth.shape == (120, 160)
  assert coarse.hit.sum() == pytest.approx(full.hit.sum() / 16, rel=0.05)
  # The box face seen head-on is at 0.45 m in both.
  np.testing.assert_allclose(full.depth[full.hit], 0.45, atol=1e-6)
  np.testing.assert_allclose(coarse.depth[coarse.hit], 0.45, atol=1e-6)


def test_object_outside_view_or_behind_camera_renders_nothing(unit_sphere):
  looking_away = cameras.look_at((0.0, 0.0, 0.0), (-1.0, 0.0, 0.0))
  shifted = np.diag([0.1, 0.1, 0.1, 1.0])
  shifted[:3, 3] = (1.0, 0.0, 0.0)
  assert not unit_sphere.render(_INTR, looking_away, shifted).hit.any()
  sideways = cameras.look_at((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
  assert not unit_sphere.render(_INTR, sideways, shifted).hit.any()


def test_composite_keeps_nearest_hit():
  near = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
  far = trimesh.creation.box(extents=(0.2, 0.2, 0.01))
  world_to_camera = cameras.look_at((0.0, 0.0, 0.5), (0.0, 0.0, 0.0),
                                    up=(0.0, 1.0, 0.0))
  far_pose = np.eye(4)
  far_pose[2, 3] = -0.1
  a = raycast.Renderer(near).render(_INTR, world_to_camera)
  b = raycast.Renderer(far).render(_INTR, world_to_camera, far_pose)
  image, source = raycast.composite([a, b])
  np.testing.assert_array_equal(source == 0, a.hit)
  np.testing.assert_array_equal(source == 1, b.hit & ~a.hit)
  np.testing.assert_allclose(image.depth[a.hit], 0.475, atol=1e-6)
  np.testing.assert_allclose(image.depth[source == 1], 0.595, atol=1e-6)
  assert (image.face[source < 0] == -1).all()


def test_first_hits_equal_trimesh_intersector():
  """The Embree scene built without trimesh hits the faces trimesh's
  intersector hits, a Mesh renders as its trimesh does, and normals and
  bounds follow trimesh's rules (a degenerate face gets a zero normal)."""
  sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
  sphere.apply_translation((0.1, -0.2, 1.5))
  rng = np.random.default_rng(3)
  origins = rng.normal(size=(4000, 3)) * 0.05
  dirs = (0.4 * rng.normal(size=(4000, 3))
          + np.array([0.1, -0.2, 1.5]) - origins)
  light = Mesh.of(sphere)
  ours = raycast._EmbreeScene(light, *light.bounds).first_hits(origins, dirs)
  theirs = trimesh.ray.ray_pyembree.RayMeshIntersector(
    sphere).intersects_first(origins, dirs)
  assert (ours >= 0).sum() > 1000 and (ours < 0).sum() > 100
  np.testing.assert_array_equal(ours, theirs)
  a = raycast.Renderer(sphere).render(_INTR, np.eye(4))
  b = raycast.Renderer(Mesh.of(sphere)).render(_INTR, np.eye(4))
  np.testing.assert_array_equal(a.face, b.face)
  np.testing.assert_array_equal(a.depth, b.depth)
  flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0],
                          [5, 5, 5]], [[0, 1, 2], [0, 1, 3]], process=False)
  np.testing.assert_array_equal(Mesh.of(flat).face_normals,
                                flat.face_normals)
  np.testing.assert_array_equal(Mesh.of(flat).bounds, flat.bounds)


def test_renderer_rejects_empty_mesh():
  with pytest.raises(ValueError, match="faces"):
    raycast.Renderer(trimesh.Trimesh())
