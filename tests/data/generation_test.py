"""The dataset writer refuses resumes it cannot make right."""

import os
import re

import pytest

from jaxsc.data import dataset, generation, objects, queries, shard
from jaxsc.data.dataset import DatasetConfig, DatasetError
from jaxsc.shapes import mugs

_QUERIES = queries.QueryConfig(num_uniform=2_000, num_surface=200)


def _stop(index):
  raise KeyboardInterrupt(f"stopped after object {index}")


def test_resume_refuses_changed_meshes(tmp_path):
  meshes_dir = tmp_path / "meshes"
  meshes_dir.mkdir()
  first, second = meshes_dir / "a_mug.obj", meshes_dir / "b_mug.obj"
  mugs.make_mug(1).mesh.export(first)
  mugs.make_mug(2).mesh.export(second)
  original = first.read_bytes()
  config = DatasetConfig(num_objects=2, views_per_object=1,
                         mesh_dir=str(meshes_dir), queries=_QUERIES)
  root = str(tmp_path / "ds")
  with pytest.raises(KeyboardInterrupt):
    generation.write_dataset(root, config, workers=1, progress=False,
                             on_shard=_stop)
  sources = dataset.read_manifest(root, require_complete=False)["sources"]
  assert [s["sha256"] for s in sources] == [
    shard.file_sha256(first), shard.file_sha256(second)]
  # The written object's mesh replaced under the same name: the kept shard
  # would pair with other geometry.
  mugs.make_mug(3).mesh.export(first)
  with pytest.raises(DatasetError, match=r"a_mug\.obj changed"):
    generation.write_dataset(root, config, workers=1, progress=False)
  first.write_bytes(original)
  # A file sorted before it shifts every object by one.
  (meshes_dir / "a0.obj").write_bytes(original)
  with pytest.raises(DatasetError, match=r"object 0 was .*a_mug\.obj, now "
                                         r".*a0\.obj"):
    generation.write_dataset(root, config, workers=1, progress=False)
  os.remove(meshes_dir / "a0.obj")
  manifest = generation.write_dataset(root, config, workers=1,
                                      progress=False)
  assert manifest["complete"] and manifest["sources"] == sources
  # Ground truth rebuilt from a changed file would not be the dataset's.
  mugs.make_mug(4).mesh.export(second)
  with pytest.raises(DatasetError, match=r"b_mug\.obj.*SHA-256"):
    objects.make_shape(sources[1])


def test_second_writer_of_a_folder_is_refused(tmp_path):
  root = str(tmp_path / "ds")
  os.makedirs(root)
  config = DatasetConfig(num_objects=1, views_per_object=1, queries=_QUERIES)
  # flock belongs to an open file, so the held lock and the writer's
  # attempt conflict in one process as they would in two.
  with generation.exclusive(root):
    refusal = f"{root}: another `jaxsc data` run is writing this folder"
    with pytest.raises(DatasetError, match=re.escape(refusal)):
      generation.write_dataset(root, config, workers=1, progress=False)
    assert not os.path.exists(os.path.join(root, dataset.MANIFEST))
  manifest = generation.write_dataset(root, config, workers=1,
                                      progress=False)
  assert manifest["complete"]


def test_more_views_per_object_keep_the_first_views(tmp_path):
  """A dataset regenerated with more views per object (same seed) holds the
  same objects, queries and first views: its extra views are new views of
  the objects a model was trained on (the novel-view protocol)."""
  import numpy as np

  from jaxsc.evaluation import views

  few = queries.QueryConfig(num_uniform=300, num_surface=0)
  small = DatasetConfig(num_objects=3, views_per_object=1, seed=5,
                        queries=few)
  large = DatasetConfig(num_objects=3, views_per_object=2, seed=5,
                        view_split=(0.5, 0.0, 0.5), queries=few)
  roots = [str(tmp_path / name) for name in ("small", "large")]
  for root, config in zip(roots, (small, large), strict=True):
    generation.write_dataset(root, config, workers=1, progress=False)
  a, b = (dataset.Dataset(root) for root in roots)
  for name in dataset.SPLITS:
    assert (a.manifest["splits"]["novel_instance"][name]["objects"]
            == b.manifest["splits"]["novel_instance"][name]["objects"])
  for obj in range(3):
    np.testing.assert_array_equal(a.object(obj).queries, b.object(obj).queries)
    va, vb = a.view(obj), b.view(obj * 2)
    np.testing.assert_array_equal(va.points, vb.points)
    np.testing.assert_array_equal(va.uncertain, vb.uncertain)
  # The novel-view test split is the second view of every object; --objects
  # keeps those of one novel-instance split.
  np.testing.assert_array_equal(b.split("novel_view", "test"), [1, 3, 5])
  train = b.manifest["splits"]["novel_instance"]["train"]["objects"]
  positions = views.split_positions(roots[1], "view", "test", objects="train")
  np.testing.assert_array_equal(
    b.split("novel_view", "test")[positions], [2 * o + 1 for o in train])
  assert len(train) == 1
  with pytest.raises(ValueError, match="objects"):
    views.split_positions(roots[1], "view", "test", objects="seen")
