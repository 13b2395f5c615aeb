"""Benchmarks of the U-Net's 3x3x3 convolution, the encoder's hot path.

  python benchmarks/bm_conv.py [--json FILE]

Times one 32-channel conv on a 32^3 volume (UNet3D's first level) and its
gradient wrt input and kernel, for the three ways jaxsc can compute it:
Winograd F(4, 3) (what `winograd.conv_same` picks there), Winograd F(2, 3)
and XLA's own `lax.conv_general_dilated`. The ratios in one run are what
justify `conv_same`'s choice on this machine.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxsc.models import winograd  # noqa: E402

SIZE, CHANNELS = 32, 32


def _lax_conv(x, kernel):
  return jax.lax.conv_general_dilated(
    x, kernel, (1, 1, 1), "SAME",
    dimension_numbers=("NDHWC", "DHWIO", "NDHWC"))


METHODS = {
  "f4": winograd.CONV_F4,
  "f2": winograd.CONV_F2,
  # The same forward, differentiated by autodiff instead of its own VJP.
  "f4_autodiff": lambda x, k: winograd.winograd_forward(x, k, winograd.F4),
  "lax": _lax_conv,
}


def run() -> list[dict]:
  """Forward and gradient ms per method, with the first call apart."""
  rng = np.random.default_rng(0)
  x = jnp.asarray(rng.standard_normal(
    (1, SIZE, SIZE, SIZE, CHANNELS)).astype(np.float32))
  kernel = jnp.asarray(0.1 * rng.standard_normal(
    (3, 3, 3, CHANNELS, CHANNELS)).astype(np.float32))
  config = {"size": SIZE, "in": CHANNELS, "out": CHANNELS, "batch": 1}
  records = []
  for name, conv in METHODS.items():
    forward = jax.jit(conv)
    grad = jax.jit(jax.grad(lambda x, k, conv=conv: jnp.sum(conv(x, k) ** 2),
                            argnums=(0, 1)))
    for kind, fn in (("", forward), ("_grad", grad)):
      call = lambda fn=fn: jax.block_until_ready(fn(x, kernel))
      first = common.time_first_call(call)
      median, _ = common.time_call(call, warmup=1, iters=10, min_time=1.0)
      records.append(common.record(f"conv3d_{name}{kind}_ms", 1e3 * median,
                                   "ms", True, {**config, "method": name}))
      records.append(common.record(f"conv3d_{name}{kind}_compile_s", first,
                                   "s", True, {**config, "method": name}))
  return records


if __name__ == "__main__":
  common.main(run)
