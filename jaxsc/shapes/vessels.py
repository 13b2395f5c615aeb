"""A seeded procedural family of vessels as wide as real ones.

`jaxsc.shapes.mugs` stays as it is (committed models depend on it); this
family widens it. Kinds (`KINDS`; shares over seeds 0-1999 of the train
split): mugs 61 %, jugs / pitchers with a pulled spout opposite the handle
11 %, handle-less cups 10 %, tumblers 9.5 % and bowls 8 % (28 % without a
handle). The train split (ranges per kind in TRAIN_ASPECT, TRAIN_WALL):

- body: height / diameter 0.7-1.5, bowls 0.35-0.55 (diameter: twice the
  widest outer radius, lip excluded); wall 2-6.5 % of the diameter (19 %
  "thin-walled", < 3 %); straight, tapered (narrower top), flared,
  waisted, barrel and bowl profiles; inner floor 4-34 % of the height up;
  flat, recessed or foot-ring bases; flat, rounded or lipped rims; 62 %
  slightly uneven (a smooth seeded radial field of 0.2-1.2 % of the
  radius: ovality, lobes, throwing rings).
- handles (mugs and jugs, always towards +x): closed "round", "d",
  "square" and "ear" (short, leaning out at the top) loops, and open
  "hook"s attached at the top only (10 %); span 24-78 % of the height,
  centred at 28-70 % of it (20 % low, 20 % high, shorter there), stand-off
  0.28-1.1 radii, section 10-32 % of the radius, circle, ellipse or
  rounded square.
- jugs: a spout pulling the rim 25-50 % of the radius out (and up to 8 %
  of the height up) over the top 15-35 % of the height, 30-55 degrees
  either side of -x.
- metric size `size_m`: the max extent in metres, 5-25 cm (per kind:
  cups 5-10, mugs 6-15, tumblers 7-17, bowls 10-25, jugs 12-25).

Stress split (`split="stress"`, its own random stream): the same kinds and
shares, every object outside the train ranges in at least one way, each
drawn independently (height / diameter forced where none is drawn): the
handle style "triangle" (half the handled objects, 36 % of all; the train
split never draws it), height / diameter 0.6-0.7 or 1.5-1.8 (bowls
0.28-0.35 or 0.55-0.62; 72 %), wall 1.5-2 % or 6.5-8 % of the diameter
(49 %). `shape_tags` names which: "held_out_style", "extreme_aspect",
"extreme_wall".

Shapes are in the canonical frame (unit max extent, CONVENTIONS.md):
scale a shape by `params["size_m"]` for metres. Each is one watertight
manifold3d solid with its axis along z and `handle_mesh` the handle alone
(the same contract as `mugs.build_mug`). Cost (seeds 0-199, CPU time,
interleaved with make_mug on a busy 2-core machine): make_vessel 47 ms
per object (make_mug 26 ms), 5k-17k triangles; sample_vessel_params
alone ~1 ms. Most of it is manifold3d's booleans on warped solids.
"""

from __future__ import annotations

import dataclasses
import math
import types

import numpy as np

from jaxsc.shapes import bodies, handles
from jaxsc.shapes.bodies import FEET, PROFILES, RIMS
from jaxsc.shapes.handles import SECTIONS
from jaxsc.shapes.shape import Shape

KINDS = ("mug", "jug", "cup", "tumbler", "bowl")
HANDLED = ("mug", "jug")
STYLES = ("none",) + handles.STYLES
HELD_OUT_STYLES = ("triangle",)
SPLITS = ("train", "stress")
SEGMENTS = 64  # around the body

_KIND_SHARES = (0.62, 0.12, 0.10, 0.08, 0.08)
_RADIUS = 0.04  # construction unit; every object is rescaled anyway
# Train ranges of height / diameter and wall / diameter per kind.
TRAIN_ASPECT = {"mug": (0.7, 1.5), "jug": (0.95, 1.5), "cup": (0.7, 1.2),
                "tumbler": (0.9, 1.5), "bowl": (0.35, 0.55)}
STRESS_ASPECT = {"bowl": ((0.28, 0.35), (0.55, 0.62))}
_STRESS_ASPECT = ((0.6, 0.7), (1.5, 1.8))
TRAIN_WALL = {"mug": (0.025, 0.065), "jug": (0.02, 0.05),
              "cup": (0.025, 0.065), "tumbler": (0.02, 0.04),
              "bowl": (0.025, 0.06)}
STRESS_WALL = ((0.015, 0.02), (0.065, 0.08))
_SIZE = {"mug": (0.06, 0.15), "jug": (0.12, 0.25), "cup": (0.05, 0.10),
         "tumbler": (0.07, 0.17), "bowl": (0.10, 0.25)}
_BOTTOM = {"mug": (0.05, 0.12), "jug": (0.04, 0.10), "cup": (0.06, 0.14),
           "tumbler": (0.08, 0.2), "bowl": (0.0, 0.0)}  # bowls: walls
# Probabilities over PROFILES, RIMS, FEET per kind.
_PROFILE_P = {"mug": (0.3, 0.15, 0.2, 0.12, 0.23, 0),
              "jug": (0.2, 0.25, 0, 0.2, 0.35, 0),
              "cup": (0.25, 0.15, 0.35, 0, 0.25, 0),
              "tumbler": (0.35, 0, 0.5, 0.15, 0, 0),
              "bowl": (0, 0, 0, 0, 0, 1)}
_RIM_P = {"mug": (0.3, 0.45, 0.25), "jug": (0, 0.6, 0.4),
          "cup": (0.3, 0.5, 0.2), "tumbler": (0.4, 0.6, 0),
          "bowl": (0.15, 0.6, 0.25)}
_FOOT_P = {"mug": (0.45, 0.35, 0.2), "jug": (0.5, 0.3, 0.2),
           "cup": (0.25, 0.25, 0.5), "tumbler": (0.7, 0.3, 0),
           "bowl": (0.25, 0, 0.75)}
# Probabilities over handles.STYLES ("triangle" last: held out).
_STYLE_P = {"mug": (0.3, 0.25, 0.2, 0.1, 0.15, 0),
            "jug": (0.15, 0.45, 0.3, 0, 0.1, 0)}


@dataclasses.dataclass(frozen=True)
class VesselParams:
  """Everything that defines one vessel; lengths in the construction unit.

  Attributes:
    seed: the seed it was sampled from, or None if made by hand.
    split: "train" or "stress", the split it was sampled from.
    kind: one of KINDS.
    size_m: the finished object's max extent in metres.
    radius: widest outer body radius (lip excluded).
    height: body height, base to rim top.
    profile: one of PROFILES.
    taper: tapered / flared: (top - bottom) radius change over the mean;
      barrel / waisted: relative bulge; bowl: bottom / rim radius.
    curve: tapered / flared: exponent of the height fraction; barrel /
      waisted: exponent moving the bulge; bowl: rim angle (radians).
    wall: wall thickness (normal to the wall).
    bottom: height of the inner floor above the table.
    rim: one of RIMS.
    lip: outward flare of a "lip" rim (0 otherwise).
    foot: one of FEET.
    foot_height: recess depth or foot-ring height (0 for "flat").
    foot_inset: how far a foot ring sits inside the base radius.
    uneven: amplitude of the radial surface field, times the radius.
    uneven_seed: seed of that field.
    spout: how far the spout pulls the rim out, times the radius (jugs).
    spout_width: half angle of the spout (radians).
    spout_length: share of the height over which the spout grows.
    spout_lift: how far the spout rises, times the height.
    handle: one of STYLES.
    section: handle cross-section, one of SECTIONS.
    thickness: section extent in the handle's plane.
    width: section extent across it (along y).
    top: height of the upper attachment (centre line).
    low: lower attachment height, or a hook's tip height.
    reach: stand-off of the handle's outer side from the body.
    corner: corner radius of "d", "square", "hook" and "triangle" paths
      relative to min(reach, (top - low) / 2).
    tilt: lean of a closed loop's outer side (positive: top further out).
    curl: how far a hook's tip turns back towards the body (0: it points
      down).
  """

  seed: int | None
  split: str
  kind: str
  size_m: float
  radius: float
  height: float
  profile: str
  taper: float
  curve: float
  wall: float
  bottom: float
  rim: str
  lip: float
  foot: str
  foot_height: float
  foot_inset: float
  uneven: float
  uneven_seed: int
  spout: float
  spout_width: float
  spout_length: float
  spout_lift: float
  handle: str
  section: str
  thickness: float
  width: float
  top: float
  low: float
  reach: float
  corner: float
  tilt: float
  curl: float

  def __post_init__(self):
    for field, allowed in (("split", SPLITS), ("kind", KINDS),
                           ("profile", PROFILES), ("rim", RIMS),
                           ("foot", FEET), ("handle", STYLES),
                           ("section", SECTIONS)):
      if getattr(self, field) not in allowed:
        raise ValueError(f"VesselParams.{field} must be one of {allowed}, "
                         f"got {getattr(self, field)!r}")
    if not 0 < self.wall < 0.25 * self.radius:
      raise ValueError(f"VesselParams.wall={self.wall} must be in "
                       "(0, radius/4)")
    if not 0 < self.bottom < 0.5 * self.height:
      raise ValueError(f"VesselParams.bottom={self.bottom} must be in "
                       "(0, height/2)")
    if self.foot != "flat" and self.foot_height >= self.bottom - self.wall:
      raise ValueError(f"VesselParams.foot_height={self.foot_height} "
                       f"leaves no floor under bottom={self.bottom}")
    if (self.handle == "none") != (self.kind not in HANDLED):
      raise ValueError(f"a {self.kind} cannot have handle={self.handle!r}")

  @property
  def aspect(self) -> float:
    """Height over diameter."""
    return self.height / (2 * self.radius)

  @property
  def wall_share(self) -> float:
    """Wall thickness over diameter."""
    return self.wall / (2 * self.radius)


def sample_vessel_params(seed: int, split: str = "train") -> VesselParams:
  """Draws the parameters of one vessel; the same seed gives the same one.

  Args:
    seed: non-negative integer.
    split: "train", or "stress" for objects outside the train ranges (see
      the module docstring).

  Returns:
    The vessel's parameters, all constraints of a buildable one satisfied.
  """
  if not isinstance(seed, int | np.integer) or seed < 0:
    raise ValueError(f"seed must be a non-negative int, got {seed!r}")
  if split not in SPLITS:
    raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
  stress = split == "stress"
  rng = np.random.default_rng([int(seed), 0x766573, SPLITS.index(split)])
  kind = KINDS[rng.choice(len(KINDS), p=_KIND_SHARES)]
  held_out = stress and kind in HANDLED and rng.random() < 0.5
  wide_aspect = stress and rng.random() < 0.6
  wide_wall = stress and rng.random() < 0.5
  if stress and not (held_out or wide_aspect or wide_wall):
    wide_aspect = True
  band = STRESS_ASPECT.get(kind, _STRESS_ASPECT)[rng.integers(2)]
  aspect = rng.uniform(*(band if wide_aspect else TRAIN_ASPECT[kind]))
  band = STRESS_WALL[rng.integers(2)]
  wall_share = rng.uniform(*(band if wide_wall else TRAIN_WALL[kind]))
  radius = _RADIUS
  height = aspect * 2 * radius
  wall = wall_share * 2 * radius
  profile = PROFILES[rng.choice(len(PROFILES), p=_PROFILE_P[kind])]
  taper, curve = _sample_profile(rng, profile)
  if profile == "bowl":
    # The inner wall folds where the outer one bends tighter than the
    # wall is thick; the bowl bends tightest at the bottom, with radius
    # (1 - taper)^2 r^2 / (h (1 + cos curve)). Keep it above 2 walls.
    while (1 - taper)**2 * radius**2 < 2 * wall * height * (
        1 + math.cos(curve)) and taper > 0.2:
      taper -= 0.05
  rim = RIMS[rng.choice(len(RIMS), p=_RIM_P[kind])]
  lip = min(rng.uniform(0.3, 1.0) * wall, 0.08 * radius) if rim == "lip" \
      else 0.0
  foot = FEET[rng.choice(len(FEET), p=_FOOT_P[kind])]
  bottom = rng.uniform(*_BOTTOM[kind]) * height
  foot_height, foot_inset = 0.0, 0.0
  if foot == "recess":
    foot_height = rng.uniform(0.2, 0.5) * max(bottom, 2 * wall)
  elif foot == "ring":
    foot_height = rng.uniform(0.05, 0.12) * radius
    base = taper if profile == "bowl" else 1.0
    foot_inset = rng.uniform(0.03, 0.12) * base * radius
  if kind == "bowl":
    # The inner wall follows the outer one down to a floor about a wall
    # thick (an offset of a flat bottom), so no fillet there.
    if foot_height + 1.5 * wall > 0.4 * height:  # shallow, thick: no foot
      foot, foot_height, foot_inset = "flat", 0.0, 0.0
    bottom = foot_height + rng.uniform(1.02, 1.25) * wall
  else:
    floor = max(bottom, 1.2 * wall)
    bottom = max(floor, foot_height + 1.5 * wall)
    if bottom > 0.4 * height:  # shallow and thick: no room for a foot
      foot, foot_height, foot_inset, bottom = "flat", 0.0, 0.0, floor
  uneven = rng.uniform(0.002, 0.012) if rng.random() < 0.6 else 0.0
  uneven_seed = int(rng.integers(2**31))
  spout = dict(spout=0.0, spout_width=0.0, spout_length=0.0, spout_lift=0.0)
  if kind == "jug":
    spout = dict(spout=rng.uniform(0.25, 0.5),
                 spout_width=np.radians(rng.uniform(30, 55)),
                 spout_length=rng.uniform(0.15, 0.35),
                 spout_lift=rng.uniform(0.0, 0.08))
  body = dict(
      seed=int(seed), split=split, kind=kind,
      size_m=rng.uniform(*_SIZE[kind]), radius=radius, height=height,
      profile=profile, taper=taper, curve=curve, wall=wall, bottom=bottom,
      rim=rim, lip=lip, foot=foot, foot_height=foot_height,
      foot_inset=foot_inset, uneven=uneven, uneven_seed=uneven_seed,
      **{k: float(v) for k, v in spout.items()})
  handle = _sample_handle(rng, types.SimpleNamespace(**body), held_out)
  return VesselParams(**body, **handle)


_NO_HANDLE = dict(handle="none", section="circle", thickness=0.0,
                  width=0.0, top=0.0, low=0.0, reach=0.0, corner=0.0,
                  tilt=0.0, curl=0.0)


def _sample_profile(rng, profile):
  """`taper` and `curve` of a profile (see VesselParams)."""
  if profile == "tapered":
    return rng.uniform(-0.35, -0.08), 1.0
  if profile == "flared":
    return rng.uniform(0.1, 0.45), rng.uniform(1.0, 2.5)
  if profile in ("barrel", "waisted"):
    return rng.uniform(0.04, 0.15), rng.uniform(0.7, 1.4)
  if profile == "bowl":
    return rng.uniform(0.35, 0.6), rng.uniform(0.95, 1.45)
  return 0.0, 1.0


def _sample_handle(rng, body, held_out: bool) -> dict:
  """The handle fields of a vessel whose body is `body`."""
  if body.kind not in HANDLED:
    return _NO_HANDLE
  if held_out:
    style = HELD_OUT_STYLES[rng.integers(len(HELD_OUT_STYLES))]
  else:
    style = handles.STYLES[rng.choice(len(handles.STYLES),
                                      p=_STYLE_P[body.kind])]
  # Attachments below the rim, above the base or foot ring.
  z_min = max(bodies.base_height(body), body.foot_height) + 0.5 * body.wall
  z_max = body.height - bodies.rim_extent(body) - 1.5 * body.wall
  return handles.sample_handle(
      rng, style, body.kind == "jug", body.radius, body.height, body.wall,
      z_min, z_max, lambda z: bodies.outer_radius(body, z))


def shape_tags(params: VesselParams) -> tuple[str, ...]:
  """Labels to report evaluation by, all derived from `params`.

  Args:
    params: a vessel.

  Returns:
    The kind, "handle_<style>" for handled kinds, and whichever of
    "thin-walled" (wall < 3 % of the diameter), "thick-walled" (> 6 %),
    "squat" (height / diameter < 0.8), "tall" (> 1.4), "open_handle",
    "low_handle" / "high_handle" (a closed loop centred below 42 % /
    above 58 % of the height), "spout", "uneven", "held_out_style",
    "extreme_aspect", "extreme_wall" apply.
  """
  p = params
  tags = [p.kind]
  if p.handle != "none":
    tags.append(f"handle_{p.handle}")
  if p.wall_share < 0.03:
    tags.append("thin-walled")
  if p.wall_share > 0.06:
    tags.append("thick-walled")
  if p.aspect < 0.8:
    tags.append("squat")
  if p.aspect > 1.4:
    tags.append("tall")
  if p.handle == "hook":
    tags.append("open_handle")
  if p.handle not in ("none", "hook"):
    centre = 0.5 * (p.top + p.low) / p.height
    if centre < 0.42:
      tags.append("low_handle")
    elif centre > 0.58:
      tags.append("high_handle")
  if p.spout > 0:
    tags.append("spout")
  if p.uneven > 0:
    tags.append("uneven")
  if p.handle in HELD_OUT_STYLES:
    tags.append("held_out_style")
  lo, hi = TRAIN_ASPECT[p.kind]
  if not lo <= p.aspect <= hi:
    tags.append("extreme_aspect")
  lo, hi = TRAIN_WALL[p.kind]
  if not lo <= p.wall_share <= hi:
    tags.append("extreme_wall")
  return tuple(tags)


def make_vessel(seed: int, split: str = "train") -> Shape:
  """The vessel of a seed in the canonical frame, handle towards +x.

  Args:
    seed: non-negative integer.
    split: "train" or "stress".

  Returns:
    A `Shape` named `vessel_<seed>` (`vessel_stress_<seed>`); `params`
    holds the `VesselParams` fields, "tags" and "size_m" (metres per
    canonical unit).
  """
  return build_vessel(sample_vessel_params(seed, split))


def build_vessel(params: VesselParams) -> Shape:
  """Builds the watertight solid of `params` in the canonical frame.

  Args:
    params: the vessel's parameters.

  Returns:
    A `Shape` with the body axis along z, the handle (if any) at +x and a
    spout (if any) at -x.

  Raises:
    RuntimeError: if manifold3d reports an error (a bug, not bad input).
  """
  p = params

  def solid(manifold):
    # Warping every operand before the booleans warps their result; after
    # them, manifold3d has merged the collinear runs of a straight wall
    # into long triangles that a warp would only bend at their ends.
    if p.spout > 0:
      manifold = manifold.warp_batch(lambda v: bodies.spout_warp(p, v))
    if p.uneven > 0:
      manifold = manifold.warp_batch(lambda v: bodies.uneven_warp(p, v))
    return manifold

  body = solid(bodies.body_section(p).revolve(SEGMENTS))
  handle = None
  if p.handle != "none":
    path, scale = handles.handle_path(
        p, lambda z: bodies.outer_radius(p, z))
    section = handles.section_polygon(p.section, p.thickness, p.width)
    tube = solid(handles.sweep(path, section, scale))
    handle = tube - solid(bodies.plain_section(p).revolve(SEGMENTS))
    # Ending the tube on the mid-wall surface buries its ends in the wall
    # whatever the profile, so they never poke into the cavity.
    body = body + (tube - solid(bodies.mid_wall_section(p).revolve(
        SEGMENTS)))
  mesh = handles.to_trimesh(body, p.kind)
  handle_mesh = None if handle is None else handles.to_trimesh(handle,
                                                               "handle")
  center = 0.5 * (mesh.bounds[0] + mesh.bounds[1])
  scale = 1.0 / float(np.max(mesh.extents))
  to_canonical = np.diag([scale, scale, scale, 1.0])
  to_canonical[:3, 3] = -center * scale
  mesh.apply_transform(to_canonical)
  if handle_mesh is not None:
    handle_mesh.apply_transform(to_canonical)
  name = "vessel" if p.split == "train" else "vessel_stress"
  if p.seed is not None:
    name = f"{name}_{p.seed:05d}"
  axis_point = np.array([-center[0] * scale, -center[1] * scale, 0.0])
  return Shape(
      mesh=mesh, name=name, up=np.array([0.0, 0.0, 1.0]),
      axis_point=axis_point, axis_dir=np.array([0.0, 0.0, 1.0]),
      handle_mesh=handle_mesh,
      handle_angle=0.0 if handle_mesh is not None else None,
      params={"family": "procedural_vessel", "scale": scale,
              "center": center.tolist(), "tags": list(shape_tags(p)),
              **dataclasses.asdict(p)})
