"""Tests of the on-disk dataset: writer, reader, manifest, splits, resume."""

import concurrent.futures
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from jaxsc.data import dataset, generation, objects, queries, shard
from jaxsc.data.dataset import DatasetConfig, DatasetError
from jaxsc.geometry import cameras
from jaxsc.shapes import mugs

_TINY = DatasetConfig(
  num_objects=3, views_per_object=3, seed=5,
  queries=queries.QueryConfig(num_uniform=6_000, num_surface=500))
_FLAGS = ["--num_objects=3", "--views_per_object=3", "--seed=5",
          "--num_queries=6000", "--num_surface_queries=500",
          "--noprogress"]


def _hashes(root):
  return {e["file"]: e["sha256"]
          for e in dataset.read_manifest(root)["shards"]}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
  root = str(tmp_path_factory.mktemp("reference"))
  generation.write_dataset(root, _TINY, workers=1, progress=False)
  return root


def test_dataset_reads_back_what_was_written(reference):
  ds = dataset.Dataset(reference)
  assert ds.num_objects == 3
  manifest = ds.manifest
  assert manifest["complete"] and manifest["counts"]["views"] == 9
  assert manifest["format_version"] == dataset.FORMAT_VERSION
  assert ds.config == _TINY
  for index in range(9):
    view = ds.view(index)
    obj = ds.object(view.object_index)
    assert view.points.dtype == np.float32 and view.points.shape[1] == 3
    assert view.normals.shape == view.points.shape
    assert len(obj.queries) == _TINY.queries.num_queries
    labels = ds.labels(index)
    assert labels.dtype == np.uint8 and set(np.unique(labels)) <= {0, 1, 2}
    assert (labels == 2).any() == (view.status == "ok")
    # The cloud lies on the object: its points sit in occupied space's box.
    cloud = cameras.apply_transform(view.camera_to_gravity, view.points)
    body = cameras.apply_transform(view.object_to_gravity,
                                   obj.queries[obj.occupancy])
    assert (cloud.min(0) > body.min(0) - 0.01).all()
    assert (cloud.max(0) < body.max(0) + 0.01).all()


def test_shards_store_what_the_builder_makes(reference):
  source = dataset.read_manifest(reference)["sources"][1]
  arrays, meta = generation.build_object(_TINY, 1, source)
  with shard.ShardReader(os.path.join(reference,
                                      dataset.shard_name(1))) as reader:
    assert reader.meta == json.loads(json.dumps(meta))
    for name, array in arrays.items():
      np.testing.assert_array_equal(reader[name], array)


def test_objects_are_procedural_mugs_with_handles(reference):
  for source in dataset.read_manifest(reference)["sources"]:
    assert source["kind"] == "procedural_mug"
    assert objects.make_shape(source).handle_mesh is not None
  assert objects.object_sources(3, 5, None, "z", True) == (
    dataset.read_manifest(reference)["sources"])


def test_threads_read_views_while_the_cache_evicts(reference):
  # One open shard for three objects: nearly every read evicts the reader
  # another thread is reading, which used to read as a corrupt shard.
  serial = dataset.Dataset(reference)
  expected = [serial.view(i) for i in range(9)]
  ds = dataset.Dataset(reference, max_open=1)
  orders = np.random.default_rng(0).integers(0, 9, (6, 50))

  def read(indices):
    for i in indices:
      got, want = ds.view(i), expected[i]
      for name in ("points", "normals", "uncertain", "world_to_camera"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))

  with concurrent.futures.ThreadPoolExecutor(len(orders)) as pool:
    list(pool.map(read, orders))
  assert not ds._users and len(ds._shards) == 1


def test_splits_partition_views_and_objects(reference):
  ds = dataset.Dataset(reference)
  novel_view = [ds.split("novel_view", s) for s in dataset.SPLITS]
  assert sorted(np.concatenate(novel_view).tolist()) == list(range(9))
  # Every object in every split, each split its own views.
  assert all(set((s // 3).tolist()) == {0, 1, 2} for s in novel_view)
  views = [set((s % 3).tolist()) for s in novel_view]
  assert views == [{0}, {1}, {2}]
  instance = [ds.split("novel_instance", s) for s in dataset.SPLITS]
  owners = [set((s // 3).tolist()) for s in instance]
  assert sum(len(o) for o in owners) == 3
  assert not (owners[0] & owners[1]) and not (owners[0] & owners[2])
  with pytest.raises(ValueError, match="protocol"):
    ds.split("novel_pose", "train")


def test_splits_keep_the_paper_fractions():
  config = DatasetConfig(num_objects=200, views_per_object=40)
  splits = generation.make_splits(config, list(range(200)))
  counts = [len(splits["novel_instance"][s]["objects"])
            for s in dataset.SPLITS]
  assert counts == [140, 20, 40]
  assert [splits["novel_view"][s]["views"] for s in dataset.SPLITS] == [
    [0, 32], [32, 36], [36, 40]]


def test_interrupted_writer_resumes_to_the_same_dataset(reference, tmp_path):
  root = str(tmp_path / "resumed")

  def stop(index):
    raise KeyboardInterrupt(f"stopped after object {index}")

  with pytest.raises(KeyboardInterrupt):
    generation.write_dataset(root, _TINY, workers=1, progress=False,
                             on_shard=stop)
  assert len(os.listdir(os.path.join(root, dataset.OBJECTS_DIR))) == 1
  with pytest.raises(DatasetError, match="not finished"):
    dataset.Dataset(root)
  written = []
  generation.write_dataset(root, _TINY, workers=1, progress=False,
                           on_shard=written.append)
  assert sorted(written) == [1, 2]
  assert _hashes(root) == _hashes(reference)


def test_killed_command_resumes_to_the_same_dataset(reference, tmp_path):
  root = str(tmp_path / "killed")
  command = [sys.executable, "-m", "jaxsc.cli.main", "data",
             f"--output={root}", "--workers=1", *_FLAGS]
  process = subprocess.Popen(command, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
  shards = os.path.join(root, dataset.OBJECTS_DIR)
  deadline = time.monotonic() + 60
  while time.monotonic() < deadline and process.poll() is None:
    if os.path.isdir(shards) and any(
        f.endswith(".npz") for f in os.listdir(shards)):
      break
    time.sleep(0.05)
  process.send_signal(signal.SIGKILL)
  process.wait()
  done = [f for f in os.listdir(shards) if f.endswith(".npz")]
  assert 1 <= len(done) < 3
  subprocess.run(command, check=True, stdout=subprocess.DEVNULL,
                 stderr=subprocess.DEVNULL)
  assert _hashes(root) == _hashes(reference)
  assert not [f for f in os.listdir(shards) if not f.endswith(".npz")]


# Runs the writer and SIGKILLs it halfway through one shard member's bytes,
# flushed so the partial temporary file is on disk as a real kill leaves it.
_KILL_MID_SHARD = """
import json, os, signal, sys, zipfile
import numpy as np
from jaxsc.data import generation, shard
from jaxsc.data.dataset import DatasetConfig
root, config, kill_at = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
write, calls = shard._write_member, [0]
def dying(zf, name, array):
  calls[0] += 1
  if calls[0] < kill_at:
    return write(zf, name, array)
  data = np.ascontiguousarray(array).tobytes()
  with zf.open(zipfile.ZipInfo(name + ".npy"), "w", force_zip64=True) as g:
    g.write(data[:max(1, len(data) // 2)])
    zf.fp.flush()
    os.kill(os.getpid(), signal.SIGKILL)
shard._write_member = dying
generation.write_dataset(root, DatasetConfig.from_json(config), workers=1,
                         progress=False)
"""


def test_writer_killed_inside_a_shard_resumes_to_the_same_dataset(
    reference, tmp_path):
  root = str(tmp_path / "killed")
  with shard.ShardReader(os.path.join(reference,
                                      dataset.shard_name(0))) as reader:
    members = len(reader.names)
  # Object 0 is written; object 1 dies inside its middle member.
  kill_at = members + members // 2
  process = subprocess.run(
    [sys.executable, "-c", _KILL_MID_SHARD, root,
     json.dumps(_TINY.to_json()), str(kill_at)], stderr=subprocess.PIPE)
  assert process.returncode == -signal.SIGKILL, process.stderr.decode()
  shards = os.path.join(root, dataset.OBJECTS_DIR)
  left = sorted(os.listdir(shards))
  assert left[0].startswith(".obj_00001.npz.") and left[0].endswith(".tmp")
  assert left[1:] == ["obj_00000.npz"]
  written = []
  manifest = generation.write_dataset(root, _TINY, workers=1, progress=False,
                                      on_shard=written.append)
  assert written == [1, 2]
  assert _hashes(root) == _hashes(reference)
  assert manifest["splits"] == dataset.read_manifest(reference)["splits"]
  assert sorted(os.listdir(shards)) == [
    os.path.basename(dataset.shard_name(i)) for i in range(3)]


def _copy(reference, tmp_path):
  root = str(tmp_path / "copy")
  shutil.copytree(reference, root)
  return root, os.path.join(root, dataset.shard_name(1))


def test_reader_refuses_a_truncated_shard(reference, tmp_path):
  root, path = _copy(reference, tmp_path)
  with open(path, "r+b") as f:
    f.truncate(os.path.getsize(path) // 2)
  ds = dataset.Dataset(root)
  with pytest.raises(DatasetError, match="obj_00001.npz.*incomplete"):
    ds.view(3)


def test_reader_refuses_a_corrupt_shard(reference, tmp_path):
  root, path = _copy(reference, tmp_path)
  with shard.ShardReader(path) as reader:
    points = reader["view000/points"]
  data = bytearray(open(path, "rb").read())
  offset = data.find(points.tobytes()[:64])
  assert offset > 0
  data[offset + 5] ^= 0xFF
  with open(path, "wb") as f:
    f.write(bytes(data))
  ds = dataset.Dataset(root)
  with pytest.raises(DatasetError, match="obj_00001.npz.*corrupt"):
    ds.view(3)
  with pytest.raises(DatasetError, match="obj_00001.npz.*SHA-256"):
    ds.verify()


def test_reader_refuses_another_format_version(reference, tmp_path):
  root, _ = _copy(reference, tmp_path)
  manifest = dataset.read_manifest(root)
  manifest["format_version"] = dataset.FORMAT_VERSION + 1
  dataset.write_json(os.path.join(root, dataset.MANIFEST), manifest)
  with pytest.raises(DatasetError, match="manifest.json.*version"):
    dataset.Dataset(root)


def test_writer_refuses_a_directory_of_another_config(reference):
  other = DatasetConfig(num_objects=3, views_per_object=4, seed=5,
                        queries=_TINY.queries)
  with pytest.raises(DatasetError, match="another config"):
    generation.write_dataset(reference, other, workers=1, progress=False)


def test_mesh_directory_dataset_keeps_going_past_a_bad_file(tmp_path):
  meshes_dir = tmp_path / "meshes"
  meshes_dir.mkdir()
  mugs.make_mug(1).mesh.export(meshes_dir / "a_mug.obj")
  (meshes_dir / "b_broken.obj").write_text("v 0 0 0\nf 1 2 3\n")
  config = DatasetConfig(num_objects=5, views_per_object=2,
                         mesh_dir=str(meshes_dir), queries=_TINY.queries)
  root = str(tmp_path / "ds")
  manifest = generation.write_dataset(root, config, workers=1,
                                      progress=False)
  assert manifest["counts"]["objects"] == 2
  assert manifest["counts"]["valid_objects"] == 1
  assert "refused" in manifest["shards"][1]
  ds = dataset.Dataset(root)
  assert set(ds.split("novel_view", "train") // 2) == {0}
  assert ds.object(0).meta["source"]["kind"] == "mesh_file"
  with pytest.raises(DatasetError, match="obj_00001.npz.*no view"):
    ds.view(2)


def test_config_round_trips_through_json():
  assert DatasetConfig.from_json(_TINY.to_json()) == _TINY
  with pytest.raises(DatasetError, match="invalid dataset config"):
    DatasetConfig.from_json({**_TINY.to_json(), "colour": "red"})
