"""Depth, normal and face-index images of a mesh, by ray casting.

`Renderer` builds an Embree scene (embreex) for one mesh once, as trimesh's
`ray_pyembree` intersector does, without importing trimesh. A render
under another object pose moves the rays into the object frame instead of
moving the mesh, so posing an object (the ~37 rotated poses of the
uncertain-region labels) never rebuilds the BVH. Only the pixels inside the
projection of the mesh's bounding box are cast.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxsc.geometry import cameras
from jaxsc.meshing.mesh import Mesh

# Rays are only cast when every bounding-box corner lies at least this far
# in front of the camera (metres); otherwise the whole image is cast.
_NEAR = 1e-6


@dataclasses.dataclass(frozen=True)
class Render:
  """What a camera sees of a mesh.

  Attributes:
    depth: `(h, w)` float32 z-depth in metres, 0 = no hit.
    normals: `(h, w, 3)` float32 unit face normals in the camera frame,
      turned to face the camera; 0 where there is no hit.
    face: `(h, w)` int32 index of the hit face, -1 = no hit.
  """

  depth: np.ndarray
  normals: np.ndarray
  face: np.ndarray

  @property
  def hit(self) -> np.ndarray:
    """`(h, w)` bool, True where a ray hit the mesh."""
    return self.face >= 0


def empty_render(intrinsics: cameras.Intrinsics) -> Render:
  """A render without any hit.

  Args:
    intrinsics: the camera whose image size to use.

  Returns:
    A `Render` with `(h, w)` zero depth, zero normals and face -1.
  """
  h, w = intrinsics.shape
  return Render(depth=np.zeros((h, w), np.float32),
                normals=np.zeros((h, w, 3), np.float32),
                face=np.full((h, w), -1, np.int32))


def composite(renders: list[Render]) -> tuple[Render, np.ndarray]:
  """Z-buffers several renders of one camera into one image.

  Args:
    renders: renders of the same image size.

  Returns:
    render: per pixel, the nearest hit among `renders`.
    source: `(h, w)` int32 index into `renders` of that hit, -1 = none.
  """
  if not renders:
    raise ValueError("composite: no render given")
  depth = np.stack([np.where(r.hit, r.depth, np.inf) for r in renders])
  source = np.argmin(depth, axis=0).astype(np.int32)
  source[np.isinf(depth.min(axis=0))] = -1
  pick = np.maximum(source, 0)[None]
  stacked = Render(
    depth=np.take_along_axis(np.stack([r.depth for r in renders]), pick,
                             0)[0],
    normals=np.take_along_axis(np.stack([r.normals for r in renders]),
                               pick[..., None], 0)[0],
    face=np.take_along_axis(np.stack([r.face for r in renders]), pick, 0)[0])
  miss = source < 0
  stacked.depth[miss], stacked.normals[miss], stacked.face[miss] = 0, 0, -1
  return stacked, source


def _pixel_box(corners_cam: np.ndarray, intrinsics: cameras.Intrinsics
               ) -> tuple[int, int, int, int] | None:
  """`(u0, u1, v0, v1)`, inclusive-exclusive, covering projected corners.

  Returns None when a corner is not in front of the camera (the box is then
  unbounded and the caller casts every pixel).
  """
  if (corners_cam[:, 2] <= _NEAR).any():
    return None
  uv, _ = cameras.project(corners_cam, intrinsics)
  # One pixel of margin: a face may cover a pixel centre beyond the
  # rounded box edge.
  u0 = max(0, int(np.floor(uv[:, 0].min())) - 1)
  v0 = max(0, int(np.floor(uv[:, 1].min())) - 1)
  u1 = min(intrinsics.width, int(np.ceil(uv[:, 0].max())) + 2)
  v1 = min(intrinsics.height, int(np.ceil(uv[:, 1].max())) + 2)
  return u0, u1, v0, v1


class Renderer:
  """Ray-casts one mesh from any camera under any object pose.

  Args:
    mesh: the mesh in its own (object) frame, a `meshing.mesh.Mesh` or a
      trimesh; any triangle soup works.
  """

  def __init__(self, mesh):
    if not hasattr(mesh, "faces") or len(mesh.faces) == 0:
      raise ValueError("Renderer: mesh must be a triangle mesh with faces")
    self.mesh = mesh
    surface = Mesh.of(mesh)
    lo, hi = surface.bounds
    self._scene = _EmbreeScene(surface, lo, hi)
    self._v0 = surface.triangles[:, 0]
    self._face_normals = surface.face_normals
    self._corners = np.array([[x, y, z] for x in (lo[0], hi[0])
                              for y in (lo[1], hi[1])
                              for z in (lo[2], hi[2])])

  def render(self, intrinsics: cameras.Intrinsics,
             world_to_camera: np.ndarray,
             object_to_world: np.ndarray | None = None) -> Render:
    """Renders the mesh.

    Args:
      intrinsics: the camera (use `intrinsics.scaled(f)` for a cheaper,
        coarser image).
      world_to_camera: `(4, 4)` rigid extrinsic.
      object_to_world: `(4, 4)` affine pose of the mesh (rotation, translation
        and any positive scale or stretch); identity if None.

    Returns:
      The `Render` of the image `(intrinsics.height, intrinsics.width)`.
    """
    object_to_camera = np.asarray(world_to_camera, dtype=np.float64)
    if object_to_world is not None:
      object_to_camera = object_to_camera @ np.asarray(object_to_world,
                                                       dtype=np.float64)
    box = _pixel_box(cameras.apply_transform(object_to_camera, self._corners),
                     intrinsics)
    if box is None:
      box = (0, intrinsics.width, 0, intrinsics.height)
    out = empty_render(intrinsics)
    u0, u1, v0, v1 = box
    if u0 >= u1 or v0 >= v1:
      return out
    vv, uu = np.mgrid[v0:v1, u0:u1]
    pixels = np.stack([uu.ravel(), vv.ravel()], axis=-1)
    rays_cam = cameras.pixel_rays(intrinsics, pixels)
    face, depth = self._cast(np.linalg.inv(object_to_camera), rays_cam)
    hit = face >= 0
    normals = self._camera_normals(object_to_camera, face[hit],
                                   rays_cam[hit])
    rows, cols = pixels[hit, 1], pixels[hit, 0]
    out.depth[rows, cols] = depth[hit]
    out.normals[rows, cols] = normals
    out.face[rows, cols] = face[hit]
    return out

  def _cast(self, camera_to_object: np.ndarray, rays_cam: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Face index and z-depth of each camera ray's first hit (-1, 0: miss).

    The rays keep unit camera-frame z, so the line parameter of the hit is
    its z-depth, and it survives the affine map into the object frame.
    """
    origin = camera_to_object[:3, 3]
    dirs = cameras.apply_rotation(camera_to_object, rays_cam)
    origins = np.broadcast_to(origin, dirs.shape)
    face = np.asarray(self._scene.first_hits(origins, dirs), dtype=np.int32)
    depth = np.zeros(len(face))
    hit = face >= 0
    n = self._face_normals[face[hit]]
    # Embree works in float32; the hit is recomputed exactly on the plane
    # of the face it reports.
    num = np.einsum("ij,ij->i", n, self._v0[face[hit]] - origin)
    den = np.einsum("ij,ij->i", n, dirs[hit])
    depth[hit] = num / den
    bad = hit.copy()
    bad[hit] = ~(np.isfinite(depth[hit]) & (depth[hit] > 0))
    face[bad], depth[bad] = -1, 0.0
    return face, depth.astype(np.float32)

  def _camera_normals(self, object_to_camera: np.ndarray, face: np.ndarray,
                      rays_cam: np.ndarray) -> np.ndarray:
    """Unit camera-frame normals of hit faces, turned towards the camera."""
    # Normals transform with the inverse transpose of the linear part, so
    # stretched objects keep normals perpendicular to their faces.
    linear_inv_t = np.linalg.inv(object_to_camera[:3, :3]).T
    normals = self._face_normals[face] @ linear_inv_t.T
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    facing = np.einsum("ij,ij->i", normals, rays_cam) > 0
    normals[facing] *= -1
    return normals.astype(np.float32)


class _EmbreeScene:
  """First hits on a mesh, as trimesh's `RayMeshIntersector.intersects_first`
  computes them (the same float32 rounding, so the same faces are hit).

  Embree works in float32, so the mesh is moved to start at the origin and
  scaled to a diagonal of 100 first, and each ray with it.
  """

  def __init__(self, mesh: Mesh, lo: np.ndarray, hi: np.ndarray):
    """`lo`, `hi`: `(3,)` corners of the mesh's bounds (`Mesh.bounds`)."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    self._scale = 100.0 / float(np.linalg.norm(hi - lo))
    self._origin = mesh.vertices.min(axis=0)
    self._scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene=self._scene,
                 vertices=((mesh.vertices - self._origin)
                           * self._scale).astype(np.float32),
                 indices=mesh.faces.astype(np.int32))

  def first_hits(self, origins: np.ndarray, directions: np.ndarray
                 ) -> np.ndarray:
    """`(n,)` index of the face each ray hits first, -1 for none.

    Args:
      origins: `(n, 3)` ray origins.
      directions: `(n, 3)` ray directions (any length).
    """
    origins = np.array(origins, np.float32)
    directions = np.array(directions, np.float32)
    norm = np.sqrt(np.dot(directions * directions, [1.0, 1.0, 1.0]))
    norm[norm > 1e-13] **= -1
    directions = directions * norm.reshape((-1, 1))
    scaled = (origins.astype(np.float64) - self._origin) * self._scale
    return self._scene.run(scaled.astype(np.float32),
                           directions.astype(np.float32))
