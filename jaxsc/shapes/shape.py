"""A solid object in its canonical frame, with its symmetry axis.

Every shape jaxsc renders or labels is a `Shape`: a watertight mesh in the
canonical object frame (z up, centred at its bounding-box centre, unit max
extent; see CONVENTIONS.md) plus the axis about which its body is
rotationally symmetric. The axis is what turns one depth view into a set of
equally plausible poses, hence into uncertain regions.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import trimesh


# eq=False: the numpy fields make field-wise equality ambiguous.
@dataclasses.dataclass(frozen=True, eq=False)
class Shape:
  """A watertight object in the canonical frame.

  Attributes:
    mesh: the watertight solid, z up, bbox-centred, unit max extent.
    name: identifier, unique within a dataset (a seed name or a file stem).
    up: `(3,)` float64, the up direction; always +z once loaded.
    axis_point: `(3,)` float64, a point on the body's symmetry axis.
    axis_dir: `(3,)` float64 unit vector along the symmetry axis.
    handle_mesh: the handle alone as a watertight solid in the same frame
      (procedural mugs only), or None.
    handle_angle: azimuth of the handle about the axis in radians, 0 = +x,
      or None where unknown.
    params: JSON-serialisable description of how the shape was made.
  """

  mesh: trimesh.Trimesh
  name: str
  up: np.ndarray
  axis_point: np.ndarray
  axis_dir: np.ndarray
  handle_mesh: trimesh.Trimesh | None = None
  handle_angle: float | None = None
  params: dict = dataclasses.field(default_factory=dict)

  def rotation(self, angle: float) -> np.ndarray:
    """The rigid motion turning this shape by `angle` about its axis.

    Args:
      angle: radians, right-handed about `axis_dir`.

    Returns:
      `(4, 4)` float64 homogeneous transform (canonical frame to itself).
    """
    return axis_rotation(self.axis_point, self.axis_dir, angle)


def axis_rotation(axis_point: np.ndarray, axis_dir: np.ndarray,
                  angle: float) -> np.ndarray:
  """Rotation by `angle` about the line through `axis_point` along `axis_dir`.

  Args:
    axis_point: `(3,)` a point on the axis.
    axis_dir: `(3,)` direction of the axis (any non-zero length).
    angle: radians, right-handed about `axis_dir`.

  Returns:
    `(4, 4)` float64 homogeneous transform `T` with `T @ [p, 1]` the rotated
    point.

  Raises:
    ValueError: if `axis_dir` has zero length or the inputs are not `(3,)`.
  """
  point = np.asarray(axis_point, dtype=np.float64)
  direction = np.asarray(axis_dir, dtype=np.float64)
  if point.shape != (3,) or direction.shape != (3,):
    raise ValueError(
        f"axis_point and axis_dir must be (3,), got {point.shape} and "
        f"{direction.shape}")
  norm = np.linalg.norm(direction)
  if not norm > 0:
    raise ValueError("axis_dir must be a non-zero vector")
  k = direction / norm
  cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]],
                    [-k[1], k[0], 0.0]])
  # Rodrigues' formula.
  rot = (np.eye(3) + math.sin(angle) * cross
         + (1.0 - math.cos(angle)) * cross @ cross)
  out = np.eye(4)
  out[:3, :3] = rot
  out[:3, 3] = point - rot @ point
  return out
