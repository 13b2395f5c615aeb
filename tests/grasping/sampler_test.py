"""Tests of the antipodal sampler on solids with known grasps."""

import numpy as np
import trimesh
from absl.testing import absltest

from jaxsc.grasping import gripper as gripper_lib
from jaxsc.grasping import sampler

HAND = gripper_lib.Gripper()


def _sample(mesh, hand=HAND, seed=0, **kwargs):
  return sampler.sample_grasps(mesh, hand, 150, num_approaches=4,
                               rng=np.random.default_rng(seed), **kwargs)


class BoxTest(absltest.TestCase):

  box = trimesh.creation.box((0.04, 0.06, 0.10))

  def test_finds_both_sides_that_fit_and_not_the_long_one(self):
    grasps = _sample(self.box)
    axes = grasps.poses[:, :3, 0]
    # The 10 cm side exceeds the 8 cm stroke: no grasp closes along z.
    np.testing.assert_allclose(axes[:, 2], 0.0, atol=1e-6)
    along_x = np.abs(axes[:, 0]) > 0.5
    np.testing.assert_allclose(np.abs(axes[along_x, 0]), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.abs(axes[~along_x, 1]), 1.0, atol=1e-6)
    np.testing.assert_allclose(grasps.widths[along_x], 0.04, atol=1e-6)
    np.testing.assert_allclose(grasps.widths[~along_x], 0.06, atol=1e-6)
    self.assertTrue(along_x.any() and (~along_x).any())

  def test_contacts_lie_on_the_closing_line_of_the_pose(self):
    grasps = _sample(self.box)
    x, z = grasps.poses[:, :3, 0], grasps.poses[:, :3, 2]
    centre = grasps.poses[:, :3, 3] - HAND.contact_depth * z
    half = 0.5 * grasps.widths[:, None]
    np.testing.assert_allclose(grasps.contacts[:, 0], centre - half * x,
                               atol=1e-6)
    np.testing.assert_allclose(grasps.contacts[:, 1], centre + half * x,
                               atol=1e-6)
    np.testing.assert_allclose(np.einsum("gi,gi->g", x, z), 0.0, atol=1e-9)

  def test_none_wider_than_a_smaller_opening(self):
    grasps = _sample(self.box, gripper_lib.Gripper(max_width=0.05))
    self.assertNotEmpty(grasps)
    np.testing.assert_allclose(grasps.widths, 0.04, atol=1e-6)

  def test_is_seeded_and_sorted(self):
    a, b = _sample(self.box, seed=3), _sample(self.box, seed=3)
    np.testing.assert_array_equal(a.poses, b.poses)
    self.assertTrue(np.all(np.diff(a.scores) <= 0))
    self.assertTrue(np.all((a.scores >= 0) & (a.scores <= 1)))


class CylinderTest(absltest.TestCase):

  radius, sections = 0.03, 64
  cylinder = trimesh.creation.cylinder(radius=0.03, height=0.12, sections=64)

  def test_closes_through_the_axis_at_the_diameter(self):
    grasps = _sample(self.cylinder)
    self.assertNotEmpty(grasps)
    # Side facets are flat: their normals cross the axis within half a
    # facet, and opposite facets lie twice the apothem apart.
    apothem = self.radius * np.cos(np.pi / self.sections)
    np.testing.assert_allclose(grasps.widths, 2 * apothem, atol=1e-6)
    axes = grasps.poses[:, :3, 0]
    np.testing.assert_allclose(axes[:, 2], 0.0, atol=1e-6)
    mid = grasps.contacts.mean(axis=1)
    offset = np.abs(np.cross(axes[:, :2], mid[:, :2]))
    self.assertLessEqual(offset.max(),
                         self.radius * np.sin(np.pi / self.sections) + 1e-6)


class FrictionTest(absltest.TestCase):

  def test_a_cone_holds_only_with_enough_friction(self):
    # Half-angle atan(0.3) = 16.7 deg: opposite sides meet at 33.4 deg,
    # outside a mu = 0.5 cone (26.6 deg), inside a mu = 1 cone (45 deg).
    cone = trimesh.creation.cone(radius=0.03, height=0.1, sections=64)
    self.assertEmpty(_sample(cone, friction=0.5))
    self.assertNotEmpty(_sample(cone, friction=1.0))


if __name__ == "__main__":
  absltest.main()
