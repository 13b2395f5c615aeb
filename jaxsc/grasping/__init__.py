"""jaxsc.grasping: parallel-jaw grasps that respect predicted regions.

Imports no model: grasps are planned on meshes and checked against label
grids, point sets or any occupancy test.

  gripper      Gripper (Franka Hand-like sizes), the grasp frame, Grasps
  sampler      sample_grasps: antipodal candidates on a mesh (Embree rays)
  collision    batched jitted checks of the open hand against points,
               RegionGrid label grids, occupancy functions and the table
  planner      plan_grasps, check_grasps: sample, check every obstacle,
               keep the best that avoid the named ones
  evaluation   GroundTruth, evaluate_grasps: success and failure kinds
               (handle, collision, no_contact) on the true solid
"""

from jaxsc.grasping.collision import (
  LABEL_REGIONS,
  BoxLattice,
  RegionGrid,
  function_collisions,
  grid_collisions,
  point_collisions,
  table_collisions,
)
from jaxsc.grasping.evaluation import (
  FAILURES,
  GroundTruth,
  Outcome,
  evaluate_grasps,
)
from jaxsc.grasping.gripper import Grasps, Gripper, grasp_poses
from jaxsc.grasping.planner import Plan, check_grasps, plan_grasps
from jaxsc.grasping.sampler import friction_cosine, sample_grasps

__all__ = [
  "FAILURES", "LABEL_REGIONS", "BoxLattice", "Grasps", "Gripper",
  "GroundTruth", "Outcome", "Plan", "RegionGrid", "check_grasps",
  "evaluate_grasps",
  "friction_cosine", "function_collisions", "grasp_poses",
  "grid_collisions", "plan_grasps", "point_collisions",
  "sample_grasps", "table_collisions",
]
