"""Mesh files round-trip; the GLB scene has a translucent red node."""

import json
import os
import struct
import tempfile

import numpy as np
import pytest
import trimesh
from absl.testing import absltest, parameterized

from jaxsc.meshing import export


def _glb_json(path):
  """The JSON chunk of a binary glTF file."""
  with open(path, "rb") as f:
    data = f.read()
  length = struct.unpack("<I", data[12:16])[0]
  return json.loads(data[20:20 + length])


class ExportTest(parameterized.TestCase):

  def setUp(self):
    super().setUp()
    tmp = tempfile.TemporaryDirectory()
    self.addCleanup(tmp.cleanup)
    self.dir = tmp.name
    self.occupied = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    self.uncertain = trimesh.creation.box(extents=(0.2, 0.4, 0.3))
    self.uncertain.apply_translation((0.8, 0, 0))
    self.points = np.random.default_rng(0).uniform(-0.5, 0.5, (40, 3))

  @parameterized.parameters("ply", "obj", "off", "stl", "glb")
  def test_mesh_round_trip(self, suffix):
    path = os.path.join(self.dir, f"mesh.{suffix}")
    export.write_mesh(path, self.occupied)
    loaded = trimesh.load(path, force="mesh", process=False)
    self.assertLen(loaded.faces, len(self.occupied.faces))
    np.testing.assert_allclose(loaded.volume, self.occupied.volume,
                               rtol=1e-5)
    self.assertEqual(os.listdir(self.dir), [f"mesh.{suffix}"])

  def test_scene_has_a_separate_translucent_red_uncertain_node(self):
    path = os.path.join(self.dir, "scene.glb")
    export.write_scene(path, self.occupied, self.uncertain, self.points)
    scene = trimesh.load(path)
    self.assertEqual(set(scene.geometry), {"occupied", "uncertain", "points"})
    material = scene.geometry["uncertain"].visual.material
    self.assertEqual(material.alphaMode, "BLEND")
    rgba = np.asarray(material.baseColorFactor)
    self.assertEqual(tuple(rgba[:3]), (255, 0, 0))
    self.assertLess(rgba[3], 255)
    self.assertEqual(scene.geometry["occupied"].visual.material.alphaMode,
                     "OPAQUE")
    self.assertIsInstance(scene.geometry["points"], trimesh.PointCloud)
    np.testing.assert_allclose(scene.geometry["points"].vertices,
                               self.points, atol=1e-6)
    names = {node["name"] for node in _glb_json(path)["nodes"]}
    self.assertEqual(names, {"occupied", "uncertain", "points"})

  def test_empty_parts_are_left_out(self):
    path = os.path.join(self.dir, "scene.glb")
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int))
    export.write_scene(path, self.occupied, empty)
    self.assertEqual(set(trimesh.load(path).geometry), {"occupied"})
    with pytest.raises(ValueError, match="nothing to write"):
      export.write_scene(path, empty, None, None)

  def test_rejects_unknown_suffix(self):
    with pytest.raises(ValueError, match="suffix"):
      export.write_mesh(os.path.join(self.dir, "mesh.xyz"), self.occupied)
    with pytest.raises(ValueError, match="suffix"):
      export.write_scene(os.path.join(self.dir, "scene.ply"), self.occupied)


if __name__ == "__main__":
  absltest.main()
