"""Tests of `jaxsc.completion.programs`: traced programs stored on disk
give a later process (here, a new store on the same folder) the same
results without tracing again, and never a stale program."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsc import types
from jaxsc.completion import programs

_TRACES = []


def _encode(weights, cloud: types.PointCloud, key):
  _TRACES.append(1)  # runs once per trace, never for a stored program
  noise = jax.random.uniform(key, cloud.points.shape[:-1] + (1,))
  features = jnp.where(cloud.mask[..., None], cloud.points @ weights + noise,
                       0.0)
  return types.FeatureField(xy=features, yz=features.sum(-1))


def _inputs(n: int = 5):
  rng = np.random.default_rng(0)
  cloud = types.PointCloud(points=rng.normal(size=(2, n, 3)).astype(
    np.float32), mask=np.arange(n) < n - 1)
  return (rng.normal(size=(3, 4)).astype(np.float32), cloud,
          jax.random.key(3))


def _same(a, b) -> None:
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
  assert jax.tree.structure(a) == jax.tree.structure(b)


def test_a_new_store_on_the_folder_reads_the_program_instead_of_tracing(
    tmp_path):
  plain = jax.jit(_encode)(*_inputs())
  first = programs.ProgramStore(tmp_path)
  got = first.wrap(jax.jit(_encode), "encode", "model a")(*_inputs())
  _same(got, plain)
  assert (first.exported, first.loaded) == (1, 0)
  assert len(list(tmp_path.glob("*" + programs.SUFFIX))) == 1
  _TRACES.clear()
  second = programs.ProgramStore(tmp_path)
  again = second.wrap(jax.jit(_encode), "encode", "model a")
  _same(again(*_inputs()), plain)
  _same(again(*_inputs()), plain)
  assert (second.exported, second.loaded) == (1 - 1, 1)
  assert not _TRACES


def test_other_shapes_contexts_and_names_are_other_programs(tmp_path):
  store = programs.ProgramStore(tmp_path)
  store.wrap(jax.jit(_encode), "encode", "model a")(*_inputs())
  store.wrap(jax.jit(_encode), "encode", "model a")(*_inputs(7))
  store.wrap(jax.jit(_encode), "encode", "model b")(*_inputs())
  store.wrap(jax.jit(_encode), "prepare", "model a")(*_inputs())
  assert store.exported == 4
  assert len(list(tmp_path.glob("*" + programs.SUFFIX))) == 4
  # What changes a trace without changing the caller's context: the code.
  assert len(programs.code_digest()) == 64


def _check_traced_again(folder, capsys, warning):
  """A new store on `folder`, whose encode program is damaged, traces it
  again with the plain function's result and `warning`, and writes it
  whole: the next store reads it."""
  store = programs.ProgramStore(folder)
  _same(store.wrap(jax.jit(_encode), "encode", "m")(*_inputs()),
        jax.jit(_encode)(*_inputs()))
  assert (store.exported, store.loaded) == (1, 0)
  assert warning in capsys.readouterr().err
  again = programs.ProgramStore(folder)
  again.wrap(jax.jit(_encode), "encode", "m")(*_inputs())
  assert (again.exported, again.loaded) == (0, 1)


def test_an_unreadable_program_is_removed_and_traced_again(tmp_path,
                                                           capsys):
  programs.ProgramStore(tmp_path).wrap(jax.jit(_encode), "encode", "m")(
    *_inputs())
  (path,) = tmp_path.glob("*" + programs.SUFFIX)
  data = path.read_bytes()
  path.write_bytes(data[:len(data) // 3])
  _check_traced_again(tmp_path, capsys, "does not read")


def test_calls_under_a_transformation_run_the_function_itself(tmp_path):
  store = programs.ProgramStore(tmp_path)
  wrapped = store.wrap(jax.jit(_encode), "encode", "m")
  weights, cloud, key = _inputs()
  inner = jax.jit(lambda w: wrapped(w, cloud, key).yz.sum())(weights)
  grad = jax.grad(lambda w: wrapped(w, cloud, key).yz.sum())(weights)
  assert np.isfinite(float(inner)) and grad.shape == weights.shape
  assert store.exported == 0


def test_enable_sets_the_store_models_use(tmp_path):
  try:
    store = programs.enable(tmp_path)
    assert programs.current() is store and store.folder == tmp_path
  finally:
    programs.enable(None)
  assert programs.current() is None


@pytest.fixture
def model(tmp_path):
  import completion_helpers

  from jaxsc.completion import model as model_lib

  path = completion_helpers.write_random_model(
    tmp_path / "tiny.npz", completion_helpers.tiny_config(3),
    metadata={"num_points": 256})
  return lambda: model_lib._load_model.__wrapped__(str(path), "tiny", ())


def test_a_model_completes_alike_through_stored_programs(model, tmp_path):
  import completion_helpers

  view = completion_helpers.mug_view()[1]
  options = dict(points=view.points_cam, resolution=32)
  plain = model().complete(**options)
  try:
    first = programs.enable(tmp_path / "programs")
    stored = model().complete(**options)
    second = programs.enable(tmp_path / "programs")
    warm = model()
    again = warm.complete(**options)
  finally:
    programs.enable(None)
  assert first.exported >= 2 and first.loaded == 0
  assert second.exported == 0 and second.loaded == first.exported
  # The second store knew the file: its model ran the stored programs on
  # the file's weights without being built; built on demand, it has them.
  assert warm._built.cache_info().currsize == 0
  for leaf, built in zip(warm._leaves, jax.tree.leaves(warm.params),
                         strict=True):
    np.testing.assert_array_equal(leaf, built)
  for result in (stored, again):
    np.testing.assert_array_equal(result.occupied_field,
                                  plain.occupied_field)
    np.testing.assert_array_equal(result.uncertain_field,
                                  plain.uncertain_field)
    np.testing.assert_array_equal(result.labels, plain.labels)


def test_arrays_on_other_devices_run_the_function_itself(tmp_path):
  store = programs.ProgramStore(tmp_path)
  wrapped = store.wrap(jax.jit(_encode), "encode", "m")
  weights, cloud, key = _inputs()
  other = jax.devices()[-1]
  assert other != jax.devices()[0]  # conftest's 4 host devices
  moved = jax.device_put((weights, cloud), other)
  _same(wrapped(*moved, key), jax.jit(_encode)(*moved, key))
  assert store.exported == 0


def test_a_stored_file_that_fails_to_run_is_traced_again(tmp_path, capsys):
  store = programs.ProgramStore(tmp_path)
  store.wrap(jax.jit(_encode), "encode", "m")(*_inputs())
  (path,) = tmp_path.glob("*" + programs.SUFFIX)
  # A whole, readable program under that name, but not the one it names:
  # it takes other shapes.
  other = programs.ProgramStore(tmp_path / "other")
  other.wrap(jax.jit(_encode), "encode", "m")(*_inputs(7))
  (wrong,) = (tmp_path / "other").glob("*" + programs.SUFFIX)
  path.write_bytes(wrong.read_bytes())
  _check_traced_again(tmp_path, capsys, "does not run")


def _layout_files(folder):
  return sorted(folder.glob("*" + programs.LAYOUT_SUFFIX))


def test_a_layout_that_does_not_match_the_file_builds_the_model(
    model, tmp_path, capsys):
  import completion_helpers

  view = completion_helpers.mug_view()[1]
  options = dict(points=view.points_cam, resolution=16)
  folder = tmp_path / "programs"
  try:
    programs.enable(folder)
    reference = model().complete(**options)
    (layout,) = _layout_files(folder)
    data = json.loads(layout.read_text())
    data["shapes"][0] = [7, 7]
    layout.write_text(json.dumps(data))
    programs.enable(folder)
    wrong = model()
    result = wrong.complete(**options)
    assert wrong._built.cache_info().currsize == 1  # built, not trusted
    layout.write_text("{not json")
    programs.enable(folder)
    corrupt = model()
    again = corrupt.complete(**options)
  finally:
    programs.enable(None)
  assert "does not read; removed" in capsys.readouterr().err
  assert corrupt._built.cache_info().currsize == 1
  # The build wrote the layout afresh.
  assert json.loads(layout.read_text())["shapes"][0] != [7, 7]
  for out in (result, again):
    np.testing.assert_array_equal(out.labels, reference.labels)


def test_a_known_model_traces_what_is_not_stored(model, tmp_path):
  # A store that knows the file but not the program (another resolution):
  # the model is built while the first query traces, its weights concrete
  # arrays, and completes as a model loaded without any store.
  import completion_helpers

  view = completion_helpers.mug_view()[1]
  folder = tmp_path / "programs"
  try:
    programs.enable(folder)
    model().complete(points=view.points_cam, resolution=16)
    store = programs.enable(folder)
    known = model()
    assert known._built.cache_info().currsize == 0
    result = known.complete(points=view.points_cam, resolution=32)
  finally:
    programs.enable(None)
  assert store.exported >= 1
  assert known._built.cache_info().currsize == 1
  assert not any(isinstance(leaf, jax.core.Tracer)
                 for leaf in jax.tree.leaves(known.params))
  plain = model().complete(points=view.points_cam, resolution=32)
  np.testing.assert_array_equal(result.labels, plain.labels)
  np.testing.assert_array_equal(result.occupied_field, plain.occupied_field)
