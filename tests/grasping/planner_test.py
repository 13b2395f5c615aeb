"""Tests of planning: sampling, checking and avoiding regions."""

import numpy as np
import trimesh
from absl.testing import absltest

from jaxsc.grasping import collision, planner
from jaxsc.grasping import gripper as gripper_lib

HAND = gripper_lib.Gripper()


def _plan(avoid, count=10_000, **kwargs):
  return planner.plan_grasps(
    PlanTest.cube, HAND, count, rng=np.random.default_rng(0),
    grid=PlanTest.grid, num_samples=80, num_approaches=6, avoid=avoid,
    **kwargs)


class PlanTest(absltest.TestCase):

  cube = trimesh.creation.box((0.04, 0.04, 0.04))

  @classmethod
  def setUpClass(cls):
    super().setUpClass()
    # A slab beside the cube's +x face, where a hidden handle would be.
    slab = trimesh.creation.box((0.008, 0.02, 0.04))
    slab.apply_translation([0.03, 0.0, 0.0])
    PlanTest.grid = collision.RegionGrid.from_meshes(
      {"occupied": cls.cube, "uncertain": slab}, 0.0025,
      oracle_resolution=32)

  def test_avoiding_the_region_removes_exactly_the_grasps_that_enter_it(self):
    everything = _plan(("occupied",))
    enters = everything.hits["uncertain"]
    self.assertTrue(0 < enters.sum() < len(enters))
    self.assertFalse(everything.hits["occupied"].any())
    safe = _plan(("occupied", "uncertain"))
    np.testing.assert_array_equal(
      safe.grasps.poses, everything.grasps.take(~enters).poses)
    self.assertFalse(safe.hits["uncertain"].any())
    self.assertEqual(safe.num_candidates, everything.num_candidates)

  def test_keeps_the_best_count_and_checks_points_and_table(self):
    safe = _plan(("occupied", "uncertain"))
    best = _plan(("occupied", "uncertain", "points", "table"), count=5,
                 points=np.zeros((0, 3)), table_height=-1.0)
    np.testing.assert_array_equal(best.grasps.poses, safe.grasps.poses[:5])
    self.assertEqual(set(best.hits), {"occupied", "uncertain", "points",
                                      "table"})
    on_table = _plan(("table",), table_height=-0.02)
    self.assertFalse(on_table.hits["table"].any())
    self.assertLess(len(on_table.grasps), on_table.num_candidates)


if __name__ == "__main__":
  absltest.main()
