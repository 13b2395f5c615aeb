"""Which kernels a built model's layers run, chosen per backend.

The model code is one; what differs between backends is how two hot
operations are best computed:

- 3-wide convolutions: the Winograd transforms of `winograd.conv_same`
  beat XLA's CPU convolution 3-7x, while on a GPU XLA hands convolutions
  to cuDNN, which is the faster path there.
- the decoder's matrix products (a 5-block MLP of width 32 per query
  point, most of a completion's time): bfloat16 operands with float32
  accumulation double a GPU's tensor-core throughput; on a CPU they only
  add conversions.

`for_backend()` gives the choice for a backend, and `apply` sets it on a
model's layers (static attributes, so jitted functions built afterwards
trace the chosen path). `jaxsc.completion.load_model` applies
`for_backend()` for the default backend, which on CPU leaves every layer
as built; `jaxsc train` takes only its convolutions (training keeps
float32 products, whose gradients researchers compare). Both paths are
tested on CPU for numerics (tests/models/kernels_test.py).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import jax

if TYPE_CHECKING:
  from flax import nnx

CONVS = ("winograd", "lax")
MATMULS = ("float32", "bfloat16")


@dataclasses.dataclass(frozen=True)
class Kernels:
  """The kernels of a model's hot layers.

  Attributes:
    conv: 3-wide convolutions, "winograd" or "lax" (XLA's; cuDNN on GPU).
    decoder_matmul: the occupancy decoder's products, "float32" or
      "bfloat16" (bf16 operands, float32 accumulation and outputs).
  """

  conv: str = "winograd"
  decoder_matmul: str = "float32"

  def __post_init__(self):
    if self.conv not in CONVS:
      raise ValueError(f"Kernels.conv must be one of {CONVS}, got "
                       f"{self.conv!r}")
    if self.decoder_matmul not in MATMULS:
      raise ValueError(f"Kernels.decoder_matmul must be one of {MATMULS}, "
                       f"got {self.decoder_matmul!r}")


def for_backend(backend: str | None = None) -> Kernels:
  """The kernels for `backend` ("cpu", "gpu", "tpu"; None: JAX's default
  backend)."""
  backend = backend or jax.default_backend()
  if backend == "cpu":
    return Kernels()
  return Kernels(conv="lax", decoder_matmul="bfloat16")


def apply(model: nnx.Module, kernels: Kernels) -> nnx.Module:
  """Sets `kernels` on the layers of `model` in place; returns it.

  Every `layers.Conv` gets `kernels.conv`. The `Dense` layers under the
  model's `decoder` attribute (ConvONet's occupancy decoder) get
  `kernels.decoder_matmul`, except its first, `fc_p`, which embeds the
  query coordinates (bf16 would round them to 1/256 of the cube); the
  encoders' stay float32.
  """
  # Here, not at the top: a process that only calls stored programs picks
  # its kernels (`for_backend`) without importing flax.
  from flax import nnx

  from jaxsc.models import layers

  for _, node in nnx.iter_graph(model):
    if isinstance(node, layers.Conv):
      node.impl = kernels.conv
  decoder = getattr(model, "decoder", None)
  if decoder is not None:
    dtype = None if kernels.decoder_matmul == "float32" else "bfloat16"
    coordinates = getattr(decoder, "fc_p", None)
    for _, node in nnx.iter_graph(decoder):
      if isinstance(node, layers.Dense) and node is not coordinates:
        node.compute_dtype = dtype
  return model
