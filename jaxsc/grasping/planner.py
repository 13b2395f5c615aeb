"""Grasps planned on a completed shape, kept out of the regions to avoid.

`plan_grasps` samples antipodal candidates on a mesh (sampler.py), checks
every candidate's open hand against each obstacle it is given in one
batched pass per kind (collision.py):

  grid regions   each region of a `RegionGrid` by its name, e.g. a
                 completion's "occupied" and "uncertain";
  "points"       the observed points;
  "table"        the plane `z = table_height`, where the frame knows it;

drops the candidates that enter any obstacle named in `avoid`, and keeps
the best. Obstacles checked but not avoided are reported per grasp, so a
plan that ignores the uncertain region still says which grasps enter it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import trimesh

from jaxsc.grasping import collision, sampler
from jaxsc.grasping.gripper import Grasps, Gripper

POINTS, TABLE = "points", "table"


# eq=False: the numpy fields make field-wise equality ambiguous.
@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
  """The kept grasps of a plan and what each of them enters.

  Attributes:
    grasps: at most `count` grasps, best first, free of every avoided
      obstacle.
    hits: obstacle name -> `(len(grasps),)` bool, for every obstacle
      checked (all False for the avoided ones).
    num_candidates: candidates sampled before any check.
  """

  grasps: Grasps
  hits: dict[str, np.ndarray]
  num_candidates: int


def check_grasps(gripper: Gripper, grasps: Grasps, *,
                 grid: collision.RegionGrid | None = None,
                 points: np.ndarray | None = None,
                 table_height: float | None = None,
                 spacing: float = collision.DEFAULT_SPACING,
                 chunk_size: int = 1024) -> dict[str, np.ndarray]:
  """Which obstacles each grasp's open hand enters.

  Args:
    gripper: the hand.
    grasps: the grasps, in the obstacles' frame.
    grid: regions to check, or None.
    points: `(n, 3)` observed points, or None.
    table_height: the table's z, or None for no table.
    spacing: lattice spacing of the grid check.
    chunk_size: grasps per jitted call.

  Returns:
    obstacle name -> `(g,)` bool: the grid's regions, then "points" and
    "table" where given.
  """
  poses, widths = grasps.poses, grasps.widths
  hits = {}
  if grid is not None:
    hits.update(collision.grid_collisions(gripper, poses, widths, grid,
                                          spacing=spacing,
                                          chunk_size=chunk_size))
  if points is not None:
    hits[POINTS] = collision.point_collisions(gripper, poses, widths, points,
                                              chunk_size=chunk_size)
  if table_height is not None:
    hits[TABLE] = collision.table_collisions(gripper, poses, widths,
                                             table_height)
  return hits


def plan_grasps(mesh: trimesh.Trimesh, gripper: Gripper, count: int, *,
                rng: np.random.Generator,
                grid: collision.RegionGrid | None = None,
                points: np.ndarray | None = None,
                table_height: float | None = None,
                avoid: Sequence[str] = ("occupied", "uncertain", POINTS,
                                        TABLE),
                num_samples: int = 1000, friction: float = 0.5,
                num_approaches: int = 8,
                spacing: float = collision.DEFAULT_SPACING,
                chunk_size: int = 1024) -> Plan:
  """Samples, checks and keeps the best collision-free grasps.

  Args:
    mesh: the surface to grasp (a completion's occupied mesh), in the
      frame of the obstacles and the gripper's units.
    gripper: the hand.
    count: grasps to keep at most.
    rng: the source of every random choice.
    grid: regions to check (`RegionGrid.from_labels` of a completion).
    points: `(n, 3)` observed points.
    table_height: the table's z in a z-up frame, or None.
    avoid: obstacle names whose grasps are dropped; names of obstacles
      not given are ignored.
    num_samples: surface samples of the sampler.
    friction: Coulomb mu of the friction cones.
    num_approaches: approaches per contact pair.
    spacing: lattice spacing of the grid check.
    chunk_size: grasps per jitted call.

  Returns:
    The `Plan`.
  """
  candidates = sampler.sample_grasps(
    mesh, gripper, num_samples, rng=rng, friction=friction,
    num_approaches=num_approaches)
  hits = check_grasps(gripper, candidates, grid=grid, points=points,
                      table_height=table_height, spacing=spacing,
                      chunk_size=chunk_size)
  free = np.ones(len(candidates), bool)
  for name in avoid:
    if name in hits:
      free &= ~hits[name]
  # Candidates come best first, so the first free ones are the best.
  keep = np.flatnonzero(free)[:count]
  return Plan(grasps=candidates.take(keep),
              hits={name: hit[keep] for name, hit in hits.items()},
              num_candidates=len(candidates))
