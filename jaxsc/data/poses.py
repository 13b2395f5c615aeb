"""Pose hypotheses about the symmetry axis: rendering and consistency.

The object turned by each pose angle is rendered from a view's camera at
low resolution, in a window that covers every pose; a pose is consistent
with the view when its depth image matches the reference pose's. Two tests:
`depth_consistency` (jaxsc's, the default) and `chamfer_consistency` (the
official Chamfer-L1 test, for comparison); see `uncertain.py` for why.

Depths and sizes are in the view's units (metres).
"""

from __future__ import annotations

import numpy as np
import scipy.ndimage
import scipy.spatial

from jaxsc.data.orbit import cylindrical
from jaxsc.geometry import cameras
from jaxsc.render import raycast
from jaxsc.shapes.shape import Shape


def pose_angles(step_deg: float) -> np.ndarray:
  """`(k,)` float64 angles of a full turn in radians, 0 (the reference)
  first.

  Raises:
    ValueError: if `step_deg` does not divide 360.
  """
  steps = 360.0 / step_deg if step_deg > 0 else 0.5
  if abs(steps - round(steps)) > 1e-9:
    raise ValueError(f"step_deg must divide 360, got {step_deg}")
  return np.deg2rad(np.arange(round(steps)) * step_deg)


def object_size(shape: Shape, object_to_world: np.ndarray) -> float:
  """The posed object's max bounding-box extent, in world units."""
  posed = cameras.apply_transform(object_to_world, shape.mesh.vertices)
  return float(np.ptp(posed, axis=0).max())


def pose_camera(shape: Shape, view, pose_pixels: int) -> cameras.Intrinsics:
  """A low-resolution camera cropped to where any pose can project.

  The window bounds the projection of the swept envelope (a cylinder about
  the axis through the farthest vertex), so a part that swings out of the
  reference silhouette is still seen.
  """
  object_to_camera = view.world_to_camera @ view.object_to_world
  cylinder = _envelope_cylinder(shape)
  uv, _ = cameras.project(
    cameras.apply_transform(object_to_camera, cylinder), view.intrinsics)
  if not np.isfinite(uv).all():
    raise ValueError("pose_camera: the object reaches behind the camera")
  span = float(np.ptp(uv, axis=0).max())
  factor = min(1.0, pose_pixels / max(span, 1.0))
  low = view.intrinsics.scaled(factor)
  uv_low = (uv + 0.5) * factor - 0.5
  u0, v0 = np.floor(uv_low.min(axis=0)).astype(int) - 1
  u1, v1 = np.ceil(uv_low.max(axis=0)).astype(int) + 2
  u0, v0 = max(u0, 0), max(v0, 0)
  u1, v1 = min(u1, low.width), min(v1, low.height)
  if u1 <= u0 or v1 <= v0:
    raise ValueError("pose_camera: the object is outside the image")
  return cameras.Intrinsics(fx=low.fx, fy=low.fy, cx=low.cx - u0,
                            cy=low.cy - v0, width=u1 - u0, height=v1 - v0)


def _envelope_cylinder(shape: Shape, count: int = 48) -> np.ndarray:
  """`(2 count, 3)` points on the top and bottom rims of the swept
  cylinder."""
  direction = np.asarray(shape.axis_dir, np.float64)
  direction = direction / np.linalg.norm(direction)
  radius, height = cylindrical(shape.mesh.vertices, shape.axis_point,
                               direction)
  helper = np.eye(3)[np.argmin(np.abs(direction))]
  e1 = np.cross(direction, helper)
  e1 /= np.linalg.norm(e1)
  e2 = np.cross(direction, e1)
  # Secant points of a polygon lie inside the circle; 1/cos(pi/count)
  # makes the polygon circumscribe it.
  r = radius.max() / np.cos(np.pi / count)
  t = np.linspace(0, 2 * np.pi, count, endpoint=False)
  ring = r * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)
  base = np.asarray(shape.axis_point, np.float64)
  return np.concatenate([base + ring + height.min() * direction,
                         base + ring + height.max() * direction])


def render_poses(renderer: raycast.Renderer, shape: Shape, view,
                 intrinsics: cameras.Intrinsics,
                 angles: np.ndarray) -> np.ndarray:
  """Depth images of the object turned by each angle, from the view's
  camera.

  Args:
    renderer: `Renderer(shape.mesh)`, reused for every pose.
    shape: the object.
    view: a `jaxsc.data.views.View` of it.
    intrinsics: the (low-resolution) camera to render with.
    angles: `(k,)` radians.

  Returns:
    `(k, h, w)` float32 z-depth, 0 = background.
  """
  return np.stack([
    renderer.render(intrinsics, view.world_to_camera,
                    view.object_to_world @ shape.rotation(a)).depth
    for a in angles])


def _hit_range(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Per pixel, the min and max depth of hits among its 3x3 neighbours."""
  hit = depth > 0
  size = (1,) * (depth.ndim - 2) + (3, 3)
  lo = scipy.ndimage.minimum_filter(np.where(hit, depth, np.inf), size=size,
                                    mode="constant", cval=np.inf)
  hi = scipy.ndimage.maximum_filter(np.where(hit, depth, -np.inf),
                                    size=size, mode="constant",
                                    cval=-np.inf)
  return lo, hi


def _unexplained(depth: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 tol: float) -> np.ndarray:
  """Hit pixels of `depth` that no neighbouring hit of the other image
  explains within `tol`."""
  hit = depth > 0
  return hit & ~((depth >= lo - tol) & (depth <= hi + tol))


def depth_consistency(reference: np.ndarray, poses: np.ndarray, size: float,
                      depth_tolerance: float = 0.02,
                      max_unexplained: float = 0.005) -> np.ndarray:
  """Which poses' depth images match the reference.

  A hit pixel of either image is *unexplained* when no hit among the other
  image's 3x3 neighbours lies within `depth_tolerance` object sizes in
  depth; a pose matches when the unexplained pixels of both images number
  at most `max_unexplained` times the reference's hit pixels.

  Args:
    reference: `(h, w)` z-depth of the reference pose, 0 = background.
    poses: `(k, h, w)` z-depth of each pose.
    size: the object's size, in depth units.
    depth_tolerance: depth slack, object sizes.
    max_unexplained: allowed unexplained fraction.

  Returns:
    `(k,)` bool.
  """
  tol = depth_tolerance * size
  ref_lo, ref_hi = _hit_range(reference)
  pose_lo, pose_hi = _hit_range(poses)
  bad = (_unexplained(poses, ref_lo[None], ref_hi[None], tol).sum((1, 2))
         + _unexplained(reference[None], pose_lo, pose_hi, tol).sum((1, 2)))
  allowed = max_unexplained * max(int((reference > 0).sum()), 1)
  return bad <= allowed


def _cloud(depth: np.ndarray, intrinsics: cameras.Intrinsics) -> np.ndarray:
  return cameras.backproject(depth, intrinsics)[0].astype(np.float64)


def chamfer_consistency(reference: np.ndarray, poses: np.ndarray,
                        intrinsics: cameras.Intrinsics, size: float,
                        tolerance: float = 0.01,
                        extent_guard: float = 0.06) -> np.ndarray:
  """The official test: symmetric Chamfer-L1 and a vertical-extent guard.

  Both clouds are back-projected, divided by the object size and centred on
  the reference's bounding-box centre; a pose fails if its lowest or
  highest image-vertical coordinate grows by more than `extent_guard`, or
  if `(mean NN ref->pose + mean NN pose->ref) / 2 > tolerance` (official:
  0.01 and 0.06).

  Args:
    reference: `(h, w)` z-depth of the reference pose.
    poses: `(k, h, w)` z-depth of each pose.
    intrinsics: the camera of these images.
    size: the object's size, in depth units.
    tolerance: Chamfer-L1 threshold, object sizes.
    extent_guard: allowed relative growth of the vertical extent.

  Returns:
    `(k,)` bool.
  """
  ref = _cloud(reference, intrinsics) / size
  center = 0.5 * (ref.min(axis=0) + ref.max(axis=0))
  ref -= center
  ref_tree = scipy.spatial.cKDTree(ref)
  y_lo, y_hi = ref[:, 1].min(), ref[:, 1].max()
  out = np.zeros(len(poses), bool)
  for i, depth in enumerate(poses):
    cloud = _cloud(depth, intrinsics) / size - center
    if len(cloud) == 0:
      continue
    if (cloud[:, 1].min() / y_lo > 1 + extent_guard
        or cloud[:, 1].max() / y_hi > 1 + extent_guard):
      continue
    to_pose = scipy.spatial.cKDTree(cloud).query(ref, k=1)[0].mean()
    to_ref = ref_tree.query(cloud, k=1)[0].mean()
    out[i] = 0.5 * (to_pose + to_ref) <= tolerance
  return out
