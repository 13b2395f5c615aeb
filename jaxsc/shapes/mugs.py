"""A seeded procedural family of watertight mugs.

ShapeNet cannot be downloaded here, so this family stands in for its ~200
mugs. A mug is a body of revolution (straight, conical or barrel profile,
varied wall and bottom thickness, flat, rounded or lipped rim, optional foot
recess) plus, for about nine mugs in ten, a handle swept along a C, D or
squared path with a circular, elliptic or rounded-square cross-section.
Solids are built with manifold3d, whose booleans always return a manifold,
so every mug is one watertight solid.

Construction is in an arbitrary length unit (a body radius of ~0.04, think
metres); `build_mug` then moves the result into the canonical frame.
"""

from __future__ import annotations

import dataclasses
import math

import manifold3d
import numpy as np

from jaxsc.shapes import handles
from jaxsc.shapes.handles import arc as _arc
from jaxsc.shapes.handles import to_trimesh as _to_trimesh
from jaxsc.shapes.shape import Shape

PROFILES = ("straight", "conical", "barrel")
RIMS = ("flat", "rounded", "lip")
HANDLES = ("none", "round", "d", "square")
SECTIONS = handles.SECTIONS

SEGMENTS = 64  # around the body; ~4k to 11k triangles per mug in all.
_ARC_VERTS = 8


@dataclasses.dataclass(frozen=True)
class MugParams:
  """Everything that defines one mug; lengths in one arbitrary unit.

  Attributes:
    seed: the seed it was sampled from, or None if made by hand.
    radius: outer body radius at mid height.
    height: body height.
    profile: one of PROFILES.
    taper: conical: (top radius - bottom radius) / radius; barrel: relative
      bulge at mid height (negative: waisted); straight: 0.
    wall: wall thickness.
    bottom: bottom thickness.
    rim: one of RIMS.
    lip: outward flare of a "lip" rim (0 otherwise).
    foot: depth of the recess under the base (0: flat base).
    handle: one of HANDLES.
    section: handle cross-section, one of SECTIONS.
    thickness: handle cross-section extent in the handle's plane.
    width: handle cross-section extent across that plane (along y).
    top: height of the upper handle attachment (centre line).
    low: height of the lower handle attachment (centre line).
    reach: how far the handle's centre line stands off the body.
    corner: corner radius of "d" and "square" handle paths.
    tilt: lean of the handle's outer side (positive: top sticks out more).
  """

  seed: int | None
  radius: float
  height: float
  profile: str
  taper: float
  wall: float
  bottom: float
  rim: str
  lip: float
  foot: float
  handle: str
  section: str
  thickness: float
  width: float
  top: float
  low: float
  reach: float
  corner: float
  tilt: float

  def __post_init__(self):
    for field, allowed in (("profile", PROFILES), ("rim", RIMS),
                           ("handle", HANDLES), ("section", SECTIONS)):
      if getattr(self, field) not in allowed:
        raise ValueError(f"MugParams.{field} must be one of {allowed}, got "
                         f"{getattr(self, field)!r}")
    if not 0 < self.wall < 0.5 * self.radius:
      raise ValueError(f"MugParams.wall={self.wall} must be in (0, radius/2)")
    if not 0 < self.bottom < 0.5 * self.height:
      raise ValueError(f"MugParams.bottom={self.bottom} must be in "
                       "(0, height/2)")
    if self.foot >= self.bottom - 0.5 * self.wall:
      raise ValueError(f"MugParams.foot={self.foot} leaves no floor under "
                       f"bottom={self.bottom}")


def sample_mug_params(seed: int) -> MugParams:
  """Draws the parameters of one mug; the same seed gives the same mug.

  Args:
    seed: non-negative integer.

  Returns:
    The mug's parameters, all constraints of a buildable mug satisfied.
  """
  if not isinstance(seed, int | np.integer) or seed < 0:
    raise ValueError(f"seed must be a non-negative int, got {seed!r}")
  rng = np.random.default_rng([int(seed), 0x6D7567])
  radius = rng.uniform(0.03, 0.05)
  height = rng.uniform(0.7, 1.6) * 2 * radius
  profile = PROFILES[rng.choice(3, p=[0.45, 0.3, 0.25])]
  if profile == "conical":
    taper = rng.uniform(-0.2, 0.35)
  elif profile == "barrel":
    taper = rng.choice([-1, 1]) * rng.uniform(0.04, 0.13)
  else:
    taper = 0.0
  wall = rng.uniform(0.06, 0.15) * radius
  bottom = max(rng.uniform(0.05, 0.14) * height, 1.2 * wall)
  rim = RIMS[rng.choice(3, p=[0.3, 0.45, 0.25])]
  lip = rng.uniform(0.3, 1.0) * wall if rim == "lip" else 0.0
  foot = rng.uniform(0.2, 0.5) * bottom if rng.random() < 0.5 else 0.0
  handle = HANDLES[rng.choice(4, p=[0.1, 0.4, 0.25, 0.25])]
  section = SECTIONS[rng.choice(3, p=[0.4, 0.35, 0.25])]
  thickness = rng.uniform(0.12, 0.3) * radius
  aspect = {"circle": 1.0, "ellipse": rng.uniform(1.3, 2.2),
            "rounded_square": rng.uniform(0.8, 1.6)}[section]
  span = rng.uniform(0.4, 0.75) * height
  centre = rng.uniform(0.42, 0.58) * height
  reach = rng.uniform(0.45, 1.1) * radius
  corner = rng.uniform(0.5, 0.9) if handle == "d" else rng.uniform(0.15, 0.35)
  tilt = rng.uniform(-0.15, 0.15)
  top, low = _fit_attachments(centre, span, thickness, wall, foot, height)
  thickness, reach, corner = _fit_path(
      handle, reach, corner, 0.5 * (top - low), thickness, radius, tilt)
  width = min(thickness * aspect, 0.45 * radius)
  return MugParams(
      seed=int(seed), radius=radius, height=height, profile=profile,
      taper=float(taper), wall=wall, bottom=bottom, rim=rim, lip=lip,
      foot=foot, handle=handle, section=section, thickness=thickness,
      width=width, top=top, low=low, reach=reach, corner=corner, tilt=tilt)


def _fit_attachments(centre, span, thickness, wall, foot, height):
  """Clamps the attachment heights so the handle stays below the rim."""
  top_max = height - 1.5 * wall - 0.5 * thickness
  low_min = foot + 0.5 * wall + 0.5 * thickness
  top = min(centre + 0.5 * span, top_max)
  low = max(centre - 0.5 * span, low_min)
  return float(top), float(low)


def _fit_path(handle, reach, corner, half, thickness, radius, tilt):
  """Keeps the hole open and the swept tube free of self-intersections.

  The tube's inner side folds over itself where the path bends tighter
  than half the thickness, hence the curvature bounds (1.5x margin, more
  for a tilted handle: the lean squeezes one side of the loop by up to
  1 - |tilt|). Where the bounds conflict the handle is made thinner.

  Returns:
    thickness, reach, corner (relative to min(reach, half)).
  """
  while True:
    min_bend = 0.75 * thickness / (1.0 - abs(tilt))**2
    low_reach = 0.5 * thickness + 0.12 * radius
    if handle == "round":
      # An ellipse with semi-axes (reach, half) bends tightest at its ends
      # (reach^2 / half) or at its apex (half^2 / reach).
      lo = max(low_reach, math.sqrt(min_bend * half))
      hi = half**2 / min_bend
      if lo <= hi:
        return thickness, float(np.clip(reach, lo, hi)), 0.0
    else:
      reach = max(reach, low_reach)
      limit = min(reach, half)
      if min_bend <= 0.9 * limit:
        corner_abs = float(np.clip(corner * limit, min_bend, 0.9 * limit))
        return thickness, float(reach), corner_abs / limit
    thickness *= 0.9


def make_mug(seed: int) -> Shape:
  """The mug of a seed in the canonical frame, handle towards +x.

  Args:
    seed: non-negative integer.

  Returns:
    A `Shape` named `mug_<seed>`; `params` holds the `MugParams` fields.
  """
  return build_mug(sample_mug_params(seed))


def build_mug(params: MugParams) -> Shape:
  """Builds the watertight solid of `params` in the canonical frame.

  Args:
    params: the mug's parameters.

  Returns:
    A `Shape` with the body axis along z and the handle (if any) at +x.

  Raises:
    RuntimeError: if manifold3d reports an error (a bug, not bad input).
  """
  outer = _outer_section(params)
  body = (outer - _cavity_section(params)).revolve(SEGMENTS)
  handle = None
  if params.handle != "none":
    tube = _handle_tube(params)
    handle = tube - _outer_section(params, rim=False).revolve(SEGMENTS)
    # Ending the tube on the mid-wall surface buries its ends in the wall
    # whatever the taper, so they never poke into the cavity.
    body = body + (tube - _mid_wall(params).revolve(SEGMENTS))
  mesh = _to_trimesh(body, "mug")
  center = 0.5 * (mesh.bounds[0] + mesh.bounds[1])
  scale = 1.0 / float(np.max(mesh.extents))
  to_canonical = np.diag([scale, scale, scale, 1.0])
  to_canonical[:3, 3] = -center * scale
  mesh.apply_transform(to_canonical)
  handle_mesh = None
  if handle is not None:
    handle_mesh = _to_trimesh(handle, "handle")
    handle_mesh.apply_transform(to_canonical)
  name = f"mug_{params.seed:05d}" if params.seed is not None else "mug"
  axis_point = np.array([-center[0] * scale, -center[1] * scale, 0.0])
  return Shape(
      mesh=mesh, name=name, up=np.array([0.0, 0.0, 1.0]),
      axis_point=axis_point, axis_dir=np.array([0.0, 0.0, 1.0]),
      handle_mesh=handle_mesh,
      handle_angle=0.0 if handle is not None else None,
      params={"kind": "procedural_mug", "scale": scale,
              "center": center.tolist(), **dataclasses.asdict(params)})


def outer_radius(params: MugParams, z: np.ndarray) -> np.ndarray:
  """Outer body radius at heights `z`, rim lip excluded.

  Args:
    params: the mug.
    z: `(k,)` heights in the construction unit.

  Returns:
    `(k,)` radii.
  """
  t = np.clip(np.asarray(z, dtype=np.float64) / params.height, 0.0, 1.0)
  if params.profile == "conical":
    return params.radius * (1.0 + params.taper * (t - 0.5))
  if params.profile == "barrel":
    return params.radius * (1.0 + params.taper * (np.sin(np.pi * t) - 0.5))
  return np.full_like(t, params.radius)


def _profile_heights(params: MugParams, lo: float, hi: float) -> np.ndarray:
  """Heights at which a wall is sampled: curved profiles need more."""
  count = 16 if params.profile == "barrel" else 2
  return np.linspace(lo, hi, count)


def _outer_section(params: MugParams, rim: bool = True):
  """The filled (r, z) region under the outer surface, a CrossSection.

  Args:
    params: the mug.
    rim: shape the rim; False gives a plain top at the full height (used to
      cut the handle off the body).
  """
  p = params
  h = p.height
  r0 = float(outer_radius(p, np.array([0.0]))[0])
  chamfer = 0.5 * p.wall
  points = []
  if p.foot > 0:
    ring = max(0.15 * p.radius, p.wall)
    points += [(0.0, p.foot), (r0 - ring, p.foot), (r0 - ring, 0.0)]
  else:
    points += [(0.0, 0.0)]
  points += list(_arc((r0 - chamfer, chamfer), chamfer, -np.pi / 2, 0.0))
  if not rim or p.rim == "flat":
    z = _profile_heights(p, chamfer, h)
    points += list(np.stack([outer_radius(p, z), z], axis=1))
    points += [(0.0, h)]
    return manifold3d.CrossSection([np.asarray(points, dtype=np.float64)])
  top_width = p.wall + p.lip
  rim_z = h - 0.5 * top_width
  z = _profile_heights(p, chamfer, rim_z)
  r = outer_radius(p, z)
  if p.rim == "lip":
    # Smooth flare over the top 12 % of the height.
    u = np.clip((z - (h - 0.12 * h)) / (0.12 * h), 0.0, 1.0)
    z = np.concatenate([z[u == 0], np.linspace(0.88 * h, rim_z, 6)])
    u = np.clip((z - 0.88 * h) / (0.12 * h), 0.0, 1.0)
    r = outer_radius(p, z) + p.lip * u * u * (3 - 2 * u)
  points += list(np.stack([r, z], axis=1))
  r_in = float(outer_radius(p, np.array([rim_z]))[0]) - p.wall
  arc_radius = 0.5 * (r[-1] - r_in)
  points += list(_arc((r_in + arc_radius, rim_z), arc_radius, 0.0, np.pi,
                      2 * _ARC_VERTS)[1:])
  points += [(0.0, rim_z)]
  return manifold3d.CrossSection([np.asarray(points, dtype=np.float64)])


def _cavity_section(params: MugParams):
  """The (r, z) region of the cavity, open above the rim."""
  p = params
  fillet = min(0.6 * p.wall + 0.1 * p.bottom, 0.3 * p.radius)
  top = p.height + p.height
  rim_z = p.height - 0.5 * (p.wall + p.lip) if p.rim != "flat" else top
  z = _profile_heights(p, p.bottom + fillet, min(rim_z, p.height))
  r = outer_radius(p, z) - p.wall
  r_low = float(r[0])
  points = [(0.0, p.bottom)]
  points += list(_arc((r_low - fillet, p.bottom + fillet), fillet,
                      -np.pi / 2, 0.0))
  points += list(np.stack([r, z], axis=1)[1:])
  points += [(float(r[-1]), top), (0.0, top)]
  return manifold3d.CrossSection([np.asarray(points, dtype=np.float64)])


def _mid_wall(params: MugParams):
  """The (r, z) region inside the middle of the wall, beyond both ends."""
  p = params
  z = _profile_heights(p, 0.0, p.height)
  r = outer_radius(p, z) - 0.5 * p.wall
  points = [(0.0, -p.height)] + [(float(r[0]), -p.height)]
  points += list(np.stack([r, z], axis=1))
  points += [(float(r[-1]), 2 * p.height), (0.0, 2 * p.height)]
  return manifold3d.CrossSection([np.asarray(points, dtype=np.float64)])


def handle_path(params: MugParams) -> np.ndarray:
  """The handle's centre line in the (x, z) half plane, top to bottom.

  Both ends run horizontally from deep inside the wall out to the body
  surface, so the loop meets the body at right angles to the axis.

  Args:
    params: the mug (handle not "none").

  Returns:
    `(l, 2)` float64 points (radial x, height z).
  """
  p = params
  half = 0.5 * (p.top - p.low)
  mid = 0.5 * (p.top + p.low)
  if p.handle == "round":
    angle = np.linspace(np.pi / 2, -np.pi / 2, 64)
    loop = np.stack([p.reach * np.cos(angle), half * np.sin(angle)], axis=1)
  else:
    loop = _rounded_rectangle(p.reach, half, p.corner * min(p.reach, half))
  # Lean the outer side; both attachment points stay on the surface.
  loop[:, 0] *= 1.0 + p.tilt * loop[:, 1] / half
  z = loop[:, 1] + mid
  x = loop[:, 0] + outer_radius(p, z)
  inner = outer_radius(p, np.array([p.top, p.low])) - 1.5 * p.wall
  start = [(inner[0], p.top)]
  end = [(inner[1], p.low)]
  return np.concatenate([start, np.stack([x, z], axis=1), end])


def _rounded_rectangle(reach, half, corner):
  """Path out along the top, down the outer side, back along the bottom."""
  top = _arc((reach - corner, half - corner), corner, np.pi / 2, 0.0, 12)
  low = _arc((reach - corner, corner - half), corner, 0.0, -np.pi / 2, 12)
  side = np.linspace(top[-1], low[0], 8)[1:-1]
  out = np.linspace((0.0, half), top[0], 6)[:-1]
  back = np.linspace(low[-1], (0.0, -half), 6)[1:]
  return np.concatenate([out, top, side, low, back])


def section_polygon(params: MugParams) -> np.ndarray:
  """The handle cross-section, in (in-plane normal, y) coordinates.

  Args:
    params: the mug.

  Returns:
    `(k, 2)` float64 counter-clockwise polygon centred at the origin.
  """
  return handles.section_polygon(params.section, params.thickness,
                                 params.width)


def _handle_tube(params: MugParams):
  """Sweeps the cross-section along the handle path, capped at both ends."""
  return handles.sweep(handle_path(params), section_polygon(params))
