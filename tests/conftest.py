"""Makes JAX strict and multi-device for every test; shared fixtures.

XLA_FLAGS must be set before jax initialises its backend, hence at import.
The fixtures wrap `completion_helpers` (random-weight models, rendered
mugs): tests take them as arguments, with no `sys.path` edits.
"""

import importlib.util
import os
import pathlib
import sys

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Commands run here (in-process or as subprocesses) leave the user's JAX
# compilation cache alone; tests/cli/compile_cache_test.py turns it on.
os.environ.setdefault("JAXSC_COMPILATION_CACHE", "off")
_flags = os.environ.get("XLA_FLAGS", "")
if "xla_force_host_platform_device_count" not in _flags:
  os.environ["XLA_FLAGS"] = (
    _flags + " --xla_force_host_platform_device_count=4"
  ).strip()

import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_platforms", "cpu")


def _import_helpers():
  """`tests/completion_helpers.py`, imported by path, once.

  `--import-mode=importlib` puts no test folder on `sys.path`. The module
  is registered under its plain name, so the benchmarks (and any test that
  imports `completion_helpers` itself) share this one module.
  """
  name = "completion_helpers"
  if name not in sys.modules:
    spec = importlib.util.spec_from_file_location(
      name, pathlib.Path(__file__).with_name(f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
  return sys.modules[name]


helpers = _import_helpers()


@pytest.fixture(scope="session")
def random_model(tmp_path_factory):
  """Factory of tiny random-weight ConvONet files, each in a new folder.

  `random_model(num_classes=3, *, seed=0, metadata=None, name="tiny")`
  returns the `.npz` path; `metadata` goes to the JSON beside it. A test
  that writes beside its model (stored thresholds) takes its own here.
  """
  def make(num_classes: int = 3, *, seed: int = 0,
           metadata: dict | None = None, name: str = "tiny"):
    path = tmp_path_factory.mktemp("model") / f"{name}.npz"
    return helpers.write_random_model(path, helpers.tiny_config(num_classes),
                                      seed=seed, metadata=metadata)
  return make


@pytest.fixture(scope="session")
def trinary_model_path(random_model):
  """A trinary `tiny.npz` (seed 0, 256 points) shared by every module.

  Read-only: tests load or copy it and never write beside it.
  """
  return random_model(3, metadata={"num_points": 256})


@pytest.fixture(scope="session")
def mug_view():
  """`completion_helpers.mug_view`: `(shape, view)` of a procedural mug."""
  return helpers.mug_view


@pytest.fixture(scope="session")
def table_view(mug_view):
  """A mug on a table, handle hidden; shared, so read it, never write it."""
  return mug_view(with_table=True)[1]


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
  """Two procedural mugs x 4 views, every view handle-hidden, 4000 uniform
  queries each; read-only (evaluation and sweep tests share it)."""
  from jaxsc.data import generation, queries
  from jaxsc.data.dataset import DatasetConfig

  config = DatasetConfig(
    num_objects=2, views_per_object=4, seed=5, hidden_fraction=1.0,
    view_split=(0.5, 0.25, 0.25),
    queries=queries.QueryConfig(num_uniform=4000, num_surface=0))
  path = str(tmp_path_factory.mktemp("data"))
  generation.write_dataset(path, config, workers=1, progress=False)
  return path

