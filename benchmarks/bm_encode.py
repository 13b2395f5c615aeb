"""Benchmarks of ConvONet encoding: grid32 and tri-plane 64^2.

  python benchmarks/bm_encode.py [--json FILE]

Records the steady-state time to encode one cloud of 3000 points with the
paper's grid32 model and with the 3plane model, the first (compiling) call
apart, and the forward + backward time of a 3plane training loss (binary
cross-entropy over 2048 queries per shape, a batch of 4), the cost that
bounds a CPU training step.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402
from flax import nnx  # noqa: E402

from jaxsc.models import factory, occupancy  # noqa: E402
from jaxsc.types import PointCloud  # noqa: E402

NUM_POINTS = 3000
NUM_QUERIES = 2048
TRAIN_BATCH = 4


def make_cloud(batch: int = 1, seed: int = 0) -> PointCloud:
  """A mug-sized random cloud in the net frame, `(batch, 3000, 3)`."""
  rng = np.random.default_rng(seed)
  points = rng.uniform(-0.5, 0.5, (batch, NUM_POINTS, 3)).astype(np.float32)
  return PointCloud.from_points(jnp.asarray(points))


def time_encode(arch: str) -> tuple[float, float]:
  """(first call s, steady median s) of encoding one cloud."""
  model = factory.make_model({"arch": arch}, rngs=nnx.Rngs(0))
  fns, params = occupancy.occupancy_functions(model)
  cloud = make_cloud()
  call = lambda: jax.block_until_ready(fns.encode(params, cloud))
  first = common.time_first_call(call)
  median, _ = common.time_call(call, warmup=1, iters=10, min_time=2.0)
  return first, median


def time_train_loss_grad(arch: str) -> float:
  """Median s of the BCE loss and its parameter gradient, batch of 4."""
  model = factory.make_model({"arch": arch}, rngs=nnx.Rngs(0))
  graphdef, params = nnx.split(model)
  cloud = make_cloud(TRAIN_BATCH)
  rng = np.random.default_rng(1)
  queries = jnp.asarray(rng.uniform(-1.25, 1.25, (TRAIN_BATCH, NUM_QUERIES,
                                                  3)).astype(np.float32))
  labels = jnp.asarray(rng.integers(0, 2, (TRAIN_BATCH, NUM_QUERIES)),
                       jnp.float32)

  def loss(params):
    m = nnx.merge(graphdef, params)
    logits = m.decode(m.encode(cloud), queries)
    return jnp.mean(optax.sigmoid_binary_cross_entropy(logits, labels))

  grad = jax.jit(jax.value_and_grad(loss))
  median, _ = common.time_call(lambda: jax.block_until_ready(grad(params)),
                               warmup=1, iters=3)
  return median


def run() -> list[dict]:
  """Encode and training-gradient records."""
  config = {"points": NUM_POINTS, "batch": 1}
  first, median = time_encode("conv_onet_grid")
  records = [
    common.record("encode_ms", 1e3 * median, "ms", True,
                  {**config, "arch": "conv_onet_grid", "resolution": 32}),
    common.record("encode_compile_s", first, "s", True,
                  {**config, "arch": "conv_onet_grid",
                   "note": "first call: trace, compile and one run"}),
  ]
  _, median = time_encode("conv_onet_3plane")
  records.append(common.record("encode_3plane_ms", 1e3 * median, "ms", True,
                               {**config, "arch": "conv_onet_3plane",
                                "resolution": 64}))
  seconds = time_train_loss_grad("conv_onet_3plane")
  records.append(common.record(
    "train_grad_3plane_ms_per_shape", 1e3 * seconds / TRAIN_BATCH, "ms", True,
    {"arch": "conv_onet_3plane", "batch": TRAIN_BATCH, "points": NUM_POINTS,
     "queries": NUM_QUERIES, "note": "BCE value_and_grad wrt params"}))
  return records


if __name__ == "__main__":
  common.main(run)
