"""Handles of procedural vessels: centre lines, cross-sections, swept tubes.

A handle is a tube swept along a planar centre line in the (x, z) half
plane (x radial, towards +x) with a cross-section in the (in-plane normal,
y) plane. Centre lines are built relative to the body surface: a point
(x, z) lies x beyond the body's outer surface at height z, so a handle
follows whatever profile it is attached to.

Styles (`STYLES`): "round" (elliptic loop), "d" and "square" (rounded
rectangles with large and small corners), "ear" (a short loop leaning out
at the top, as on teacups), "hook" (open: attached at the top only, its
free end curls back towards the body or points down, and ends in a rounded
tip) and "triangle" (a top bar out to a sharp rounded corner and a straight
diagonal back to a short bottom bar).
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable

import manifold3d
import numpy as np
import trimesh

STYLES = ("round", "d", "square", "ear", "hook", "triangle")
SECTIONS = ("circle", "ellipse", "rounded_square")

_SECTION_VERTS = 20
_ARC_VERTS = 8
_GAP = 0.15  # clearance of a hook's tip from the body, times the radius
_FOOT = 0.25  # a triangle's bottom bar, times its reach


def arc(center, radius, start, stop, count=_ARC_VERTS):
  """`(count, 2)` points of a circular arc, angles in radians."""
  angle = np.linspace(start, stop, count)
  return np.stack([center[0] + radius * np.cos(angle),
                   center[1] + radius * np.sin(angle)], axis=1)


def rounded_polyline(points, radii, count: int = 12) -> np.ndarray:
  """Replaces the inner corners of a polyline by tangent circular arcs.

  Args:
    points: `(k, 2)` corners; the first and last are kept as they are.
    radii: `(k,)` arc radius per corner (0: keep the corner sharp). The
      caller keeps each arc's tangent length within its two segments.
    count: points per arc.

  Returns:
    `(m, 2)` float64 points.
  """
  points = np.asarray(points, dtype=np.float64)
  out = [points[:1]]
  for i in range(1, len(points) - 1):
    u = points[i] - points[i - 1]
    v = points[i + 1] - points[i]
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    turn = math.acos(float(np.clip(u @ v, -1.0, 1.0)))
    if radii[i] <= 0 or turn < 1e-9:
      out.append(points[i:i + 1])
      continue
    side = 1.0 if u[0] * v[1] - u[1] * v[0] > 0 else -1.0
    first = points[i] - radii[i] * math.tan(0.5 * turn) * u
    center = first + radii[i] * side * np.array([-u[1], u[0]])
    start = math.atan2(first[1] - center[1], first[0] - center[0])
    out.append(arc(center, radii[i], start, start + side * turn, count))
  out.append(points[-1:])
  return np.concatenate(out)


def section_polygon(section: str, thickness: float,
                    width: float) -> np.ndarray:
  """The handle cross-section, in (in-plane normal, y) coordinates.

  Args:
    section: one of SECTIONS.
    thickness: extent in the handle's plane.
    width: extent across it (along y).

  Returns:
    `(k, 2)` float64 counter-clockwise polygon centred at the origin.
  """
  angle = np.linspace(0.0, 2 * np.pi, _SECTION_VERTS, endpoint=False)
  c, s = np.cos(angle), np.sin(angle)
  if section == "rounded_square":
    # Superellipse of exponent 4: flat sides, rounded corners.
    c = np.sign(c) * np.abs(c) ** 0.5
    s = np.sign(s) * np.abs(s) ** 0.5
  return np.stack([0.5 * thickness * c, 0.5 * width * s], axis=1)


def min_bend(thickness: float, tilt: float = 0.0) -> float:
  """Smallest bend radius of a centre line that keeps the tube unfolded.

  The tube's inner side folds over itself where the path bends tighter
  than half the thickness: 1.5x margin, more for a tilted loop (the lean
  squeezes one side by up to 1 - |tilt|).
  """
  return 0.75 * thickness / (1.0 - abs(tilt))**2


def sample_handle(rng, style, jug, radius, height, wall, z_min, z_max,
                  outer_radius) -> dict:
  """Draws the handle fields of a `VesselParams` of a given style.

  Args:
    rng: a numpy Generator.
    style: one of STYLES.
    jug: a jug's handle (thicker, longer, centred higher) or a mug's.
    radius: body radius.
    height: body height.
    wall: body wall thickness.
    z_min: lowest height the handle may reach down to.
    z_max: highest height the handle may reach up to.
    outer_radius: body radius as a function of `(k,)` heights.

  Returns:
    The fields `handle` to `curl` of a `VesselParams`, buildable.
  """
  r, h = radius, height
  section = SECTIONS[rng.choice(3, p=[0.35, 0.35, 0.3])]
  thickness = rng.uniform(*((0.15, 0.32) if jug else (0.12, 0.3))) * r
  span = rng.uniform(*((0.5, 0.8) if jug else (0.4, 0.75))) * h
  # Centred, or (shorter) low or high on the body.
  band = rng.choice(3, p=[0.2, 0.6, 0.2])
  centre = rng.uniform(*((0.3, 0.4), (0.42, 0.58), (0.6, 0.7))[band]) * h
  if band != 1:
    span = rng.uniform(0.3, 0.5) * h
  reach = rng.uniform(0.45, 1.1) * r
  corner = rng.uniform(0.5, 0.9) if style == "d" else rng.uniform(0.15, 0.4)
  tilt = rng.uniform(-0.15, 0.15)
  curl = 0.0
  if jug:
    centre = rng.uniform(0.5, 0.62) * h
  if style == "ear":
    thickness = rng.uniform(0.1, 0.18) * r
    span = rng.uniform(0.28, 0.42) * h
    centre = rng.uniform(0.5, 0.68) * h
    reach = rng.uniform(0.4, 0.7) * r
    tilt = rng.uniform(0.1, 0.3)
  elif style in ("hook", "triangle"):
    tilt = 0.0
    reach = rng.uniform(0.6, 1.1) * r
    corner = rng.uniform(0.3, 0.8)
  if style == "hook":
    span = rng.uniform(0.3, 0.6) * h
    centre = rng.uniform(0.7, 0.9) * h - 0.5 * span
    curl = rng.uniform(0.3, 0.7) * reach if rng.random() < 0.6 else 0.0
  aspect = {"circle": 1.0, "ellipse": rng.uniform(1.3, 2.2),
            "rounded_square": rng.uniform(0.8, 1.6)}[section]
  while True:
    top, low = _fit_heights(style, centre, span, thickness, r, z_min, z_max)
    thickness, reach, corner, curl = fit_handle(
        style, reach, 0.5 * (top - low), corner, curl, thickness, r, tilt)
    fields = dict(handle=style, section=section, thickness=float(thickness),
                  width=float(min(thickness * aspect, 0.45 * r)),
                  top=float(top), low=float(low), reach=float(reach),
                  corner=float(corner), tilt=float(tilt), curl=float(curl))
    # fit_handle bounds the bends relative to the body; a sloped or
    # curved wall shears the path and can tighten them.
    path, scale = handle_path(types.SimpleNamespace(wall=wall, **fields),
                              outer_radius)
    if np.max(bend(path) * scale[1:-1]) * thickness < 1.6:
      return fields
    thickness *= 0.9
    if thickness < 0.05 * r:
      raise RuntimeError(f"no buildable {style} handle: {fields}")


def _fit_heights(style, centre, span, thickness, radius, z_min, z_max):
  """Attachment (or tip) heights within [z_min, z_max].

  Where there is room, the span is at least 2.5 thicknesses: bends need it.
  """
  top_max = z_max - 0.5 * thickness
  low_min = z_min + 0.5 * thickness
  if style == "hook":  # the tip hangs below its centre line's end
    low_min += 0.5 * thickness + 0.05 * radius
  top = min(centre + 0.5 * span, top_max)
  low = max(centre - 0.5 * span, low_min)
  if top - low < 2.5 * thickness:
    low = max(top - 2.5 * thickness, low_min)
    top = min(low + 2.5 * thickness, top_max)
  return float(top), float(low)


def fit_handle(style, reach, half, corner, curl, thickness, radius, tilt):
  """Makes sampled handle sizes buildable; thins the handle if need be.

  Keeps the hole of a closed loop open, a hook's tip clear of the body
  and every bend of the centre line wider than `min_bend`.

  Args:
    style: one of STYLES.
    reach: stand-off of the centre line's outer side from the body.
    half: half the vertical span (attachment to attachment or tip).
    corner: corner radius relative to min(reach, half), where used.
    curl: hook only: how far the tip turns back towards the body.
    thickness: section extent in the handle's plane.
    radius: body radius (sets the clearances).
    tilt: lean of a closed loop's outer side.

  Returns:
    thickness, reach, corner, curl, all buildable.
  """
  while True:
    bend = min_bend(thickness, tilt)
    low_reach = 0.5 * thickness + 0.12 * radius
    if style in ("round", "ear"):
      # An ellipse with semi-axes (reach, half) bends tightest at its ends
      # (reach^2 / half) or at its apex (half^2 / reach).
      lo = max(low_reach, math.sqrt(bend * half))
      hi = half**2 / bend
      if lo <= hi:
        return thickness, float(np.clip(reach, lo, hi)), 0.0, 0.0
    elif style in ("d", "square"):
      reach = max(reach, low_reach)
      limit = min(reach, half)
      if bend <= 0.9 * limit:
        c = float(np.clip(corner * limit, bend, 0.9 * limit))
        return thickness, float(reach), c / limit, 0.0
    elif style == "hook":
      reach = max(reach, thickness + _GAP * radius + 1.5 * bend)
      limit = min(reach, half)
      curl = min(curl, reach - thickness - _GAP * radius)
      curl = curl if curl >= 2 * bend else 0.0
      room = min(0.9 * limit, 2 * half - 0.5 * curl)  # both arcs fit
      if bend <= room:
        c = float(np.clip(corner * limit, bend, room))
        return thickness, float(reach), c / limit, float(curl)
    else:  # triangle
      reach = max(reach, low_reach)
      limit = min(reach, half)
      diagonal = math.hypot((1 - _FOOT) * reach, 2 * half)
      # The diagonal leaves the top bar at the interior angle `inside` and
      # meets the bottom bar at pi - `inside`; an arc of radius c turning
      # by `turn` has tangents c * tan(turn / 2) long.
      inside = math.atan2(2 * half, (1 - _FOOT) * reach)
      top = min(0.6 * min(reach, diagonal)
                / math.tan(0.5 * (math.pi - inside)),
                0.9 * _FOOT * reach / math.tan(0.5 * inside))
      # The hole holds the triangle (0, half), (reach, half), (0, -half).
      hyp = math.hypot(reach, 2 * half)
      inradius = 0.5 * (reach + 2 * half - hyp)
      if bend <= top and inradius >= 0.5 * thickness + 0.08 * radius:
        c = float(np.clip(corner * limit, bend, top))
        return thickness, float(reach), c / limit, 0.0
    thickness *= 0.9


def relative_path(style, reach, half, corner, curl, tilt, thickness,
                  wall) -> np.ndarray:
  """The centre line relative to the body surface, top end first.

  Args:
    style, reach, half, corner, curl, tilt, thickness: as `fit_handle`
      returns them.
    wall: body wall thickness; ends run 1.5 walls into the body.

  Returns:
    `(l, 2)` points (x beyond the body surface, z above the mid height).
  """
  limit = min(reach, half)
  depth = -1.5 * wall
  if style in ("round", "ear"):
    angle = np.linspace(np.pi / 2, -np.pi / 2, 64)
    loop = np.stack([reach * np.cos(angle), half * np.sin(angle)], axis=1)
  elif style in ("d", "square"):
    c = corner * limit
    loop = rounded_polyline(
        [(0.0, half), (reach, half), (reach, -half), (0.0, -half)],
        [0.0, c, c, 0.0])
  elif style == "hook":
    c = corner * limit
    corners = [(0.0, half), (reach, half), (reach, -half)]
    radii = [0.0, c, 0.5 * curl]
    direction = np.array([0.0, -1.0])
    if curl > 0:
      corners.append((reach - curl, -half))
      direction = np.array([-1.0, 0.0])
    # The tip: half a thickness more, rounded off by handle_path.
    corners.append(np.asarray(corners[-1]) + 0.5 * thickness * direction)
    loop = rounded_polyline(corners, radii + [0.0, 0.0])
  else:  # triangle
    c = corner * limit
    loop = rounded_polyline(
        [(0.0, half), (reach, half), (_FOOT * reach, -half), (0.0, -half)],
        [0.0, c, c, 0.0])
  if style != "hook":
    # Lean the outer side; both attachment points stay on the surface.
    loop[:, 0] *= 1.0 + tilt * loop[:, 1] / half
    loop = np.concatenate([loop, [(depth, -half)]])
  return np.concatenate([[(depth, half)], loop])


def handle_path(params, outer_radius: Callable[[np.ndarray], np.ndarray]):
  """The handle's centre line in the (x, z) half plane, and its taper.

  Args:
    params: a `VesselParams` with a handle.
    outer_radius: body radius as a function of `(k,)` heights.

  Returns:
    `(l, 2)` float64 points (radial x, height z), top end first, resampled
    evenly along their length; `(l,)` section scale per point (1 except
    at a hook's rounded tip).
  """
  p = params
  half = 0.5 * (p.top - p.low)
  rel = relative_path(p.handle, p.reach, half, p.corner, p.curl, p.tilt,
                      p.thickness, p.wall)
  length = np.concatenate(
      [[0.0], np.cumsum(np.linalg.norm(np.diff(rel, axis=0), axis=1))])
  total = float(length[-1])
  count = max(48, int(math.ceil(total / (0.3 * p.thickness))))
  if p.handle == "hook":
    tip = 0.5 * p.thickness
    # Denser towards the end, where the rounded tip narrows fastest.
    ends = total - tip + tip * np.sin(np.linspace(0.0, np.pi / 2, 9))[1:]
    at = np.concatenate([np.linspace(0.0, total - tip, count), ends])
    u = np.clip((at - (total - tip)) / tip, 0.0, 1.0)
    scale = np.maximum(np.sqrt(1.0 - u * u), 0.12)
  else:
    at = np.linspace(0.0, total, count)
    scale = np.ones(count)
  x = np.interp(at, length, rel[:, 0])
  z = np.interp(at, length, rel[:, 1]) + 0.5 * (p.top + p.low)
  return np.stack([x + outer_radius(z), z], axis=1), scale


def bend(path: np.ndarray) -> np.ndarray:
  """Curvature of a polyline at its inner points.

  Args:
    path: `(l, 2)` points.

  Returns:
    `(l - 2,)` inverse radii of the circles through consecutive triples.
  """
  a, b, c = path[:-2], path[1:-1], path[2:]
  ab, ac = b - a, c - a
  cross = np.abs(ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
  sides = (np.linalg.norm(ab, axis=1) * np.linalg.norm(c - b, axis=1)
           * np.linalg.norm(ac, axis=1))
  return 2 * cross / sides


def sweep(path: np.ndarray, section: np.ndarray,
          scale: np.ndarray | None = None) -> manifold3d.Manifold:
  """Sweeps `section` along a planar `path` (y = 0), capped at both ends.

  Args:
    path: `(l, 2)` centre line (x, z).
    section: `(k, 2)` polygon in (in-plane normal, y) coordinates.
    scale: `(l,)` section scale per path point (default 1).

  Returns:
    The tube as a manifold3d solid.

  Raises:
    RuntimeError: if the tube is not a manifold (a bug, not bad input).
  """
  scale = np.ones(len(path)) if scale is None else scale
  tangent = np.gradient(path, axis=0)
  tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
  # The path is planar (y = 0), so y is a twist-free binormal everywhere.
  normal = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
  offset = scale[:, None] * section[None, :, 0]
  xz = path[:, None, :] + offset[..., None] * normal[:, None, :]
  y = scale[:, None] * section[None, :, 1]
  rings = np.stack([xz[..., 0], y, xz[..., 1]], axis=-1).reshape(-1, 3)
  ends = np.array([[path[0, 0], 0.0, path[0, 1]],
                   [path[-1, 0], 0.0, path[-1, 1]]])
  vertices = np.concatenate([rings, ends])
  faces = tube_faces(len(path), len(section))
  if trimesh.Trimesh(vertices, faces, process=False).volume < 0:
    faces = faces[:, ::-1]
  mesh = manifold3d.Mesh(vert_properties=vertices.astype(np.float32),
                         tri_verts=faces.astype(np.uint32))
  solid = manifold3d.Manifold(mesh)
  if solid.status() != manifold3d.Error.NoError:
    raise RuntimeError(f"handle tube is not manifold: {solid.status()}")
  return solid


def tube_faces(rings: int, verts: int) -> np.ndarray:
  """Triangles of `rings` rings of `verts` vertices plus two end fans."""
  i, j = np.meshgrid(np.arange(rings - 1), np.arange(verts), indexing="ij")
  a = i * verts + j
  b = i * verts + (j + 1) % verts
  c = a + verts
  d = b + verts
  sides = np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)])
  first, last = rings * verts, rings * verts + 1
  ring = np.arange(verts)
  cap0 = np.stack([np.full(verts, first), (ring + 1) % verts, ring], -1)
  tail = (rings - 1) * verts
  cap1 = np.stack([np.full(verts, last), tail + ring,
                   tail + (ring + 1) % verts], -1)
  return np.concatenate([sides.reshape(-1, 3), cap0, cap1])


def to_trimesh(solid, what: str) -> trimesh.Trimesh:
  """A manifold3d solid as a float64 trimesh, checked for errors."""
  if solid.status() != manifold3d.Error.NoError or solid.is_empty():
    raise RuntimeError(f"manifold3d failed on the {what}: {solid.status()}")
  mesh = solid.to_mesh64()
  vertices = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
  faces = np.asarray(mesh.tri_verts, dtype=np.int64)
  return trimesh.Trimesh(vertices, faces, process=False)
