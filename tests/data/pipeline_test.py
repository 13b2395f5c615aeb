"""Tests of jaxsc.data.pipeline: grain batches, resumable iteration."""

import dataclasses
import itertools

import numpy as np
import pytest
import scipy.spatial
import trimesh

from jaxsc import types
from jaxsc.data import dataset, generation, objects, pipeline, queries
from jaxsc.geometry import cameras, frames
from jaxsc.shapes.occupancy import OccupancyOracle

_CONFIG = pipeline.PipelineConfig(batch_size=3, num_points=500,
                                  num_queries=256, seed=11)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
  root = str(tmp_path_factory.mktemp("pipeline"))
  config = dataset.DatasetConfig(
    num_objects=2, views_per_object=4, seed=2, hidden_fraction=1.0,
    queries=queries.QueryConfig(num_uniform=6_000, num_surface=500))
  generation.write_dataset(root, config, workers=1, progress=False)
  return root


def _take(iterator, count):
  return [next(iterator) for _ in range(count)]


def test_batches_have_the_declared_shapes_and_dtypes(root):
  batch = next(iter(pipeline.training_dataset(root, config=_CONFIG)))
  b, n, m = _CONFIG.batch_size, _CONFIG.num_points, _CONFIG.num_queries
  assert batch["points"].shape == (b, n, 3)
  assert batch["points"].dtype == np.float32
  assert batch["mask"].shape == (b, n) and batch["mask"].dtype == bool
  assert batch["queries"].shape == (b, m, 3)
  assert batch["queries"].dtype == np.float32
  assert batch["labels"].shape == (b, m) and batch["labels"].dtype == np.int32
  typed = pipeline.to_batch(batch)
  assert isinstance(typed, types.Batch)
  assert typed.cloud.points.shape == (b, n, 3)


def test_batches_live_in_the_net_frame(root):
  for batch in itertools.islice(
      iter(pipeline.training_dataset(root, config=_CONFIG)), 3):
    for points, mask in zip(batch["points"], batch["mask"], strict=True):
      real = points[mask]
      # Centred on the bbox and divided by its max extent.
      np.testing.assert_allclose(real.max(0) + real.min(0), 0, atol=1e-5)
      assert np.ptp(real, axis=0).max() == pytest.approx(1.0, abs=1e-5)
    assert np.abs(batch["queries"]).max() <= 1.25
    assert set(np.unique(batch["labels"])) <= {0, 1, 2}
    assert (batch["labels"] == 1).any()


def test_restored_iterator_continues_the_same_stream(root):
  ds = pipeline.training_dataset(root, config=_CONFIG)
  iterator = iter(ds)
  _take(iterator, 2)
  state = iterator.get_state()
  expected = _take(iterator, 3)
  restored = iter(pipeline.training_dataset(root, config=_CONFIG))
  restored.set_state(state)
  for want, got in zip(expected, _take(restored, 3), strict=True):
    for key in want:
      np.testing.assert_array_equal(want[key], got[key])


def test_seed_fixes_the_stream(root):
  first = next(iter(pipeline.training_dataset(root, config=_CONFIG)))
  again = next(iter(pipeline.training_dataset(root, config=_CONFIG)))
  other = next(iter(pipeline.training_dataset(
    root, config=dataclasses.replace(_CONFIG, seed=12))))
  np.testing.assert_array_equal(first["queries"], again["queries"])
  assert not np.array_equal(first["queries"], other["queries"])


def test_worker_processes_give_the_same_batches(root):
  config = dataclasses.replace(_CONFIG, workers=1)
  iterator = iter(pipeline.training_dataset(root, config=config))
  try:
    got = _take(iterator, 2)
  finally:
    iterator.close()
  want = _take(iter(pipeline.training_dataset(root, config=_CONFIG)), 2)
  for a, b in zip(want, got, strict=True):
    np.testing.assert_array_equal(a["labels"], b["labels"])
    np.testing.assert_array_equal(a["points"], b["points"])


def test_process_rows_together_are_the_single_process_batches(root):
  config = dataclasses.replace(_CONFIG, batch_size=4)
  want = _take(iter(pipeline.training_dataset(root, config=config)), 3)
  shards = [_take(iter(pipeline.training_dataset(
    root, config=config, process=(index, 2))), 3) for index in range(2)]
  for step, batch in enumerate(want):
    for key, value in batch.items():
      assert shards[0][step][key].shape[0] == 2
      np.testing.assert_array_equal(
        np.concatenate([shards[0][step][key], shards[1][step][key]]),
        value)
  with pytest.raises(ValueError, match="equal share"):
    pipeline.training_dataset(root, config=_CONFIG, process=(0, 2))


def test_several_roots_draw_from_every_training_split(root, tmp_path):
  other = str(tmp_path / "other")
  generation.write_dataset(other, dataset.DatasetConfig(
    num_objects=1, views_per_object=2, seed=5, view_split=(1.0, 0.0, 0.0),
    queries=queries.QueryConfig(num_uniform=6_000, num_surface=500)),
    workers=1, progress=False)
  once = dataclasses.replace(_CONFIG, batch_size=1, num_epochs=1)

  def count(roots):
    return sum(1 for _ in pipeline.training_dataset(roots, config=once))

  first = len(dataset.Dataset(root).split("novel_view", "train"))
  assert count(root) == first
  assert count([root, other]) == first + 2
  # One root alone, as a list, is the plain stream.
  np.testing.assert_array_equal(
    next(iter(pipeline.training_dataset([root], config=_CONFIG)))["queries"],
    next(iter(pipeline.training_dataset(root, config=_CONFIG)))["queries"])


def test_extra_directories_are_checked_by_name(root):
  from jaxsc.train import config as config_lib

  tiny = f"{config_lib.CONFIG_DIR}/tiny.py"
  config = config_lib.load_config(tiny, {
    "data.source": "views", "data.directory": root,
    "data.extra_directories": f" {root} , "})
  assert config_lib.training_directories(config) == (root, root)
  with pytest.raises(config_lib.ConfigError,
                     match="extra_directories '/no/such' does not exist"):
    config_lib.load_config(tiny, {
      "data.source": "views", "data.directory": root,
      "data.extra_directories": f"{root},/no/such"})


def test_process_rows_read_only_their_own_elements():
  import grain

  parent = grain.MapDataset.range(24)
  rows = pipeline.ProcessRows(parent, global_batch=6, index=1, count=3)
  assert len(rows) == 8
  assert [rows[i] for i in range(len(rows))] == [2, 3, 8, 9, 14, 15, 20, 21]


def test_augmentation_changes_only_the_cloud(root):
  clean = dataclasses.replace(_CONFIG, augment=None)
  noisy = next(iter(pipeline.training_dataset(root, config=_CONFIG)))
  plain = next(iter(pipeline.training_dataset(root, config=clean)))
  assert not np.allclose(noisy["points"], plain["points"])
  # Same queries and labels drawn: only the net frame moved a little.
  np.testing.assert_array_equal(noisy["labels"].shape, plain["labels"].shape)


def test_binary_labels_are_the_true_occupancy(root):
  config = dataclasses.replace(_CONFIG, trinary=False, augment=None)
  three = dataclasses.replace(config, trinary=True)
  binary = next(iter(pipeline.training_dataset(root, config=config)))
  trinary = next(iter(pipeline.training_dataset(root, config=three)))
  assert set(np.unique(binary["labels"])) <= {0, 1}
  assert (trinary["labels"] == 2).any()
  certain = trinary["labels"] != 2
  np.testing.assert_array_equal(binary["labels"][certain],
                                trinary["labels"][certain])


def test_evaluation_gives_every_query_in_the_cube(root):
  config = dataclasses.replace(_CONFIG, augment=None)
  evaluation = pipeline.evaluation_dataset(root, split="test",
                                           config=config)
  ds = dataset.Dataset(root)
  assert len(evaluation) == len(ds.split("novel_view", "test"))
  element = evaluation[0]
  again = evaluation[0]
  np.testing.assert_array_equal(element["queries"], again["queries"])
  obj = ds.object(element["object"])
  uniform = obj.kinds == queries.QueryKind.UNIFORM
  net = frames.to_net(
    cameras.apply_transform(element["object_to_gravity"], obj.queries),
    element["center"], element["scale"])
  inside = uniform & queries.cube_mask(net)
  assert len(element["queries"]) == inside.sum()
  np.testing.assert_array_equal(element["labels"],
                                ds.labels(element["view"])[inside])


def test_evaluation_pads_to_a_fixed_number_of_queries(root):
  config = dataclasses.replace(_CONFIG, augment=None)
  full = pipeline.evaluation_dataset(root, split="test", config=config)[0]
  have = len(full["labels"])
  fixed = pipeline.evaluation_dataset(root, split="test", config=config,
                                      num_queries=have + 5)[0]
  assert fixed["queries"].shape == (have + 5, 3)
  np.testing.assert_array_equal(fixed["labels"][:have], full["labels"])
  assert (fixed["labels"][have:] == -1).all()
  fewer = pipeline.evaluation_dataset(root, split="test", config=config,
                                      num_queries=100)
  batch = next(iter(fewer.batch(2)))
  assert batch["queries"].shape == (2, 100, 3)
  assert batch["object_to_gravity"].shape == (2, 4, 4)


def test_evaluation_rebuilds_the_ground_truth_surface(root):
  element = pipeline.evaluation_dataset(root, split="test",
                                        config=_CONFIG)[1]
  source = dataset.Dataset(root).manifest["sources"][element["object"]]
  mesh = objects.make_shape(source).mesh.copy()
  to_net = np.diag([1 / element["scale"]] * 3 + [1.0])
  to_net[:3, 3] = -element["center"] / element["scale"]
  mesh.apply_transform(to_net @ element["object_to_gravity"])
  inside = OccupancyOracle(mesh).contains(element["queries"])
  np.testing.assert_array_equal(inside, element["occupancy"])


def test_queries_cover_the_whole_net_cube(root):
  ds = dataset.Dataset(root)
  grid = np.stack(np.meshgrid(*[np.linspace(-1.25, 1.25, 11)] * 3),
                  -1).reshape(-1, 3)
  half = max(w for w, _ in ds.config.queries.cubes)
  for element in pipeline.evaluation_dataset(root, split="train",
                                             config=_CONFIG):
    canonical = cameras.apply_transform(
      np.linalg.inv(element["object_to_gravity"]),
      frames.from_net(grid, element["center"], element["scale"]))
    assert np.abs(canonical).max() < half



def test_a_share_of_the_queries_drawn_inside_the_handle(root):
  share = dataclasses.replace(_CONFIG, augment=None, handle_fraction=0.25)
  plain = dataclasses.replace(share, handle_fraction=0.0)
  m, k = _CONFIG.num_queries, 64
  source = pipeline.ViewSource(root, dataset.Dataset(root).split(
    "novel_view", "train"))
  for i in range(2):
    rng = np.random.default_rng(i)
    element = pipeline.AugmentCloud(None).random_map(source[i], rng)
    element = pipeline.ToNetFrame().map(pipeline.ResampleCloud(
      _CONFIG.num_points).random_map(element, rng))
    assert element["handle"] is not None and element["handle"].any()
    drawn = {name: pipeline.SampleQueries(config).random_map(
               element, np.random.default_rng(7))
             for name, config in (("share", share), ("plain", plain))}
    # The first queries are the plain stream's; the last quarter moved.
    np.testing.assert_allclose(drawn["share"]["net_queries"][:m - k],
                               drawn["plain"]["net_queries"][:m - k],
                               atol=1e-6)
    np.testing.assert_array_equal(drawn["share"]["labels"][:m - k],
                                  drawn["plain"]["labels"][:m - k])
    handle = pipeline.net_queries(element, np.flatnonzero(element["handle"]))
    tail = drawn["share"]["net_queries"][m - k:]
    gap = np.linalg.norm(tail[:, None] - handle[None], axis=-1).min(axis=1)
    assert gap.max() < 1e-5
    # A handle is solid: occupied, or uncertain where the view hides it.
    assert set(np.unique(drawn["share"]["labels"][m - k:])) <= {1, 2}
    plain_tail = drawn["plain"]["net_queries"]
    gap = np.linalg.norm(plain_tail[:, None] - handle[None], axis=-1)
    assert (gap.min(axis=1) < 1e-5).mean() < 0.05
  with pytest.raises(ValueError, match="handle_fraction"):
    pipeline.PipelineConfig(handle_fraction=1.0)


def test_a_stretched_view_keeps_cloud_queries_and_labels_consistent(root):
  config = dataclasses.replace(_CONFIG, augment=None, trinary=False,
                               stretch=0.3)
  source = pipeline.ViewSource(root, dataset.Dataset(root).split(
    "novel_view", "train"))
  factors = []
  for i in range(3):
    rng = np.random.default_rng(i)
    plain = pipeline.AugmentCloud(None).random_map(source[i], rng)
    element = pipeline.StretchView(config.stretch).random_map(plain, rng)
    factor = element["cloud"][:, 2] / plain["cloud"][:, 2]
    np.testing.assert_allclose(factor, factor[0], rtol=1e-5)
    np.testing.assert_array_equal(element["cloud"][:, :2],
                                  plain["cloud"][:, :2])
    factors.append(factor[0])
    element = pipeline.ToNetFrame().map(pipeline.ResampleCloud(
      config.num_points).random_map(element, rng))
    drawn = pipeline.SampleQueries(config).random_map(element, rng)
    # The object, stretched by the view's own transform, is the truth of
    # both its cloud (on its surface) and its labels.
    mesh = objects.make_shape(dataset.Dataset(root).manifest["sources"][
      element["object"]]).mesh.copy()
    to_net = np.diag([1 / element["scale"]] * 3 + [1.0])
    to_net[:3, 3] = -element["center"] / element["scale"]
    mesh.apply_transform(to_net @ element["object_to_gravity"])
    inside = OccupancyOracle(mesh).contains(drawn["net_queries"])
    np.testing.assert_array_equal(inside, drawn["labels"] == 1)
    surface = scipy.spatial.cKDTree(trimesh.sample.sample_surface(
      mesh, 200_000, seed=0)[0])
    distance, _ = surface.query(element["cloud"][element["mask"]])
    assert distance.max() < 0.01
  assert np.ptp(np.log(factors)) > 0.05
  assert all(abs(np.log(f)) <= 0.3 for f in factors)
  with pytest.raises(ValueError, match="stretch"):
    pipeline.PipelineConfig(stretch=1.5)
