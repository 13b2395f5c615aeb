"""Grasps judged against the true solid they were meant to hold.

A grasp planned on a prediction succeeds on the true object when

  1. its open hand (gripper.py, at `opening(width)`) is free of the true
     solid, hidden parts included, and of the table where there is one;
  2. closing the jaw finds two contacts on the true surface: along the
     closing line `origin - contact_depth z + s x`, the first surface each
     finger meets from its open position, the -x finger before the +x one;
  3. that pair is antipodal: the closing axis lies within the friction
     cone, `atan(mu)`, of both inward normals; and the true width is at
     most `max_width`.

This is the contact-line model of a parallel jaw (as in Dex-Net's
antipodal grasp metric): each pad is reduced to its point on the line.
Failures are counted by kind, the first that applies:

  handle      the open hand enters the handle part (a hidden handle when
              the view could not see it);
  collision   it enters the solid elsewhere, or the table;
  no_contact  it is free, but closing finds no antipodal pair.

Occupancy is exact (`shapes.occupancy.OccupancyOracle`) at the lattice
points of `collision.BoxLattice`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from jaxsc.grasping import collision, sampler
from jaxsc.grasping.gripper import Gripper
from jaxsc.shapes import occupancy

FAILURES = ("handle", "collision", "no_contact")


# eq=False: the numpy fields make field-wise equality ambiguous.
@dataclasses.dataclass(frozen=True, eq=False)
class Outcome:
  """How each grasp fared on the true object.

  Attributes:
    failure: `(g,)` str: "" for a success, else one of `FAILURES`.
    widths: `(g,)` float64 true contact width, NaN where no pair was found.
  """

  failure: np.ndarray
  widths: np.ndarray

  @property
  def success(self) -> np.ndarray:
    """`(g,)` bool."""
    return self.failure == ""

  def counts(self) -> dict[str, int]:
    """`{"success": ..., "handle": ..., "collision": ..., "no_contact":}`."""
    out = {"success": int(self.success.sum())}
    out.update({kind: int((self.failure == kind).sum()) for kind in FAILURES})
    return out


class GroundTruth:
  """The true solid of one object, ready to judge many grasps.

  Args:
    mesh: the whole watertight solid (a mug with its handle), in the
      grasps' frame and units.
    handle_mesh: the handle part alone, watertight, same frame; None for
      objects without a hidden part.
    oracle_resolution: cells of the exact occupancy oracles.
  """

  def __init__(self, mesh: trimesh.Trimesh,
               handle_mesh: trimesh.Trimesh | None = None,
               oracle_resolution: int = 128):
    self.mesh = mesh
    self.handle_mesh = handle_mesh
    self.solid = occupancy.OccupancyOracle(mesh, oracle_resolution)
    self.handle = (None if handle_mesh is None else
                   occupancy.OccupancyOracle(handle_mesh, oracle_resolution))
    self.rays = sampler.intersector(mesh)


def evaluate_grasps(truth: GroundTruth, gripper: Gripper, poses, widths, *,
                    friction: float = 0.5, table_height: float | None = None,
                    spacing: float = collision.DEFAULT_SPACING) -> Outcome:
  """Judges grasps against the true solid (module docstring).

  Args:
    truth: the true object.
    gripper: the hand the grasps were planned for.
    poses: `(g, 4, 4)` grasp-to-frame transforms.
    widths: `(g,)` planned contact widths (they set the open hand).
    friction: Coulomb mu of the friction cones.
    table_height: the table's z in the frame, or None for no table.
    spacing: lattice spacing of the collision test.

  Returns:
    The `Outcome` of every grasp.
  """
  poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
  widths = np.asarray(widths, np.float64).reshape(-1)
  failure = np.full(len(poses), "", dtype=object)
  true_widths = np.full(len(poses), np.nan)
  if not len(poses):
    return Outcome(failure.astype(str), true_widths)
  hits = collision.function_collisions(truth.solid.contains, gripper, poses,
                                       widths, spacing=spacing)
  if table_height is not None:
    hits |= collision.table_collisions(gripper, poses, widths, table_height)
  contact, true_widths = _contacts(truth, gripper, poses, widths, friction)
  failure[~contact] = "no_contact"
  failure[hits] = "collision"
  if truth.handle is not None:
    handle = collision.function_collisions(
      truth.handle.contains, gripper, poses, widths, spacing=spacing)
    failure[handle] = "handle"
  return Outcome(failure.astype(str), true_widths)


def _contacts(truth: GroundTruth, gripper: Gripper, poses: np.ndarray,
              widths: np.ndarray, friction: float
              ) -> tuple[np.ndarray, np.ndarray]:
  """Whether closing each jaw finds an antipodal pair, and its width."""
  x, z = poses[:, :3, 0], poses[:, :3, 2]
  centre = poses[:, :3, 3] - gripper.contact_depth * z
  half = 0.5 * gripper.opening(widths)[:, None]
  start = np.concatenate([centre - half * x, centre + half * x])
  direction = np.concatenate([x, -x])
  hit, points, normals = sampler.first_hits(truth.rays, truth.mesh, start,
                                            direction)
  g = len(poses)
  # Signed positions of the contacts along the closing axis.
  s1 = np.einsum("gi,gi->g", points[:g] - centre, x)
  s2 = np.einsum("gi,gi->g", points[g:] - centre, x)
  width = s2 - s1
  cone = sampler.friction_cosine(friction)
  found = (hit[:g] & hit[g:] & (s1 >= -half[:, 0]) & (s2 <= half[:, 0])
           & (width >= 0))
  antipodal = ((np.einsum("gi,gi->g", x, -normals[:g]) >= cone)
               & (np.einsum("gi,gi->g", x, normals[g:]) >= cone))
  ok = found & antipodal & (width <= gripper.max_width)
  return ok, np.where(found, width, np.nan)
