"""TF trees: the frames of a robot's `/tf` and `/tf_static`, and poses
between them.

A tree holds, for each child frame, its parent and the child's pose in the
parent (`parent_T_child`, TF's translation and scalar-last quaternion),
either static (`/tf_static`) or as a time series (`/tf`). `pose` chains
them from a frame to any frame of the same tree, taking each dynamic
transform nearest in time: no interpolation, so a pose is always one that
was recorded. Frame names are compared without a leading "/" (ROS 1's tf
prefixes), as tf2 does. Pure numpy: the bag reader (`io.rosbag`) fills it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxsc.io import camera
from jaxsc.io.errors import InputError


def frame_name(frame_id: str) -> str:
  """A TF frame id as tf2 compares it: without a leading "/"."""
  return str(frame_id).strip().lstrip("/")


@dataclasses.dataclass
class _Edge:
  """A child frame's transforms in its parent: times in nanoseconds and
  7 values `x y z qx qy qz qw` each (one row for a static transform);
  `lookup` holds them as sorted `(k,)` and `(k, 7)` arrays once read."""

  parent: str
  static: bool
  times: list = dataclasses.field(default_factory=list)
  values: list = dataclasses.field(default_factory=list)
  lookup: tuple[np.ndarray, np.ndarray] | None = None


class TfTree:
  """The frames of a recording and their transforms.

  Attributes:
    source: the recording's name, for errors.
  """

  def __init__(self, source: str):
    self.source = source
    self._edges: dict[str, _Edge] = {}

  def __bool__(self) -> bool:
    return bool(self._edges)

  @property
  def frames(self) -> list[str]:
    """Every frame named in the tree, sorted."""
    names = set(self._edges) | {e.parent for e in self._edges.values()}
    return sorted(names)

  def add(self, parent: str, child: str, time_ns: int, values,
          static: bool) -> None:
    """Records one transform, `parent_T_child`.

    Args:
      parent, child: frame ids (a leading "/" is dropped).
      time_ns: its stamp in nanoseconds (ignored for a static transform).
      values: 7 numbers, translation `x y z` and quaternion `qx qy qz qw`.
      static: True for `/tf_static` (valid at all times).

    Raises:
      InputError: naming the recording, if the child already has another
        parent (a TF tree gives each frame one parent).
    """
    parent, child = frame_name(parent), frame_name(child)
    edge = self._edges.get(child)
    if edge is None:
      edge = self._edges[child] = _Edge(parent, static)
    elif edge.parent != parent:
      raise InputError(self.source, f"TF frame {child!r} has two parents, "
                       f"{edge.parent!r} and {parent!r}: not a tree")
    if static or edge.static:
      # A static transform republished (a latched topic recorded twice)
      # replaces the old one.
      edge.static, edge.times, edge.values = True, [0], [values]
    else:
      edge.times.append(int(time_ns))
      edge.values.append(values)
    edge.lookup = None

  def chain(self, frame: str) -> list[str]:
    """`[frame, its parent, ..., the root]`.

    Raises:
      InputError: if the parents loop.
    """
    frames = [frame_name(frame)]
    while frames[-1] in self._edges:
      parent = self._edges[frames[-1]].parent
      if parent in frames:
        raise InputError(self.source, f"TF frames loop: "
                         f"{' -> '.join(frames + [parent])}")
      frames.append(parent)
    return frames

  def root(self, frame: str) -> str:
    """The root of the tree that holds `frame`."""
    return self.chain(frame)[-1]

  def pose(self, frame: str, world: str, time_ns: int
           ) -> tuple[np.ndarray, float]:
    """`world_T_frame` at a time, through the tree's common root.

    Args:
      frame: the frame whose pose is wanted (e.g. a camera's optical
        frame).
      world: the frame it is expressed in; any frame of the same tree.
      time_ns: nanoseconds; each dynamic transform is the one nearest.

    Returns:
      pose: `(4, 4)` float64 rigid transform taking `frame` coordinates
        to `world` coordinates, translation in the tree's unit (metres).
      gap: the largest time in seconds between `time_ns` and a dynamic
        transform used (0 for static chains).

    Raises:
      InputError: if either frame is missing or they lie in different
        trees.
    """
    frame, world = frame_name(frame), frame_name(world)
    known = self.frames
    for name in (frame, world):
      if name not in known:
        raise InputError(self.source, f"TF has no frame {name!r}; its "
                         f"frames: {', '.join(known)}")
    to_root, gap = self._to_root(frame, time_ns)
    world_to_root, world_gap = self._to_root(world, time_ns)
    if self.root(frame) != self.root(world):
      raise InputError(self.source, f"TF frames {frame!r} and {world!r} "
                       f"are in different trees (roots "
                       f"{self.root(frame)!r} and {self.root(world)!r})")
    return np.linalg.inv(world_to_root) @ to_root, max(gap, world_gap)

  def _to_root(self, frame: str, time_ns: int) -> tuple[np.ndarray, float]:
    """`root_T_frame` and the largest time gap in seconds."""
    pose, gap = np.eye(4), 0.0
    for child in self.chain(frame)[:-1]:
      values, seconds = self._nearest(self._edges[child], time_ns)
      pose = camera.pose_from_tf(values, f"{self.source}: TF {child!r}"
                                 ) @ pose
      gap = max(gap, seconds)
    return pose, gap

  @staticmethod
  def _nearest(edge: _Edge, time_ns: int) -> tuple[np.ndarray, float]:
    """The edge's 7 values nearest in time and their distance in s."""
    if edge.lookup is None:
      times = np.asarray(edge.times, np.int64)
      order = np.argsort(times, kind="stable")
      edge.lookup = times[order], np.asarray(edge.values, np.float64)[order]
    times, values = edge.lookup
    if edge.static:
      return values[0], 0.0
    right = int(np.searchsorted(times, time_ns))
    candidates = [i for i in (right - 1, right) if 0 <= i < len(times)]
    best = min(candidates, key=lambda i: abs(int(times[i]) - time_ns))
    return values[best], abs(int(times[best]) - time_ns) * 1e-9
