"""Tests of the Shape record and rotations about an axis."""

import numpy as np
import pytest
import trimesh

from jaxsc.shapes.shape import Shape, axis_rotation


def test_axis_rotation_matches_rodrigues_reference():
  rng = np.random.default_rng(0)
  for _ in range(20):
    point, direction = rng.normal(size=3), rng.normal(size=3)
    angle = rng.uniform(-4, 4)
    got = axis_rotation(point, direction, angle)
    expected = trimesh.transformations.rotation_matrix(angle, direction,
                                                       point)
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_axis_rotation_fixes_the_axis_and_turns_the_rest():
  point, direction = np.array([0.1, -0.2, 0.0]), np.array([0.0, 0.0, 2.0])
  turn = axis_rotation(point, direction, np.pi / 2)
  on_axis = np.array([0.1, -0.2, 0.7, 1.0])
  np.testing.assert_allclose(turn @ on_axis, on_axis, atol=1e-12)
  off = np.array([1.1, -0.2, 0.3, 1.0])  # +x of the axis by 1
  np.testing.assert_allclose(turn @ off, [0.1, 0.8, 0.3, 1.0], atol=1e-12)
  np.testing.assert_allclose(turn[:3, :3] @ turn[:3, :3].T, np.eye(3),
                             atol=1e-12)


def test_shape_rotation_uses_its_axis():
  shape = Shape(mesh=trimesh.creation.box(), name="box",
                up=np.array([0, 0, 1.0]),
                axis_point=np.array([0.2, 0.0, 0.0]),
                axis_dir=np.array([0, 0, 1.0]))
  np.testing.assert_allclose(shape.rotation(0.3),
                             axis_rotation(shape.axis_point,
                                           shape.axis_dir, 0.3))
  assert shape.handle_mesh is None and shape.params == {}


def test_bad_axes_are_refused():
  with pytest.raises(ValueError, match="non-zero"):
    axis_rotation(np.zeros(3), np.zeros(3), 1.0)
  with pytest.raises(ValueError, match=r"\(3,\)"):
    axis_rotation(np.zeros(2), np.ones(3), 1.0)
