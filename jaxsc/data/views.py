"""Partial views of an object standing on a table, as a robot sees them.

Algorithm 1, lines 1-4: place a canonical shape on the table plane z = 0 of
the world (robot) frame at a random metric size, up-axis stretch and yaw;
put a camera in the upper hemisphere looking at it; render depth and
normals; back-project them to a camera-frame point cloud. The noise of lines
5-10 is `jaxsc.data.augment`; the move to the robot (gravity-aligned) frame
uses `View.camera_to_gravity`.

A shape is anything with the attributes of `jaxsc.shapes.mugs.Shape`:
`mesh` (trimesh, canonical frame: z up, unit max extent), `axis_point`
`(3,)` (a point on the body's vertical symmetry axis) and `handle_angle`
(radians, the handle's azimuth about that axis; 0 = +x; None counts as 0).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import trimesh

from jaxsc.geometry import cameras, frames
from jaxsc.render import raycast


@dataclasses.dataclass(frozen=True)
class ViewConfig:
  """How random robot views are drawn; every range is uniform.

  Attributes:
    elevation_deg: camera elevation above the table plane, degrees. A robot
      looks down at a table; 90 would leave the azimuth undefined.
    distance: camera centre to object centre, metres (a depth camera's
      working range at arm's length).
    roll_deg: camera roll about its optical axis, degrees (mounting error).
    azimuth_deg: camera azimuth about the object's body axis relative to
      its handle, degrees (the object's own yaw is uniform as well).
    size: the object's metric max extent before stretching, metres (paper).
    stretch: max relative stretch along the up axis (paper: +-20 %).
    target_jitter: the look-at point moves off the object centre by up to
      this fraction of the object size, so the object is not always at the
      image centre.
    intrinsics: the depth camera.
    with_table: also render the table plane (points flagged in
      `View.table_mask`); off for training data.
  """

  elevation_deg: tuple[float, float] = (10.0, 80.0)
  distance: tuple[float, float] = (0.4, 1.0)
  roll_deg: tuple[float, float] = (-10.0, 10.0)
  azimuth_deg: tuple[float, float] = (0.0, 360.0)
  size: tuple[float, float] = (0.05, 0.15)
  stretch: float = 0.2
  target_jitter: float = 0.25
  intrinsics: cameras.Intrinsics = cameras.KINECT
  with_table: bool = False

  def __post_init__(self):
    for name in ("elevation_deg", "distance", "roll_deg", "azimuth_deg",
                 "size"):
      lo, hi = getattr(self, name)
      if not lo <= hi:
        raise ValueError(f"ViewConfig.{name}: low {lo} > high {hi}")
    if not (0.0 < self.elevation_deg[0] and self.elevation_deg[1] < 90.0):
      raise ValueError(f"ViewConfig.elevation_deg must lie in (0, 90), got "
                       f"{self.elevation_deg}")
    if not self.distance[0] > 0 or not self.size[0] > 0:
      raise ValueError("ViewConfig: distance and size must be > 0")
    if not 0.0 <= self.stretch < 1.0:
      raise ValueError(f"ViewConfig.stretch must lie in [0, 1), got "
                       f"{self.stretch}")


@dataclasses.dataclass(frozen=True)
class View:
  """One rendered partial view, before any noise.

  Attributes:
    points_cam: `(k, 3)` float32 back-projected points, camera frame.
    normals_cam: `(k, 3)` float32 unit normals, camera frame, facing the
      camera.
    pixels: `(k, 2)` int32 (u, v) of each point.
    table_mask: `(k,)` bool, True for points of the table plane.
    depth: `(h, w)` float32 z-depth image (table included if rendered).
    intrinsics: the camera.
    world_to_camera: `(4, 4)` rigid extrinsic.
    object_to_world: `(4, 4)` canonical object frame -> world: metric
      scale, up-axis stretch, yaw; the object stands on z = 0 with its body
      axis through the world origin.
    camera_to_gravity: `(4, 4)` camera frame -> gravity-aligned frame.
    handle_azimuth: radians in [0, 2 pi): the camera's azimuth about the
      body axis relative to the handle; 0 looks at the handle side, pi
      looks from the far side (handle hidden behind the body).
    elevation: radians, the camera's elevation above the table.
  """

  points_cam: np.ndarray
  normals_cam: np.ndarray
  pixels: np.ndarray
  table_mask: np.ndarray
  depth: np.ndarray
  intrinsics: cameras.Intrinsics
  world_to_camera: np.ndarray
  object_to_world: np.ndarray
  camera_to_gravity: np.ndarray
  handle_azimuth: float
  elevation: float

  @property
  def camera_to_world(self) -> np.ndarray:
    """`(4, 4)` pose of the camera in the world frame."""
    return cameras.invert_rigid(self.world_to_camera)

  @property
  def points_gravity(self) -> np.ndarray:
    """`(k, 3)` float32 points in the gravity-aligned frame."""
    return cameras.apply_transform(self.camera_to_gravity,
                                   self.points_cam).astype(np.float32)


def object_pose(mesh: trimesh.Trimesh, axis_point: np.ndarray, size: float,
                stretch: float, yaw: float) -> np.ndarray:
  """Places a canonical mesh on the table: scale, stretch, yaw, lift.

  Args:
    mesh: the canonical mesh (its bounds define the bottom).
    axis_point: `(3,)` canonical point on the vertical body axis; it lands
      on the world z axis.
    size: metric scale of the canonical unit extent, metres.
    stretch: factor along the up axis (1 = none).
    yaw: rotation about the up axis, radians.

  Returns:
    `(4, 4)` float64 `object_to_world`.
  """
  c, s = np.cos(yaw), np.sin(yaw)
  linear = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag(
    [size, size, size * stretch])
  bottom = np.array([axis_point[0], axis_point[1], mesh.bounds[0, 2]])
  pose = np.eye(4)
  pose[:3, :3] = linear
  pose[:3, 3] = -linear @ bottom
  return pose


@functools.cache
def _table_renderer() -> raycast.Renderer:
  """A 20 m square at z = 0: larger than any view's footprint."""
  half = 10.0
  vertices = [[-half, -half, 0], [half, -half, 0], [half, half, 0],
              [-half, half, 0]]
  return raycast.Renderer(trimesh.Trimesh(vertices=vertices,
                                         faces=[[0, 1, 2], [0, 2, 3]]))


def _direction(azimuth: float, elevation: float) -> np.ndarray:
  ce = np.cos(elevation)
  return np.array([ce * np.cos(azimuth), ce * np.sin(azimuth),
                   np.sin(elevation)])


def synthesize_view_at(shape, handle_azimuth: float, elevation: float,
                       distance: float, *, roll: float = 0.0,
                       size: float = 0.1, stretch: float = 1.0,
                       yaw: float = 0.0, target_offset=(0.0, 0.0, 0.0),
                       intrinsics: cameras.Intrinsics = cameras.KINECT,
                       with_table: bool = False,
                       renderer: raycast.Renderer | None = None) -> View:
  """Renders one deterministic view of a shape standing on the table.

  Args:
    shape: a shape (see the module docstring).
    handle_azimuth: camera azimuth about the body axis relative to the
      handle, radians (pi = handle hidden behind the body).
    elevation: camera elevation above the table, radians, in (0, pi/2).
    distance: camera centre to the object's bbox centre, metres.
    roll: camera roll about its optical axis, radians.
    size: metric size of the canonical unit extent, metres.
    stretch: factor along the up axis.
    yaw: the object's rotation about the world z axis, radians.
    target_offset: `(3,)` world offset of the look-at point from the
      object's bbox centre, metres.
    intrinsics: the camera.
    with_table: also render the table plane z = 0.
    renderer: a cached `Renderer(shape.mesh)`; built here if None.

  Returns:
    The `View`.
  """
  if not 0.0 < elevation < np.pi / 2:
    raise ValueError(f"synthesize_view_at: elevation must lie in (0, pi/2) "
                     f"radians, got {elevation}")
  if renderer is None:
    renderer = raycast.Renderer(shape.mesh)
  elif renderer.mesh is not shape.mesh:
    raise ValueError("synthesize_view_at: renderer was built for another "
                     "mesh than shape.mesh")
  object_to_world = object_pose(shape.mesh, np.asarray(shape.axis_point),
                                size, stretch, yaw)
  center = cameras.apply_transform(object_to_world,
                                   shape.mesh.bounds.mean(axis=0))
  azimuth = yaw + (shape.handle_angle or 0.0) + handle_azimuth
  eye = center + distance * _direction(azimuth, elevation)
  world_to_camera = cameras.look_at(eye, center + np.asarray(target_offset),
                                    roll=roll)
  image = renderer.render(intrinsics, world_to_camera, object_to_world)
  table = np.zeros(intrinsics.shape, bool)
  if with_table:
    image, source = raycast.composite(
      [image, _table_renderer().render(intrinsics, world_to_camera)])
    table = source == 1
  points, pixels = cameras.backproject(image.depth, intrinsics)
  rows, cols = pixels[:, 1], pixels[:, 0]
  return View(
    points_cam=points, normals_cam=image.normals[rows, cols],
    pixels=pixels, table_mask=table[rows, cols], depth=image.depth,
    intrinsics=intrinsics, world_to_camera=world_to_camera,
    object_to_world=object_to_world,
    camera_to_gravity=frames.camera_to_gravity_from_extrinsic(
      cameras.invert_rigid(world_to_camera)),
    handle_azimuth=float(np.mod(handle_azimuth, 2 * np.pi)),
    elevation=float(elevation))


def _uniform_ball(rng: np.random.Generator, radius: float) -> np.ndarray:
  v = rng.normal(size=3)
  return radius * rng.uniform() ** (1 / 3) * v / np.linalg.norm(v)


def synthesize_view(shape, rng: np.random.Generator,
                    config: ViewConfig = ViewConfig(),
                    renderer: raycast.Renderer | None = None) -> View:
  """Renders one random robot view of a shape (Algorithm 1, lines 1-4).

  Args:
    shape: a shape (see the module docstring).
    rng: the random generator; the view is a function of its state.
    config: the distributions.
    renderer: a cached `Renderer(shape.mesh)`; built here if None.

  Returns:
    The `View`.
  """
  size = rng.uniform(*config.size)
  return synthesize_view_at(
    shape,
    handle_azimuth=np.deg2rad(rng.uniform(*config.azimuth_deg)),
    elevation=np.deg2rad(rng.uniform(*config.elevation_deg)),
    distance=rng.uniform(*config.distance),
    roll=np.deg2rad(rng.uniform(*config.roll_deg)),
    size=size,
    stretch=rng.uniform(1 - config.stretch, 1 + config.stretch),
    yaw=rng.uniform(0, 2 * np.pi),
    target_offset=_uniform_ball(rng, config.target_jitter * size),
    intrinsics=config.intrinsics, with_table=config.with_table,
    renderer=renderer)
