"""Bodies of procedural vessels: profiles, wall sections, surface warps.

A body is the revolution of one (r, z) polygon: the outer wall curve from
the base up to the rim, the rim, the inner wall (the outer curve offset by
the wall thickness along its normals, so sloped and curved walls keep
their thickness) down to the floor, and the underside (flat, recessed or
on a foot ring). Spouts and uneven surfaces are smooth warps of the
finished solid (`spout_warp`, `uneven_warp`); both move points along
rays from the axis, so they cannot fold the surface.
"""

from __future__ import annotations

import math

import manifold3d
import numpy as np

from jaxsc.shapes.handles import arc

PROFILES = ("straight", "tapered", "flared", "waisted", "barrel", "bowl")
RIMS = ("flat", "rounded", "lip")
FEET = ("flat", "recess", "ring")

_CURVE_SAMPLES = 40
_LIP_SPAN = 0.12  # a "lip" rim flares over this share of the height


def base_height(p) -> float:
  """Height at which the outer wall starts (above a foot ring, else 0)."""
  return p.foot_height if p.foot == "ring" else 0.0


def rim_extent(p) -> float:
  """How far the rim rises above the end of the wall curves."""
  return 0.25 * p.wall if p.rim == "flat" else 0.5 * (p.wall + p.lip)


def outer_curve(p) -> tuple[np.ndarray, np.ndarray]:
  """The outer wall from the base to below the rim, lip excluded.

  Args:
    p: a `VesselParams`.

  Returns:
    `(k, 2)` (r, z) points bottom to top and `(k, 2)` unit outward normals.
  """
  z0, z1 = base_height(p), p.height - rim_extent(p)
  if p.profile == "bowl":
    # A quarter-ellipse-like arc from a flat bottom (horizontal tangent)
    # to the rim at angle `curve`; `taper` is the bottom's share of the
    # rim radius.
    phi = np.linspace(0.0, p.curve, _CURVE_SAMPLES)
    r = p.taper + (1.0 - p.taper) * np.sin(phi) / math.sin(p.curve)
    z = z0 + (z1 - z0) * (1.0 - np.cos(phi)) / (1.0 - math.cos(p.curve))
  else:
    z = np.linspace(z0, z1, _CURVE_SAMPLES)
    t = z / p.height
    if p.profile == "tapered" or p.profile == "flared":
      r = 1.0 + p.taper * (t**p.curve - 0.5)
    elif p.profile == "barrel":
      r = 1.0 + p.taper * np.sin(np.pi * t**p.curve)
    elif p.profile == "waisted":
      r = 1.0 - p.taper * np.sin(np.pi * t**p.curve)
    else:
      r = np.ones_like(z)
  r = p.radius * r / np.max(r)
  points = np.stack([r, z], axis=1)
  tangent = np.gradient(points, axis=0)
  normal = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
  return points, normal / np.linalg.norm(normal, axis=1, keepdims=True)


def outer_radius(p, z: np.ndarray) -> np.ndarray:
  """Outer body radius at heights `z`, rim lip excluded.

  Args:
    p: a `VesselParams`.
    z: `(k,)` heights in the construction unit.

  Returns:
    `(k,)` radii (held constant beyond the curve's ends).
  """
  points, _ = outer_curve(p)
  return np.interp(np.asarray(z, dtype=np.float64), points[:, 1],
                   points[:, 0])


def foot_ring_width(p) -> float:
  """Radial width of a foot ring."""
  return max(1.2 * p.wall, 0.08 * p.radius)


def _underside(p, r0: float) -> list:
  """Section points from the axis under the base out to the outer wall."""
  z0 = base_height(p)
  chamfer = min(0.5 * p.wall + 0.02 * p.radius, 0.1 * p.height)
  if p.foot == "ring":
    outer = r0 - p.foot_inset
    inner = outer - foot_ring_width(p)
    points = [(0.0, z0), (inner, z0), (inner, 0.0), (outer, 0.0),
              (outer, z0)]
    chamfer = min(chamfer, 0.5 * p.foot_inset)
  elif p.foot == "recess":
    ring = max(0.15 * p.radius, p.wall)
    points = [(0.0, p.foot_height), (r0 - ring, p.foot_height),
              (r0 - ring, 0.0)]
  else:
    points = [(0.0, 0.0)]
  if p.profile == "bowl":  # starts with a horizontal tangent: no corner
    return points + [(r0, z0)]
  return points + list(arc((r0 - chamfer, z0 + chamfer), chamfer,
                           -np.pi / 2, 0.0)[:-1])


def body_section(p) -> manifold3d.CrossSection:
  """The wall's (r, z) polygon, counter-clockwise, ready to revolve."""
  outer, normal = outer_curve(p)
  inner = outer - p.wall * normal
  points = _underside(p, float(outer[0, 0]))
  wall = outer
  if p.rim == "lip":
    top = outer[-1, 1]
    span = max(_LIP_SPAN * p.height, 6 * p.lip)  # a gentle flare
    u = np.clip((outer[:, 1] - top) / span + 1, 0, 1)
    wall = outer + (p.lip * u * u * (3 - 2 * u))[:, None] * normal
  last = points[-1][1]
  points += [q for q in wall if q[1] > last + 1e-9]
  # The rim, from the outer to the inner top point over the top.
  start, end = wall[-1], inner[-1]
  across = (start - end) / np.linalg.norm(start - end)
  angle = math.atan2(across[1], across[0])
  if p.rim == "flat":
    q = 0.25 * p.wall  # corner radius: rim_extent
    points += list(arc(start - q * across, q, angle, angle + np.pi / 2)[1:])
    points += list(arc(end + q * across, q, angle + np.pi / 2,
                       angle + np.pi))
  else:
    points += list(arc(0.5 * (start + end),
                       0.5 * float(np.linalg.norm(start - end)), angle,
                       angle + np.pi, 16)[1:])
  # Down the inner wall to a filleted floor.
  fillet = min(0.6 * p.wall + 0.1 * p.bottom, 0.3 * p.radius)
  if p.profile == "bowl":  # the inner wall runs into the floor smoothly
    fillet = 0.0
  floor = p.bottom + fillet
  r_floor = float(np.interp(floor, inner[:, 1], inner[:, 0]))
  points += [q for q in inner[-2::-1] if q[1] > floor + 1e-3 * p.radius]
  if fillet > 0:
    points += list(arc((r_floor - fillet, floor), fillet, 0.0, -np.pi / 2))
  else:
    points += [(r_floor, floor)]
  points += [(0.0, p.bottom)]
  return manifold3d.CrossSection([np.asarray(points, dtype=np.float64)])


def plain_section(p) -> manifold3d.CrossSection:
  """All inside the outer wall, no rim or lip: cuts a handle off."""
  outer, _ = outer_curve(p)
  top = 2 * p.height
  points = [(0.0, 0.0), (float(outer[0, 0]), 0.0)] + list(outer)
  points += [(float(outer[-1, 0]), top), (0.0, top)]
  return manifold3d.CrossSection([np.asarray(points, dtype=np.float64)])


def mid_wall_section(p) -> manifold3d.CrossSection:
  """The (r, z) region inside the middle of the wall, beyond both ends.

  Ending a handle tube on it buries the tube's ends in the wall.
  """
  outer, normal = outer_curve(p)
  mid = outer - 0.5 * p.wall * normal
  points = [(0.0, -p.height), (float(mid[0, 0]), -p.height)] + list(mid)
  points += [(float(mid[-1, 0]), 2 * p.height), (0.0, 2 * p.height)]
  return manifold3d.CrossSection([np.asarray(points, dtype=np.float64)])


def _smoothstep(u):
  u = np.clip(u, 0.0, 1.0)
  return u * u * (3 - 2 * u)


def spout_warp(p, vertices: np.ndarray) -> np.ndarray:
  """Pulls the rim out (and up) opposite the handle, at azimuth pi.

  Points move along rays from the axis by `spout * radius` at most, the
  rim's top by `spout_lift * height` at most; the pull fades out over
  `spout_width` radians either side and over the top `spout_length` of
  the height. Points near the axis stay (there is no material there in
  the spout's reach), so the map is smooth and one-to-one on the body.

  Args:
    p: a `VesselParams` with `spout > 0`.
    vertices: `(n, 3)` points in the construction frame.

  Returns:
    `(n, 3)` warped points.
  """
  x, y, z = vertices.T
  r = np.hypot(x, y)
  delta = np.angle(np.exp(1j * (np.arctan2(y, x) - np.pi)))
  across = np.where(np.abs(delta) < p.spout_width,
                    np.cos(0.5 * np.pi * delta / p.spout_width)**2, 0.0)
  top = p.height - rim_extent(p)
  up = np.clip((z - top) / (p.spout_length * p.height) + 1, 0.0, 1.0)**2
  near = _smoothstep((r - 0.2 * p.radius) / (0.2 * p.radius))
  weight = across * up * near
  grow = p.spout * p.radius * weight
  scale = np.where(r > 0, (r + grow) / np.maximum(r, 1e-12), 1.0)
  return np.stack([x * scale, y * scale,
                   z + p.spout_lift * p.height * weight], axis=1)


def uneven_warp(p, vertices: np.ndarray) -> np.ndarray:
  """Scales radii by 1 + a smooth seeded field of amplitude `uneven`.

  The field mixes azimuthal modes 2-5 (ovality, lobes) whose strength
  drifts with height and one axisymmetric ripple (throwing rings): a
  hand-made or scanned look. Mode 1, which would shift the body off its
  axis, is left out.

  Args:
    p: a `VesselParams`.
    vertices: `(n, 3)` points in the construction frame.

  Returns:
    `(n, 3)` warped points.
  """
  rng = np.random.default_rng([p.uneven_seed, 0x756E])
  x, y, z = vertices.T
  theta = np.arctan2(y, x)
  t = np.clip(z / p.height, 0.0, 1.0)
  field = np.zeros_like(t)
  total = 0.0
  for k in range(2, 6):
    strength = rng.normal() / k
    phase, drift = rng.uniform(0, 2 * np.pi), rng.uniform(-1, 1)
    field += strength * np.cos(k * theta + phase) * (1 + drift * (2 * t - 1))
    total += 2 * abs(strength)
  ripple = rng.uniform(0.0, 0.5)
  field += ripple * np.sin(2 * np.pi * rng.integers(3, 7) * t
                           + rng.uniform(0, 2 * np.pi))
  total += ripple
  scale = 1.0 + p.uneven * field / total
  return np.stack([x * scale, y * scale, z], axis=1)
