"""Tests of the pickle-free params file."""

import json

import jax
import numpy as np
import pytest
from flax import nnx

from jaxsc.models import factory, params_io

CONFIG = {"arch": "conv_onet_grid", "num_classes": 3, "grid_resolution": 4,
          "decoder": "original",
          "sizes": {"hidden_dim": 4, "feature_dim": 4, "num_blocks": 2,
                    "unet_channels": (4, 8), "unet_groups": 2}}


def tiny_state():
  abstract = nnx.eval_shape(lambda: factory.make_model(CONFIG,
                                                       rngs=nnx.Rngs(0)))
  graphdef, state = nnx.split(abstract)
  rng = np.random.default_rng(0)
  state = jax.tree.map(
    lambda x: rng.standard_normal(x.shape).astype(x.dtype), state)
  return state


def test_round_trip_restores_every_array_and_the_config(tmp_path):
  state = tiny_state()
  path = tmp_path / "model.npz"
  params_io.save_params(path, CONFIG, state)
  model, config = params_io.load_model(path)
  assert config["arch"] == "conv_onet_grid"
  assert config["sizes"]["unet_channels"] == [4, 8]
  assert model.num_classes == 3
  saved = nnx.to_flat_state(state)
  loaded = dict(nnx.to_flat_state(nnx.state(model)))
  assert len(saved) == len(loaded)
  for key, value in saved:
    np.testing.assert_array_equal(loaded[key][...], value[...])


def test_file_holds_no_pickled_objects(tmp_path):
  path = tmp_path / "model.npz"
  params_io.save_params(path, CONFIG, tiny_state())
  with np.load(path, allow_pickle=False) as data:
    assert all(data[name].dtype != object for name in data.files)


def test_corrupt_missing_and_mismatched_files_are_refused(tmp_path):
  corrupt = tmp_path / "corrupt.npz"
  corrupt.write_bytes(b"PK\x03\x04 definitely not a zip archive")
  with pytest.raises(ValueError, match="corrupt.npz"):
    params_io.load_model(corrupt)
  with pytest.raises(ValueError, match="absent.npz"):
    params_io.load_model(tmp_path / "absent.npz")
  # Arrays of another architecture under this config.
  path = tmp_path / "other.npz"
  params_io.save_params(path, CONFIG, tiny_state())
  with np.load(path) as data:
    arrays = {name: data[name] for name in data.files}
  arrays["__jaxsc_config__"] = np.array(json.dumps(
    {**CONFIG, "decoder": "mugs"}))
  np.savez(path, **arrays)
  with pytest.raises(ValueError, match="other.npz.*unexpected"):
    params_io.load_model(path)
  arrays["__jaxsc_config__"] = np.array(json.dumps(CONFIG))
  arrays["decoder/fc_out/bias"] = np.zeros(4, np.float32)
  np.savez(path, **arrays)
  with pytest.raises(ValueError, match="other.npz: decoder/fc_out/bias"):
    params_io.load_model(path)
  plain = tmp_path / "plain.npz"
  np.savez(plain, x=np.zeros(3))
  with pytest.raises(ValueError, match="plain.npz: not a jaxsc"):
    params_io.load_model(plain)


@pytest.mark.parametrize("name", ["cpu_vessels", "trinary_grid32", "dropout",
                                  "vae", "realnvp"])
def test_abstract_model_is_the_built_models_graph_and_shapes(name):
  from jaxsc.train import config as config_lib

  model_config = config_lib._load_module(
    f"{config_lib.CONFIG_DIR}/{name}.py").get_config().model
  built = nnx.eval_shape(lambda: factory.make_model(model_config,
                                                    rngs=nnx.Rngs(0)))
  abstract = factory.abstract_model(model_config)
  assert nnx.graphdef(abstract) == nnx.graphdef(built)

  def shapes(module):
    return jax.tree.map(lambda x: (x.shape, x.dtype),
                        nnx.to_pure_dict(nnx.state(module)))

  assert shapes(abstract) == shapes(built)
  assert jax.tree.leaves(shapes(abstract))
