"""Antipodal grasp candidates on a triangle mesh.

A candidate starts at a random surface point `p1` with outward normal
`n1`. A ray cast from just inside `p1` along `-n1` leaves the solid at the
opposite contact `p2` (normal `n2`): the line a parallel jaw would close
along. The pair is kept when its width `|p2 - p1|` fits the jaw and both
contacts lie in their friction cones: the closing axis `x = (p2 - p1) /
|p2 - p1|` must be within `atan(mu)` of the inward normal at either
contact,

  x . (-n1) >= cos(atan(mu)),   (-x) . (-n2) >= cos(atan(mu)),

the Coulomb condition for a two-point antipodal grasp (Nguyen 1988). Each
kept pair gives `num_approaches` grasps, their approach directions evenly
spaced around the closing axis from a random start (gripper.py defines
the grasp frame). Ray casting uses trimesh's Embree intersector.

Score, in [0, 1]: `0.5 antipodality + 0.2 width margin + 0.3 centrality`,

  antipodality  (min of the two cosines - cone) / (1 - cone): 1 when both
                normals lie on the closing axis, 0 on the cone's edge;
  width margin  1 - width / max_width: room left in the stroke;
  centrality    1 - min(1, |midpoint - centre| / radius), `radius` half
                the mesh's bounding-box diagonal: grasps near the centre of
                mass hold against gravity and torque.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from jaxsc.grasping.gripper import Grasps, Gripper, grasp_poses

WEIGHTS = {"antipodality": 0.5, "width_margin": 0.2, "centrality": 0.3}

# Rays start this far inside the surface (relative to the mesh's scale) so
# that Embree's float32 test does not report the start triangle again.
_INSET = 1e-5


def friction_cosine(friction: float) -> float:
  """`cos(atan(mu))`: the smallest cosine inside a friction cone of `mu`."""
  if not friction >= 0:
    raise ValueError(f"friction must be >= 0, got {friction}")
  return 1.0 / math.sqrt(1.0 + friction * friction)


def intersector(mesh: trimesh.Trimesh):
  """trimesh's Embree ray intersector for `mesh` (built once, reusable)."""
  if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
    raise ValueError("mesh must be a trimesh.Trimesh with faces")
  return trimesh.ray.ray_pyembree.RayMeshIntersector(mesh)


def first_hits(rays, mesh: trimesh.Trimesh, origins, directions):
  """The first face each ray hits.

  Args:
    rays: `intersector(mesh)`.
    mesh: the mesh it was built on.
    origins: `(k, 3)` ray origins.
    directions: `(k, 3)` unit directions.

  Returns:
    hit: `(k,)` bool.
    points: `(k, 3)` float64 first hits (0 where none).
    normals: `(k, 3)` float64 outward face normals there (0 where none).
  """
  k = len(origins)
  points, normals = np.zeros((k, 3)), np.zeros((k, 3))
  hit = np.zeros(k, bool)
  if k == 0:
    return hit, points, normals
  locations, index_ray, index_tri = rays.intersects_location(
    origins, directions, multiple_hits=False)
  hit[index_ray] = True
  points[index_ray] = locations
  normals[index_ray] = mesh.face_normals[index_tri]
  return hit, points, normals


def perpendicular(axes: np.ndarray) -> np.ndarray:
  """`(g, 3)` unit vectors orthogonal to unit `axes` `(g, 3)`."""
  # Crossing with the world axis least aligned keeps the product far from 0.
  least = np.argmin(np.abs(axes), axis=-1)
  other = np.eye(3)[least]
  out = np.cross(axes, other)
  return out / np.linalg.norm(out, axis=-1, keepdims=True)


def sample_grasps(mesh: trimesh.Trimesh, gripper: Gripper,
                  num_samples: int = 1000, *, rng: np.random.Generator,
                  friction: float = 0.5, num_approaches: int = 8,
                  centre=None, min_width: float = 0.0) -> Grasps:
  """Antipodal grasp candidates on a mesh, best first (module docstring).

  Args:
    mesh: the surface to grasp, outward normals, the poses' frame and
      units; need not be watertight (a completed region's mesh may be cut
      by the grid's box), but contacts are only found where a ray from the
      surface along its inward normal leaves the solid again.
    gripper: the hand; its `max_width` bounds the widths.
    num_samples: surface points tried.
    rng: the source of every random choice.
    friction: Coulomb friction coefficient mu of the friction cones.
    num_approaches: approach directions per contact pair, evenly spaced
      around the closing axis.
    centre: `(3,)` the object's centre for the score; default the centre
      of the mesh's bounding box.
    min_width: contact pairs closer than this are dropped (e.g. noise
      slivers of a reconstruction).

  Returns:
    `Grasps` of `num_approaches` grasps per kept pair, sorted by score,
    highest first.
  """
  if num_samples < 1 or num_approaches < 1:
    raise ValueError(f"num_samples and num_approaches must be >= 1, got "
                     f"{num_samples} and {num_approaches}")
  cone = friction_cosine(friction)
  p1, faces = trimesh.sample.sample_surface(mesh, num_samples, seed=rng)
  n1 = mesh.face_normals[faces]
  inset = _INSET * max(float(mesh.scale), 1e-12)
  hit, p2, n2 = first_hits(intersector(mesh), mesh, p1 - inset * n1, -n1)
  p1, n1, p2, n2 = p1[hit], n1[hit], p2[hit], n2[hit]
  span = p2 - p1
  widths = np.linalg.norm(span, axis=-1)
  axes = span / np.maximum(widths, 1e-12)[:, None]
  cos1 = np.einsum("gi,gi->g", axes, -n1)
  cos2 = np.einsum("gi,gi->g", axes, n2)
  keep = ((widths > max(min_width, 2 * inset))
          & (widths <= gripper.max_width) & (cos1 >= cone) & (cos2 >= cone))
  p1, p2, widths, axes = p1[keep], p2[keep], widths[keep], axes[keep]
  antipodality = (np.minimum(cos1[keep], cos2[keep]) - cone) / max(
    1.0 - cone, 1e-12)
  if not len(widths):
    return Grasps.empty()
  if centre is None:
    centre = mesh.bounds.mean(axis=0)
  radius = max(0.5 * float(np.linalg.norm(mesh.extents)), 1e-12)
  mid = 0.5 * (p1 + p2)
  centrality = 1.0 - np.minimum(
    1.0, np.linalg.norm(mid - np.asarray(centre)[None], axis=-1) / radius)
  scores = (WEIGHTS["antipodality"] * np.clip(antipodality, 0.0, 1.0)
            + WEIGHTS["width_margin"] * (1.0 - widths / gripper.max_width)
            + WEIGHTS["centrality"] * centrality)
  approaches = _approaches(axes, num_approaches, rng)
  a = num_approaches
  poses = grasp_poses(np.repeat(mid, a, 0), np.repeat(axes, a, 0),
                      approaches.reshape(-1, 3), gripper.contact_depth)
  grasps = Grasps(poses=poses, widths=np.repeat(widths, a),
                  scores=np.repeat(scores, a),
                  contacts=np.repeat(np.stack([p1, p2], 1), a, 0))
  return grasps.best()


def _approaches(axes: np.ndarray, count: int, rng: np.random.Generator
                ) -> np.ndarray:
  """`(g, count, 3)` unit approaches orthogonal to each axis `(g, 3)`."""
  b0 = perpendicular(axes)
  b1 = np.cross(axes, b0)
  start = rng.uniform(0.0, 2.0 * np.pi, (len(axes), 1))
  angles = start + 2.0 * np.pi * np.arange(count)[None] / count
  return (np.cos(angles)[..., None] * b0[:, None]
          + np.sin(angles)[..., None] * b1[:, None])
