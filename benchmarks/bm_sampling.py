"""MC-dropout and VAE sampling: 20 stochastic passes at 100k query points.

`dropout20_ms`, `vae20_ms`: steady-state wall time of one call of
`occupancy_functions(model).sample` (mean and variance of 20 passes) on one
cloud of 3000 points at 100,000 query points, for the official MC-dropout
net (40^3) and PSSNet (64^3). `dropout20_compile_s`, `vae20_compile_s`: the
first call, tracing and compilation included. Random weights: the speed
does not depend on them.
"""

import os
import sys

import jax
import numpy as np
from flax import nnx

sys.path.insert(0, os.path.dirname(__file__))

import common  # noqa: E402

from jaxsc.models import factory, occupancy  # noqa: E402
from jaxsc.types import PointCloud  # noqa: E402

NUM_SAMPLES = 20
NUM_QUERIES = 100_000
NUM_POINTS = 3000
ARCHS = {"dropout20": "mc_dropout", "vae20": "vae"}


def _inputs():
  """One cloud on a sphere and uniform queries in the cube, batch 1."""
  rng = np.random.default_rng(0)
  points = rng.normal(size=(1, NUM_POINTS, 3))
  points = 0.5 * points / np.linalg.norm(points, axis=-1, keepdims=True)
  cloud = PointCloud.from_points(points.astype(np.float32))
  queries = rng.uniform(-1.25, 1.25, (1, NUM_QUERIES, 3)).astype(np.float32)
  return cloud, queries


def _cases(name: str, arch: str, cloud, queries) -> list[dict]:
  model = factory.make_model({"arch": arch}, rngs=nnx.Rngs(0))
  fns, params = occupancy.occupancy_functions(model)
  keys = jax.random.split(jax.random.key(0), NUM_SAMPLES)

  def call():
    jax.block_until_ready(fns.sample(params, cloud, queries, keys))

  config = {"arch": arch, "samples": NUM_SAMPLES, "queries": NUM_QUERIES,
            "points": NUM_POINTS, "resolution": model.resolution}
  compile_s = common.time_first_call(call)
  seconds, _ = common.time_call(call, warmup=1, iters=3)
  return [common.record(f"{name}_ms", 1e3 * seconds, "ms", True, config),
          common.record(f"{name}_compile_s", compile_s, "s", True, config)]


def run() -> list[dict]:
  cloud, queries = _inputs()
  records = []
  for name, arch in ARCHS.items():
    records += _cases(name, arch, cloud, queries)
  return records


if __name__ == "__main__":
  common.main(run)
