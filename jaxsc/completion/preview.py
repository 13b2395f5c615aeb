"""A picture of a completion, drawn headless: ray casting plus Pillow.

The occupied mesh (grey), planned grasps' grippers (green), the uncertain
region (red, translucent, in front of the solid surfaces only) and the input
points (blue) are ray-cast with
`jaxsc.render.raycast` (Embree on the CPU, no OpenGL) in the net frame, from the
input camera's side, from the left and from behind, where the hidden part
of the object (and so the uncertain region) usually lies. The panels and
their titles are laid out with Pillow rather than matplotlib, whose import
and figure took most of a preview's second (`jaxsc complete --watch`
writes one per view).
"""

from __future__ import annotations

import functools
import os
import pathlib

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from jaxsc import atomic
from jaxsc.geometry import cameras
from jaxsc.meshing import marching
from jaxsc.meshing import mesh as mesh_lib
from jaxsc.render import raycast

# (title, azimuth about z from +x, elevation), degrees, net frame: the
# camera looked along +x, so it stood at azimuth 180.
VIEWS = (("input camera side", 180.0, 25.0), ("left", 90.0, 25.0),
         ("behind (hidden side)", 0.0, 25.0))
_SIZE = 320
_DISTANCE = 4.0
# Net-frame radius the picture shows: the cloud fills [-0.5, 0.5]^3 and the
# completion may reach past it.
_RADIUS = 1.1
_OCCUPIED = np.array([0.72, 0.72, 0.72])
_UNCERTAIN = np.array([0.9, 0.05, 0.05])
_GRASP = np.array([0.16, 0.67, 0.24])
_ALPHA = 0.5
_LIGHT = np.array([-0.3, -0.5, -1.0]) / np.linalg.norm([-0.3, -0.5, -1.0])
_POINTS = (31, 119, 180)  # the input points' blue
_CAPTION = 22  # pixels of the caption band above the panels
_TITLE = 20  # pixels of each panel's title band
_FONT_SIZE = 13


def _camera(azimuth_deg: float, elevation_deg: float):
  a, e = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
  eye = _DISTANCE * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a),
                              np.sin(e)])
  focal = 0.5 * _SIZE * _DISTANCE / _RADIUS / 1.15
  intrinsics = cameras.Intrinsics(focal, focal, (_SIZE - 1) / 2,
                                  (_SIZE - 1) / 2, _SIZE, _SIZE)
  return intrinsics, cameras.look_at(eye, np.zeros(3))


def _render(renderer, intrinsics, world_to_camera):
  if renderer is None:
    return raycast.empty_render(intrinsics)
  return renderer.render(intrinsics, world_to_camera)


def _shade(normals: np.ndarray) -> np.ndarray:
  return (0.35 + 0.65 * np.abs(normals @ _LIGHT))[..., None]


def draw(occupied, uncertain, points, azimuth_deg: float,
         elevation_deg: float, grasps=None) -> tuple[np.ndarray, np.ndarray]:
  """One view of the scene.

  Args:
    occupied: `Renderer` of the occupied mesh, or None if empty.
    uncertain: `Renderer` of the uncertain mesh, or None if empty.
    points: `(n, 3)` net-frame input points.
    azimuth_deg: camera azimuth about the net frame's z axis.
    elevation_deg: camera elevation.
    grasps: `Renderer` of the grippers' meshes, or None.

  Returns:
    image: `(s, s, 3)` float RGB in [0, 1].
    uv: `(k, 2)` pixel coordinates of the visible input points.
  """
  intrinsics, world_to_camera = _camera(azimuth_deg, elevation_deg)
  occ = _render(occupied, intrinsics, world_to_camera)
  unc = _render(uncertain, intrinsics, world_to_camera)
  hand = _render(grasps, intrinsics, world_to_camera)
  image = np.ones((_SIZE, _SIZE, 3))
  image[occ.hit] = (_OCCUPIED * _shade(occ.normals))[occ.hit]
  hand_front = hand.hit & (~occ.hit | (hand.depth < occ.depth))
  image[hand_front] = (_GRASP * _shade(hand.normals))[hand_front]
  # The nearest opaque surface: the object's or a gripper's.
  solid = occ.hit | hand.hit
  depth = np.where(hand_front, hand.depth, occ.depth)
  front = unc.hit & (~solid | (unc.depth < depth))
  red = _UNCERTAIN * _shade(unc.normals)
  image[front] = (1 - _ALPHA) * image[front] + _ALPHA * red[front]
  uv, z = cameras.project(cameras.apply_transform(world_to_camera, points),
                          intrinsics)
  pix = np.rint(np.nan_to_num(uv, nan=-1.0)).astype(int)
  inside = ((pix >= 0) & (pix < _SIZE)).all(axis=1) & (z > 0)
  surface = depth[pix[inside, 1], pix[inside, 0]]
  # Points behind the occupied surface are hidden; 0.03 net units of slack
  # keep the points that lie on it.
  visible = np.zeros(len(points), bool)
  visible[inside] = (surface == 0) | (z[inside] <= surface + 0.03)
  return np.clip(image, 0.0, 1.0), uv[visible]


def write_preview(path: str | os.PathLike, result, grasps=()) -> None:
  """Draws a `CompletionResult` from three sides into a PNG.

  Args:
    path: the PNG to write (temporary name, then renamed).
    result: the completion.
    grasps: gripper meshes in the output frame (`ResultGrasps.meshes`).
  """
  path = pathlib.Path(path)
  to_net = np.linalg.inv(result.net_to_output)
  renderers = []
  hands = mesh_lib.concatenate(grasps)
  for mesh in (result.occupied_surface, result.uncertain_surface, hands):
    renderers.append(raycast.Renderer(marching.transform_mesh(mesh, to_net))
                     if len(mesh.faces) else None)
  points = cameras.apply_transform(to_net, np.asarray(result.points))
  top = _CAPTION + _TITLE
  canvas = Image.new("RGB", (len(VIEWS) * _SIZE, top + _SIZE), "white")
  pen = ImageDraw.Draw(canvas)
  for k, (title, azimuth, elevation) in enumerate(VIEWS):
    image, uv = draw(*renderers[:2], points, azimuth, elevation,
                     grasps=renderers[2])
    canvas.paste(Image.fromarray(_with_points(image, uv)), (k * _SIZE, top))
    _centred(pen, title, (k + 0.5) * _SIZE, _CAPTION + _TITLE / 2)
  shown = f", {len(grasps)} best grasps (green)" if len(grasps) else ""
  _centred(pen, f"{result.name}: {result.method}, occupied (grey), uncertain "
           f"(red), input (blue){shown}", canvas.width / 2, _CAPTION / 2)
  with atomic.replacing(path) as tmp:
    # zlib level 1: a third of level 6's time, a few percent larger for a
    # picture of flat colours.
    canvas.save(tmp, format="PNG", compress_level=1)


def _with_points(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
  """`(s, s, 3)` uint8 of a `draw` image with its visible input points
  (`(k, 2)` pixel coordinates) as blue pixels."""
  out = np.rint(255 * image).astype(np.uint8)
  pix = np.rint(uv).astype(int)
  pix = pix[((pix >= 0) & (pix < _SIZE)).all(axis=1)]
  out[pix[:, 1], pix[:, 0]] = _POINTS
  return out


@functools.cache
def _font() -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
  # Pillow's own font at a size (FreeType); its bitmap font without it.
  try:
    return ImageFont.load_default(_FONT_SIZE)
  except (TypeError, OSError):
    return ImageFont.load_default()


def _centred(pen: ImageDraw.ImageDraw, text: str, x: float, y: float
             ) -> None:
  """Draws one line of black text centred on `(x, y)`."""
  # Centred by its box rather than `anchor`, which bitmap fonts lack.
  left, top, right, bottom = pen.textbbox((0, 0), text, font=_font())
  pen.text((x - (left + right) / 2, y - (top + bottom) / 2), text,
           fill="black", font=_font())
