"""The one place where a model config becomes a model.

A model config is an `ml_collections.ConfigDict` or any mapping with keys:

  arch: "conv_onet_grid" | "conv_onet_3plane" | "mc_dropout" (the
    MC-dropout voxel net) | "vae" (PSSNet) | "realnvp" (the VAE's box flow,
    pretrained on its own; no occupancy model).
  num_classes: 1 (binary occupancy) or 3 (free, occupied, uncertain); the
    voxel baselines are binary only.
  padding: the net cube is `[-(1+padding)/2, (1+padding)/2]^3`; 1.5 default.
  grid_resolution: r of the `r^3` feature grid (conv_onet_grid; 32).
  plane_resolution: r of the three `r^2` planes (conv_onet_3plane; 64).
  decoder: "mugs" (the paper's, no per-block feature projection) or
    "original" (ConvONet's LocalDecoder with one projection per block).
  sizes: optional mapping overriding layer sizes, see `_CONV_ONET_SIZES`,
    `_DROPOUT_NET_SIZES`, `_VAE_SIZES` and `_FLOW_SIZES`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
from flax import nnx

from jaxsc.models import conv_onet, decoder, dropout_net, encoder, vae

ARCHS = ("conv_onet_grid", "conv_onet_3plane", "mc_dropout", "vae",
         "realnvp")
DECODERS = ("mugs", "original")

# Defaults are the paper's mugs model (grid) and ConvONet's 3plane model.
_CONV_ONET_SIZES = {
  "hidden_dim": 32,         # PointNet and decoder width
  "feature_dim": 32,        # channels of the feature grid or planes
  "num_blocks": 5,          # ResNet blocks in the PointNet and the decoder
  "unet_channels": (32, 64, 128),  # UNet3D feature maps per level (grid)
  "unet_groups": 8,         # GroupNorm groups of the UNet3D (grid)
  "unet_depth": 4,          # levels of the 2-D UNet (3plane)
  "unet_start": 32,         # channels of its first level (3plane)
}
# The official baselines (method brief section 6).
_DROPOUT_NET_SIZES = {
  "resolution": 40,              # input and output voxels per axis
  "channels": (64, 128, 256),    # encoder channels
  "latent": 2000,                # fully connected bottleneck
  "drop_rate": 0.2,
}
_VAE_SIZES = {
  "resolution": 64,
  "channels": (64, 128, 256, 512),            # encoder
  "generator_channels": (256, 128, 64, 32),   # generator upsampling
  "latent": 200,
  "box_latent": 24,              # trailing latent dims for the box
}
_FLOW_SIZES = {"dim": 24, "hidden": 512, "num_blocks": 8, "norm_every": 3}


def _get(config: Any, name: str, default: Any) -> Any:
  """`config[name]` for a ConfigDict or a Mapping, else `default`."""
  return config[name] if name in config else default


def _sizes(config: Any,
           defaults: Mapping[str, Any] = _CONV_ONET_SIZES) -> dict[str, Any]:
  """Layer sizes: the defaults overridden by `config.sizes`."""
  given = dict(_get(config, "sizes", None) or {})
  unknown = sorted(set(given) - set(defaults))
  if unknown:
    raise ValueError(f"config.sizes has unknown keys {unknown}; allowed: "
                     f"{sorted(defaults)}")
  return {**defaults, **given}


def _conv_onet(config: Any, arch: str, *, rngs: nnx.Rngs) -> nnx.Module:
  """A ConvONet of either feature layout from a model config."""
  sizes = _sizes(config)
  padding = float(_get(config, "padding", 1.5))
  kind = _get(config, "decoder", "mugs")
  if kind not in DECODERS:
    raise ValueError(f"config.decoder must be one of {DECODERS}, got "
                     f"{kind!r}")
  if arch == "conv_onet_grid":
    enc = encoder.GridEncoder(
      resolution=int(_get(config, "grid_resolution", 32)),
      padding=padding, hidden_dim=sizes["hidden_dim"],
      feature_dim=sizes["feature_dim"], num_blocks=sizes["num_blocks"],
      unet_channels=tuple(sizes["unet_channels"]),
      unet_groups=sizes["unet_groups"], rngs=rngs)
  else:
    enc = encoder.PlaneEncoder(
      resolution=int(_get(config, "plane_resolution", 64)),
      padding=padding, hidden_dim=sizes["hidden_dim"],
      feature_dim=sizes["feature_dim"], num_blocks=sizes["num_blocks"],
      unet_depth=sizes["unet_depth"], unet_start=sizes["unet_start"],
      rngs=rngs)
  dec = decoder.LocalDecoder(
    feature_dim=sizes["feature_dim"], hidden_dim=sizes["hidden_dim"],
    num_blocks=sizes["num_blocks"],
    num_classes=int(_get(config, "num_classes", 1)), padding=padding,
    project_features=kind == "original", rngs=rngs)
  return conv_onet.ConvONet(enc, dec)


def _binary_padding(config: Any, arch: str) -> float:
  """The padding of a voxel baseline, which has no trinary head."""
  if int(_get(config, "num_classes", 1)) != 1:
    raise ValueError(f"config.num_classes must be 1 for arch {arch!r} (a "
                     f"binary voxel baseline), got {config['num_classes']}")
  return float(_get(config, "padding", 1.5))


def _dropout_net(config: Any, *, rngs: nnx.Rngs) -> nnx.Module:
  """The MC-dropout voxel net from a model config."""
  sizes = _sizes(config, _DROPOUT_NET_SIZES)
  return dropout_net.DropoutNet(
    resolution=int(sizes["resolution"]), channels=tuple(sizes["channels"]),
    latent=int(sizes["latent"]), drop_rate=float(sizes["drop_rate"]),
    padding=_binary_padding(config, "mc_dropout"), rngs=rngs)


def _vae(config: Any, *, rngs: nnx.Rngs) -> nnx.Module:
  """PSSNet from a model config."""
  sizes = _sizes(config, _VAE_SIZES)
  return vae.PSSNet(
    resolution=int(sizes["resolution"]), channels=tuple(sizes["channels"]),
    generator_channels=tuple(sizes["generator_channels"]),
    latent=int(sizes["latent"]), box_latent=int(sizes["box_latent"]),
    padding=_binary_padding(config, "vae"), rngs=rngs)


def make_model(config: Mapping[str, Any] | Any, *, rngs: nnx.Rngs
               ) -> nnx.Module:
  """Builds the model a config names.

  Args:
    config: a model config (module docstring), ConfigDict or mapping.
    rngs: initialisation keys; used only here, never stored.

  Returns:
    A module of the occupancy model protocol (`jaxsc.models.occupancy`);
    for "realnvp" the VAE's box flow (`vae.RealNVP`).
  """
  if "arch" not in config:
    raise ValueError("config.arch is missing; allowed: " + ", ".join(ARCHS))
  arch = config["arch"]
  if arch == "conv_onet_grid":
    return _conv_onet(config, arch, rngs=rngs)
  if arch == "conv_onet_3plane":
    return _conv_onet(config, arch, rngs=rngs)
  if arch == "mc_dropout":
    return _dropout_net(config, rngs=rngs)
  if arch == "vae":
    return _vae(config, rngs=rngs)
  if arch == "realnvp":
    return vae.RealNVP(**_sizes(config, _FLOW_SIZES), rngs=rngs)
  raise ValueError(f"config.arch must be one of {ARCHS}, got {arch!r}")


class _ShapeKeys:
  """Stands in for `nnx.Rngs` where only the model's shapes are wanted.

  The layers ask only `rngs.params()` for keys. An `nnx.Rngs` counts its
  keys in a Variable, and under a trace each count's update makes flax ask
  the traced counter for its sharding; jax's refusal then walks the
  equations behind it, most of a model's abstract build (0.65 s of a
  32-channel tri-plane model's, against 0.16 s with these keys).
  """

  def __init__(self, key: jax.Array):
    self._key, self._count = key, 0

  def params(self) -> jax.Array:
    self._count += 1
    return jax.random.fold_in(self._key, self._count)


def abstract_model(config: Mapping[str, Any] | Any) -> nnx.Module:
  """The model a config names, with shapes and dtypes in place of values.

  Args:
    config: a model config (module docstring).

  Returns:
    The module of `make_model`, its arrays `jax.ShapeDtypeStruct`s: the
    graph and shapes to load saved parameters into or restore a
    checkpoint onto.
  """
  return nnx.eval_shape(
    lambda key: make_model(config, rngs=_ShapeKeys(key)), jax.random.key(0))
