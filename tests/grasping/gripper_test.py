"""Tests of the gripper's boxes, the grasp frame and the Grasps set."""

import numpy as np
import pytest
from absl.testing import absltest

from jaxsc.grasping import gripper as gripper_lib


class GripperTest(absltest.TestCase):

  def test_default_sizes_are_a_franka_hand(self):
    hand = gripper_lib.Gripper()
    self.assertEqual(hand.max_width, 0.08)
    np.testing.assert_allclose(hand.half_extents() * 2, [
      [0.01, 0.02, 0.05], [0.01, 0.02, 0.05], [0.20, 0.06, 0.06]])

  def test_fingers_leave_the_opening_between_their_inner_faces(self):
    hand = gripper_lib.Gripper()
    centres, half = hand.boxes(np.array([0.03, 0.06]))
    self.assertEqual(centres.shape, (2, 3, 3))
    inner = centres[:, gripper_lib.RIGHT, 0] - half[gripper_lib.RIGHT, 0]
    np.testing.assert_allclose(inner, [0.015, 0.03])
    np.testing.assert_allclose(centres[:, gripper_lib.LEFT, 0], -(
      centres[:, gripper_lib.RIGHT, 0]))
    # Fingertips at z = 0, the palm right behind the fingers.
    np.testing.assert_allclose(
      centres[:, :2, 2] + half[:2, 2][None], 0.0, atol=1e-12)
    np.testing.assert_allclose(
      centres[:, gripper_lib.PALM, 2] + half[gripper_lib.PALM, 2], -0.05)

  def test_opening_adds_clearance_up_to_the_stroke(self):
    hand = gripper_lib.Gripper()
    np.testing.assert_allclose(hand.opening(np.array([0.02, 0.07])),
                               [0.04, 0.08])

  def test_rejects_impossible_sizes(self):
    with pytest.raises(ValueError, match="positive"):
      gripper_lib.Gripper(max_width=0.0)
    with pytest.raises(ValueError, match="contact_depth"):
      gripper_lib.Gripper(contact_depth=0.06)

  def test_mesh_covers_the_boxes_of_the_pose(self):
    hand = gripper_lib.Gripper()
    pose = np.eye(4)
    pose[:3, 3] = [1.0, 2.0, 3.0]
    mesh = hand.mesh(pose, 0.04)
    np.testing.assert_allclose(mesh.bounds, [[0.9, 1.97, 2.89],
                                             [1.1, 2.03, 3.0]], atol=1e-12)


class GraspPosesTest(absltest.TestCase):

  def test_poses_are_rigid_with_the_contacts_behind_the_tips(self):
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(5, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    approach = np.cross(axes, rng.normal(size=(5, 3)))
    approach /= np.linalg.norm(approach, axis=-1, keepdims=True)
    centres = rng.normal(size=(5, 3))
    poses = gripper_lib.grasp_poses(centres, axes, approach, 0.02)
    rotation = poses[:, :3, :3]
    np.testing.assert_allclose(rotation.transpose(0, 2, 1) @ rotation,
                               np.broadcast_to(np.eye(3), (5, 3, 3)),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rotation), 1.0)
    np.testing.assert_allclose(poses[:, :3, 3] - 0.02 * approach, centres)


class GraspsTest(absltest.TestCase):

  def test_best_sorts_by_score_and_records_serialise(self):
    grasps = gripper_lib.Grasps(
      poses=np.broadcast_to(np.eye(4), (3, 4, 4)).copy(),
      widths=np.array([0.01, 0.02, 0.03]),
      scores=np.array([0.2, 0.9, 0.5]), contacts=np.zeros((3, 2, 3)))
    best = grasps.best(2)
    np.testing.assert_allclose(best.widths, [0.02, 0.03])
    self.assertLen(grasps.take(np.array([True, False, True])), 2)
    self.assertEqual(grasps.records()[1]["score"], 0.9)
    self.assertLen(gripper_lib.Grasps.empty(), 0)


if __name__ == "__main__":
  absltest.main()
