"""Ground-truth uncertain regions: where a hidden part may be, given a view.

A mug seen from the side opposite its handle looks the same under many
turns about its body axis; the handle may be anywhere those poses put it.
Following the official `find_uncertain_regions` (method brief §4), for one
view:

1. Turn the object about its symmetry axis over a full turn in `step_deg`
   steps and render each pose from the view's camera. A pose is
   *consistent* when its depth image matches the reference pose's.
2. With fewer than `min_poses` consistent poses (the reference included)
   the view gets no uncertain label. A view that shows any part of a known
   handle (procedural mugs) gets none either.
3. Uncertain = (union of the consistent poses' occupancies) minus (their
   intersection), minus every point the camera saw as free, minus a thin
   shell around the certain body (the intersection).

Labels are 0 free, 1 occupied, 2 uncertain; the real, hidden handle lies in
the uncertain region and is labelled 2, as in the official data.

Choices that differ from the official code, and why:

- **Depth-image consistency** (`poses.depth_consistency`) instead of the
  point-cloud Chamfer-L1 <= 0.01 with a 6 % vertical guard
  (`poses.chamfer_consistency`; tests/data/uncertain_test.py compares both
  against the truth). A pixel of either image is *unexplained* when no
  pixel of the other image within one pixel lies within `depth_tolerance`
  object sizes in depth; a pose is consistent when at most
  `max_unexplained` of the reference's pixels are. The Chamfer mean
  averages a handle that peeks out over the whole cloud (5 % of the points
  moved by 0.15 sizes give ~0.004 < 0.01): on mugs it accepts ~70 % of the
  poses that show the handle (hence the official yaw window and camera-side
  hacks); the depth test accepts ~2 % and keeps every pose Chamfer keeps
  that truly looks the same, while its one-pixel slack keeps sub-pixel
  silhouette shifts of a tessellated body from breaking symmetric poses.
- **Seen-free space** removes every point that projects into the image in
  front of the observed surface or onto a background pixel (free along the
  whole ray), not just points laterally outside the visible silhouette.
- **Shell**: a fixed thickness `shell` (object sizes) to the nearest point
  of the certain body instead of the 0.99-quantile of query spacing; no
  statistical outlier removal (the seen-free cut leaves no stray points).
  Points inside the object for more than two separate arcs of the turn
  are slivers of a polygonal body of revolution, not room for a handle,
  and never uncertain (`orbit.py`).
- Poses are rendered at reduced resolution (the object spans about
  `pose_pixels` pixels) in a window covering every pose, so 72 poses cost
  about as much as one full image.

Speed: the occupancy of all query points that any pose can change is
computed once per object for every angle (`orbit.ObjectOrbit`); a view
then only renders its poses (`poses.py`) and combines bit rows.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.ndimage

from jaxsc.data import orbit as orbit_lib
from jaxsc.data import poses
from jaxsc.geometry import cameras
from jaxsc.render import raycast
from jaxsc.shapes.occupancy import OccupancyOracle
from jaxsc.shapes.shape import Shape

FREE, OCCUPIED, UNCERTAIN = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class UncertainConfig:
  """Constants of the uncertain-region labels; lengths in object sizes.

  Attributes:
    step_deg: angle between rotated poses (paper: 5); must divide 360.
    min_poses: fewest consistent poses, the reference included (paper: 4).
    test: "depth" (default) or "chamfer", the pose-consistency test.
    pose_pixels: the object's span in pixels in the consistency renders.
    depth_tolerance: depth slack of an explained pixel.
    max_unexplained: fraction of the reference's pixels allowed to be
      unexplained in a consistent pose.
    chamfer_tolerance: the "chamfer" test's threshold (paper: 0.01).
    extent_guard: the "chamfer" test's vertical guard (paper: 0.06).
    free_margin: a point counts as seen free this far in front of the
      observed surface.
    shell: thickness of the certain body's shell kept out of the region.
    envelope_margin: radial slack of the swept envelope that bounds which
      points any pose can occupy.
  """

  step_deg: float = 5.0
  min_poses: int = 4
  test: str = "depth"
  pose_pixels: int = 48
  depth_tolerance: float = 0.02
  max_unexplained: float = 0.005
  chamfer_tolerance: float = 0.01
  extent_guard: float = 0.06
  free_margin: float = 0.01
  shell: float = 0.02
  envelope_margin: float = 0.02

  def __post_init__(self):
    try:
      poses.pose_angles(self.step_deg)
    except ValueError as e:
      raise ValueError(f"UncertainConfig.{e}") from None
    if self.test not in ("depth", "chamfer"):
      raise ValueError(f"UncertainConfig.test must be 'depth' or "
                       f"'chamfer', got {self.test!r}")
    if self.min_poses < 1 or self.pose_pixels < 8:
      raise ValueError("UncertainConfig: min_poses must be >= 1 and "
                       "pose_pixels >= 8")

  @property
  def angles(self) -> np.ndarray:
    """`(k,)` float64 pose angles in radians, 0 (the reference) first."""
    return poses.pose_angles(self.step_deg)


@dataclasses.dataclass(frozen=True)
class ViewRegion:
  """The uncertain region of one view.

  Attributes:
    uncertain: `(m,)` bool over the object's query points.
    consistent: `(k,)` bool, which pose angles match the view.
    status: "ok", "handle_visible", "too_few_poses" or "empty".
  """

  uncertain: np.ndarray
  consistent: np.ndarray
  status: str


def labels_of(occupancy: np.ndarray, uncertain: np.ndarray) -> np.ndarray:
  """Per-point labels: 0 free, 1 occupied, 2 uncertain (which wins).

  Args:
    occupancy: `(m,)` bool, the object's true occupancy.
    uncertain: `(m,)` bool uncertain region.

  Returns:
    `(m,)` uint8 labels.
  """
  out = occupancy.astype(np.uint8)
  out[uncertain] = UNCERTAIN
  return out


def seen_free(points_cam: np.ndarray, depth: np.ndarray,
              intrinsics: cameras.Intrinsics, margin: float) -> np.ndarray:
  """Which points the camera saw as empty space.

  A point is seen free when it projects into the image and lies more than
  `margin` in front of every observed surface in its 3x3 pixel
  neighbourhood, background counting as infinitely far: its ray, or a
  neighbour's, passed through it without a hit. The neighbourhood keeps
  points just behind a silhouette edge from being cleared.

  Args:
    points_cam: `(p, 3)` camera-frame points.
    depth: `(h, w)` the view's z-depth, 0 = background.
    intrinsics: the camera of `depth`.
    margin: depth slack.

  Returns:
    `(p,)` bool.
  """
  uv, z = cameras.project(np.asarray(points_cam, np.float64), intrinsics)
  h, w = intrinsics.shape
  with np.errstate(invalid="ignore"):
    pix = np.rint(uv)
  ok = (np.isfinite(pix).all(axis=-1) & (pix[:, 0] >= 0) & (pix[:, 0] < w)
        & (pix[:, 1] >= 0) & (pix[:, 1] < h))
  nearest = scipy.ndimage.minimum_filter(
    np.where(depth > 0, depth, np.inf), size=3, mode="nearest")
  out = np.zeros(len(z), bool)
  cols, rows = pix[ok, 0].astype(int), pix[ok, 1].astype(int)
  out[ok] = z[ok] < nearest[rows, cols] - margin
  return out


def handle_visible(shape: Shape, view, handle_renderer: raycast.Renderer
                   ) -> bool:
  """Whether any pixel of the view shows the shape's known handle.

  A pixel shows the handle when the handle alone, rendered from the same
  camera, is hit at the view's depth there (the rendered surfaces coincide;
  elsewhere the body lies in front of the handle mesh's buried ends).

  Args:
    shape: a shape with `handle_mesh`.
    view: its view.
    handle_renderer: `Renderer(shape.handle_mesh)`.

  Returns:
    True if at least one pixel shows the handle.
  """
  del shape
  handle = handle_renderer.render(view.intrinsics, view.world_to_camera,
                                  view.object_to_world).depth
  both = (handle > 0) & (view.depth > 0)
  same = np.abs(handle - view.depth) <= 1e-4 * view.depth
  return bool((both & same).any())


class RegionLabeller:
  """Computes uncertain regions for the views of one object.

  Holds what every view of the object shares: the renderers (one BVH each),
  the query points, their orbit occupancies and the body's KD-tree.

  Args:
    shape: the object, canonical frame.
    queries: `(m, 3)` canonical query points.
    probe: `(m,)` bool, the uniformly spread queries (see `ObjectOrbit`).
    oracle: its occupancy oracle (built here if None).
    renderer: `Renderer(shape.mesh)` (built here if None).
    config: constants.
  """

  def __init__(self, shape: Shape, queries: np.ndarray,
               probe: np.ndarray | None = None,
               oracle: OccupancyOracle | None = None,
               renderer: raycast.Renderer | None = None,
               config: UncertainConfig = UncertainConfig()):
    self.shape = shape
    self.queries = np.asarray(queries, np.float64)
    self.config = config
    self.renderer = renderer or raycast.Renderer(shape.mesh)
    self.orbit = orbit_lib.ObjectOrbit(shape, self.queries, config.angles,
                                       probe, oracle,
                                       config.envelope_margin)
    self._handle_renderer = (raycast.Renderer(shape.handle_mesh)
                             if shape.handle_mesh is not None else None)

  def consistent_poses(self, view) -> np.ndarray:
    """`(k,)` bool: which pose angles explain the view (angle 0 does)."""
    config = self.config
    intrinsics = poses.pose_camera(self.shape, view, config.pose_pixels)
    depth = poses.render_poses(self.renderer, self.shape, view, intrinsics,
                               self.orbit.angles)
    size = poses.object_size(self.shape, view.object_to_world)
    if config.test == "chamfer":
      out = poses.chamfer_consistency(depth[0], depth, intrinsics, size,
                                      config.chamfer_tolerance,
                                      config.extent_guard)
    else:
      out = poses.depth_consistency(depth[0], depth, size,
                                    config.depth_tolerance,
                                    config.max_unexplained)
    out[0] = True
    return out

  def region(self, view) -> ViewRegion:
    """The uncertain region of one view over the object's query points.

    Args:
      view: a `jaxsc.data.views.View` of this object.

    Returns:
      The `ViewRegion`.
    """
    m = len(self.queries)
    none = np.zeros(m, bool)
    if (self._handle_renderer is not None
        and handle_visible(self.shape, view, self._handle_renderer)):
      return ViewRegion(none, np.zeros(len(self.orbit.angles), bool),
                        "handle_visible")
    consistent = self.consistent_poses(view)
    if consistent.sum() < self.config.min_poses:
      return ViewRegion(none, consistent, "too_few_poses")
    rows = self.orbit.rows[consistent]
    always = rows.all(axis=0)
    candidate = rows.any(axis=0) & ~always
    index = self.orbit.varying[candidate]
    index = index[~self._seen_free(view, index)]
    keep = self.orbit.distance_to_body(
      self.queries[index],
      self.queries[self.orbit.varying[always]]) > self.config.shell
    uncertain = none.copy()
    uncertain[index[keep]] = True
    return ViewRegion(uncertain, consistent,
                      "ok" if uncertain.any() else "empty")

  def _seen_free(self, view, index: np.ndarray) -> np.ndarray:
    object_to_camera = view.world_to_camera @ view.object_to_world
    points = cameras.apply_transform(object_to_camera, self.queries[index])
    margin = self.config.free_margin * poses.object_size(
      self.shape, view.object_to_world)
    return seen_free(points, view.depth, view.intrinsics, margin)
