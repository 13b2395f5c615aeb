"""A parallel-jaw gripper, its grasp frame, and a set of grasps.

Every grasp is a `(4, 4)` rigid transform from the grasp frame to the
frame of the object (the output frame of a completion, the world frame,
or a mesh's own frame), in that frame's units:

  x       the closing axis: the two fingers move along -x and +x towards
          the origin as the jaw closes;
  z       the approach: the hand moves along +z onto the object, its
          fingers point along +z;
  y       z cross x, the fingers' breadth;
  origin  the centre between the two fingertips.

In the grasp frame, at opening `o` (the gap between the fingers' inner
faces), the hand is three boxes:

  finger -x  x in [-o/2 - t, -o/2], y in [-b/2, b/2], z in [-l, 0]
  finger +x  x in [o/2, o/2 + t],   y in [-b/2, b/2], z in [-l, 0]
  palm       x in [-px/2, px/2], y in [-py/2, py/2], z in [-l - pz, -l]

with `t` the finger thickness, `b` its breadth, `l` its length and
`(px, py, pz)` the palm. The object is held on the closing line
`z = -contact_depth`: a grasp of width `w` touches its contacts at
`origin +- w/2 x - contact_depth z`. Before closing, the jaw is open at
`opening(w) = min(w + 2 clearance, max_width)`; that open hand is what the
collision checks test. The region between the fingers is meant to hold the
object and is never tested.

Pure numpy (`xnp=np` where the math also runs under jit).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

LEFT, RIGHT, PALM = 0, 1, 2
BOXES = ("finger_left", "finger_right", "palm")


@dataclasses.dataclass(frozen=True)
class Gripper:
  """Sizes of a parallel-jaw hand, in the units of the grasp poses.

  The defaults are metres and approximate a Franka Emika Hand: its stroke
  opens the fingers 80 mm apart; its fingers are about 2 cm broad, 1 cm
  thick and 5 cm long (a 4.5 cm finger plus its mount, rounded up, so the
  checks err on the safe side); its housing is about 20 cm along the
  closing axis, 6 cm thick and 6 cm tall.

  Attributes:
    max_width: largest gap between the fingers (stroke), 8 cm.
    finger_breadth: finger size along y, 2 cm.
    finger_thickness: finger size along x, 1 cm.
    finger_length: finger size along z, 5 cm.
    palm_size: `(px, py, pz)` of the housing behind the fingers,
      20 x 6 x 6 cm.
    contact_depth: how far behind the fingertips the pads close on the
      object, 2 cm (well inside the 5 cm fingers, so both pads grip it
      even when the contacts are a little off the planned line).
    clearance: extra opening on each side of the object before closing,
      1 cm: the open hand must pass the object with that much room.
  """

  max_width: float = 0.08
  finger_breadth: float = 0.02
  finger_thickness: float = 0.01
  finger_length: float = 0.05
  palm_size: tuple[float, float, float] = (0.20, 0.06, 0.06)
  contact_depth: float = 0.02
  clearance: float = 0.01

  def __post_init__(self):
    sizes = (self.max_width, self.finger_breadth, self.finger_thickness,
             self.finger_length, *self.palm_size)
    if len(self.palm_size) != 3 or not all(
        np.isfinite(s) and s > 0 for s in sizes):
      raise ValueError(f"gripper sizes must be finite and positive, got "
                       f"{self}")
    if not 0 <= self.contact_depth <= self.finger_length:
      raise ValueError(f"contact_depth must lie in [0, finger_length], got "
                       f"{self.contact_depth}")
    if not self.clearance >= 0:
      raise ValueError(f"clearance must be >= 0, got {self.clearance}")

  def opening(self, widths, xnp=np):
    """The gap of the open jaw before it closes on objects of `widths`.

    Args:
      widths: `(...)` contact widths.
      xnp: numpy or jax.numpy.

    Returns:
      `(...)` `min(widths + 2 clearance, max_width)`.
    """
    return xnp.minimum(widths + 2.0 * self.clearance, self.max_width)

  def boxes(self, openings, xnp=np):
    """The hand's three boxes in the grasp frame, at given openings.

    Args:
      openings: `(...)` gaps between the fingers' inner faces.
      xnp: numpy or jax.numpy.

    Returns:
      centres: `(..., 3, 3)` box centres, boxes ordered (finger -x,
        finger +x, palm) as `BOXES`.
      half_extents: `(3, 3)` half sizes of the same boxes (they do not
        depend on the opening).
    """
    half = self.half_extents()
    openings = xnp.asarray(openings)
    # Python floats stay weakly typed: float32 openings give float32 boxes.
    offset = 0.5 * openings + float(half[LEFT, 0])
    zero = xnp.zeros_like(offset)
    finger_z = zero - float(half[LEFT, 2])
    palm_z = zero - (self.finger_length + float(half[PALM, 2]))
    centres = xnp.stack([
      xnp.stack([-offset, zero, finger_z], -1),
      xnp.stack([offset, zero, finger_z], -1),
      xnp.stack([zero, zero, palm_z], -1)], -2)
    return centres, half

  def half_extents(self) -> np.ndarray:
    """`(3, 3)` float64 half sizes of (finger -x, finger +x, palm)."""
    finger = (self.finger_thickness, self.finger_breadth, self.finger_length)
    return 0.5 * np.array([finger, finger, self.palm_size], np.float64)

  def mesh(self, pose: np.ndarray, width: float) -> trimesh.Trimesh:
    """The open hand of one grasp as a triangle mesh (for scenes).

    Args:
      pose: `(4, 4)` grasp-to-frame transform.
      width: the grasp's contact width; drawn at `opening(width)`.

    Returns:
      The three boxes in the pose's frame, one mesh.
    """
    centres, half = self.boxes(self.opening(float(width)))
    parts = []
    for centre, size in zip(centres, half, strict=True):
      local = np.eye(4)
      local[:3, 3] = centre
      parts.append(trimesh.creation.box(2.0 * size, np.asarray(pose) @ local))
    return trimesh.util.concatenate(parts)


def grasp_poses(centres, axes, approaches, depth: float):
  """Grasp poses from contact midpoints, closing axes and approaches.

  Args:
    centres: `(g, 3)` midpoints of the two contacts.
    axes: `(g, 3)` unit closing axes (grasp x).
    approaches: `(g, 3)` unit approach directions (grasp z), orthogonal
      to `axes`.
    depth: the contacts lie `depth` behind the fingertips.

  Returns:
    `(g, 4, 4)` float64 grasp-to-frame transforms, origin at
    `centres + depth * approaches`.
  """
  x = np.asarray(axes, np.float64)
  z = np.asarray(approaches, np.float64)
  poses = np.zeros((len(x), 4, 4))
  poses[:, :3, 0] = x
  poses[:, :3, 1] = np.cross(z, x)
  poses[:, :3, 2] = z
  poses[:, :3, 3] = np.asarray(centres, np.float64) + depth * z
  poses[:, 3, 3] = 1.0
  return poses


# eq=False: the numpy fields make field-wise equality ambiguous.
@dataclasses.dataclass(frozen=True, eq=False)
class Grasps:
  """A set of parallel-jaw grasps in one frame.

  Attributes:
    poses: `(g, 4, 4)` float64 grasp-to-frame transforms (module docstring).
    widths: `(g,)` float64 distance between the two contacts.
    scores: `(g,)` float64 quality in [0, 1], higher is better.
    contacts: `(g, 2, 3)` float64 the contacts on the -x and +x finger.
  """

  poses: np.ndarray
  widths: np.ndarray
  scores: np.ndarray
  contacts: np.ndarray

  @classmethod
  def empty(cls) -> Grasps:
    """No grasp."""
    return cls(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0),
               np.zeros((0, 2, 3)))

  def __len__(self) -> int:
    return len(self.widths)

  def take(self, index) -> Grasps:
    """The grasps at an integer index array or boolean mask `(g,)`."""
    return Grasps(self.poses[index], self.widths[index], self.scores[index],
                  self.contacts[index])

  def best(self, count: int | None = None) -> Grasps:
    """The `count` highest-scoring grasps (all, when None), best first."""
    order = np.argsort(-self.scores, kind="stable")
    return self.take(order[:count])

  def records(self) -> list[dict]:
    """One JSON-serialisable dict per grasp: pose, width, score, contacts."""
    return [{"pose": p.tolist(), "width": float(w), "score": float(s),
             "contacts": c.tolist()}
            for p, w, s, c in zip(self.poses, self.widths, self.scores,
                                  self.contacts, strict=True)]
