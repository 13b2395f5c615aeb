"""Tests of grasp evaluation against a true solid with a handle."""

import numpy as np
import trimesh
from absl.testing import absltest

from jaxsc.grasping import collision, evaluation, sampler
from jaxsc.grasping import gripper as gripper_lib

HAND = gripper_lib.Gripper()


def _top_down(centre, axis):
  """A grasp closing along `axis` around `centre`, approaching from above."""
  return gripper_lib.grasp_poses(np.array([centre]), np.array([axis]),
                                 np.array([[0, 0, -1.0]]),
                                 HAND.contact_depth)[0]


def _mug_like():
  """A 4 x 4 x 8 cm body and a 1 x 2 x 4 cm handle 1 cm off its +x side."""
  body = trimesh.creation.box((0.04, 0.04, 0.08))
  handle = trimesh.creation.box((0.01, 0.02, 0.04))
  handle.apply_translation([0.035, 0.0, 0.0])
  return trimesh.util.concatenate([body, handle]), handle


class EvaluateTest(absltest.TestCase):

  @classmethod
  def setUpClass(cls):
    super().setUpClass()
    mesh, handle = _mug_like()
    cls.truth = evaluation.GroundTruth(mesh, handle, oracle_resolution=48)

  def test_each_kind_of_grasp_is_judged_as_such(self):
    poses = np.stack([
      _top_down([0, 0, 0.03], [0, 1.0, 0]),   # across y: clear of the handle
      _top_down([0, 0, 0.02], [1.0, 0, 0]),   # across x: a finger in the
                                              # hidden handle
      _top_down([0, 0, 0.03], [0, 1.0, 0]),   # too narrow: fingers in body
      _top_down([0, 0.2, 0.03], [0, 1.0, 0]),  # nothing between the fingers
    ])
    widths = np.array([0.04, 0.04, 0.01, 0.04])
    outcome = evaluation.evaluate_grasps(self.truth, HAND, poses, widths)
    np.testing.assert_array_equal(
      outcome.failure, ["", "handle", "collision", "no_contact"])
    np.testing.assert_array_equal(outcome.success, [True, False, False,
                                                    False])
    np.testing.assert_allclose(outcome.widths[0], 0.04, atol=1e-6)
    self.assertTrue(np.isnan(outcome.widths[3]))
    self.assertEqual(outcome.counts(), {"success": 1, "handle": 1,
                                        "collision": 1, "no_contact": 1})

  def test_table_counts_as_a_collision(self):
    pose = _top_down([0, 0, -0.03], [0, 1.0, 0])
    outcome = evaluation.evaluate_grasps(self.truth, HAND, pose[None],
                                         [0.04], table_height=-0.04)
    np.testing.assert_array_equal(outcome.failure, ["collision"])

  def test_a_grasp_off_the_friction_cone_has_no_contact(self):
    # Closing along the diagonal, a little off the corner edges: each pad
    # meets a face at 45 degrees, outside the mu = 0.5 cone.
    diagonal = np.array([1.0, 1.0, 0]) / np.sqrt(2)
    pose = _top_down([-0.003, 0.003, 0.03], diagonal)
    outcome = evaluation.evaluate_grasps(self.truth, HAND, pose[None],
                                         [0.056])
    np.testing.assert_array_equal(outcome.failure, ["no_contact"])
    # Both pads did touch: only the cone test failed.
    self.assertTrue(np.isfinite(outcome.widths[0]))


class GroundTruthGraspsTest(absltest.TestCase):

  def test_free_grasps_sampled_on_the_true_solid_all_succeed(self):
    box = trimesh.creation.box((0.04, 0.06, 0.10))
    truth = evaluation.GroundTruth(box, oracle_resolution=48)
    grasps = sampler.sample_grasps(box, HAND, 60, num_approaches=4,
                                   rng=np.random.default_rng(0))
    free = ~collision.function_collisions(truth.solid.contains, HAND,
                                          grasps.poses, grasps.widths)
    self.assertGreater(free.sum(), 10)
    grasps = grasps.take(free)
    outcome = evaluation.evaluate_grasps(truth, HAND, grasps.poses,
                                         grasps.widths)
    np.testing.assert_array_equal(outcome.failure, "")
    np.testing.assert_allclose(outcome.widths, grasps.widths, atol=1e-6)


if __name__ == "__main__":
  absltest.main()
