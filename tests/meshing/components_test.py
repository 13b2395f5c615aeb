"""Component filtering keeps the main region and drops floaters."""

import numpy as np
import pytest
import trimesh
from absl.testing import absltest

from jaxsc.meshing import components
from jaxsc.meshing.mesh import Mesh


def _sphere(centre, subdivisions):
  mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.1)
  return trimesh.Trimesh(mesh.vertices + centre, mesh.faces, process=False)


def _union(*meshes):
  return trimesh.util.concatenate(list(meshes))


class ComponentsTest(absltest.TestCase):

  def setUp(self):
    super().setUp()
    # 5120 faces (main), 1280 faces (below half of main), 320 (floater).
    self.main = _sphere([0, 0, 0], 4)
    self.medium = _sphere([1, 0, 0], 3)
    self.small = _sphere([0, 1, 0], 2)

  def test_labels_count_the_faces_of_each_part(self):
    labels = components.face_components(
      _union(self.main, self.medium, self.small))
    self.assertEqual(sorted(np.bincount(labels)), [320, 1280, 5120])

  def test_filter_removes_floaters_and_keeps_the_main_region(self):
    mesh = _union(self.small, self.main, self.medium)
    kept = components.filter_components(mesh)
    self.assertLen(kept.faces, 5120)
    np.testing.assert_allclose(kept.vertices.mean(0), 0, atol=1e-9)
    self.assertTrue(kept.is_watertight)

  def test_thresholds_are_parameters(self):
    mesh = _union(self.small, self.main, self.medium)
    kept = components.filter_components(mesh, min_faces=100,
                                        min_fraction=0.2)
    self.assertLen(kept.faces, 5120 + 1280)

  def test_when_everything_is_small_only_the_fraction_rule_applies(self):
    # Both parts are under 1000 faces; only the one under half the largest
    # goes.
    mesh = _union(_sphere([0, 0, 0], 3), _sphere([1, 0, 0], 2))
    kept = components.filter_components(mesh, min_faces=5000)
    self.assertLen(kept.faces, 1280)

  def test_keep_largest(self):
    kept = components.keep_largest(_union(self.medium, self.main))
    self.assertLen(kept.faces, 5120)

  def test_empty_mesh_passes_through(self):
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int))
    self.assertEmpty(components.filter_components(empty).faces)
    self.assertEmpty(components.keep_largest(empty).faces)

  def test_rejects_bad_parameters(self):
    with pytest.raises(ValueError, match="min_fraction"):
      components.filter_components(self.main, min_fraction=1.5)
    with pytest.raises(ValueError, match="min_faces"):
      components.filter_components(self.main, min_faces=-1)



def test_adjacency_and_labels_equal_trimesh_and_scipy():
  """Face pairs as trimesh's `face_adjacency` (an edge of three faces joins
  none), labels as scipy numbers them, on a Mesh and a trimesh alike."""
  import scipy.sparse
  import scipy.sparse.csgraph

  parts = [_sphere([0, 0, 0], 3), _sphere([0.5, 0, 0], 1),
           _sphere([0, 0.5, 0], 2)]
  # A fin on one of the big sphere's edges: that edge now has three faces.
  big = parts[0]
  a, b = big.faces[0, :2]
  fin = trimesh.Trimesh(np.vstack([big.vertices, [[0.3, 0.3, 0.3]]]),
                        np.vstack([big.faces, [[a, b, len(big.vertices)]]]),
                        process=False)
  mesh = _union(fin, *parts[1:])
  ours = components.face_adjacency(mesh.faces)
  theirs = np.asarray(mesh.face_adjacency)
  np.testing.assert_array_equal(ours[np.lexsort(ours.T[::-1])],
                                theirs[np.lexsort(theirs.T[::-1])])
  graph = scipy.sparse.coo_matrix(
    (np.ones(len(theirs), bool), (theirs[:, 0], theirs[:, 1])),
    shape=(len(mesh.faces),) * 2)
  expected = scipy.sparse.csgraph.connected_components(graph,
                                                       directed=False)[1]
  np.testing.assert_array_equal(components.face_components(mesh), expected)
  light = Mesh.of(mesh)
  np.testing.assert_array_equal(components.face_components(light), expected)
  kept = components.keep_largest(light)
  assert isinstance(kept, Mesh)
  assert isinstance(components.keep_largest(mesh), trimesh.Trimesh)
  np.testing.assert_array_equal(kept.faces,
                                components.keep_largest(mesh).faces)


if __name__ == "__main__":
  absltest.main()
