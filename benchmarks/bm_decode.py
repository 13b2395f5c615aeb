"""Benchmarks of ConvONet decoding and of the gradient wrt query points.

  python benchmarks/bm_decode.py [--json FILE]

Records, for the paper's grid32 model and 100k random query points per
call (the chunk size of ConvONet's generator), the steady-state decoder
throughput, the exact gradient of the logits wrt the points (one backward
pass for the set), and each first (compiling) call. The default
`occupancy_functions` decode 4096 points at a time; the unchunked figures
are recorded for comparison.

The `lattice` records query a `Lattice` of 6 x 128 x 128 voxel centres of
the 128^3 grid instead (98,304 points, the slabs of a dense grid
evaluation), where features are sampled once per axis; the matching
`grid_points` records decode the same points given as points, so the two
read as a ratio (timed in turns). Gradients on a lattice are forward-mode
(`transforms.value_and_grad_norm`), on points one backward pass.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from flax import nnx  # noqa: E402

from jaxsc.meshing import grid  # noqa: E402
from jaxsc.models import factory, occupancy  # noqa: E402
from jaxsc.types import Lattice, PointCloud  # noqa: E402
from jaxsc.uncertainty import transforms  # noqa: E402

NUM_QUERIES = 100_000


def make_inputs(fns, params, seed: int = 0):
  """A grid32 field of a random cloud and `(1, 100k, 3)` query points."""
  rng = np.random.default_rng(seed)
  cloud = PointCloud.from_points(jnp.asarray(
    rng.uniform(-0.5, 0.5, (1, 3000, 3)).astype(np.float32)))
  points = jnp.asarray(rng.uniform(-1.25, 1.25, (1, NUM_QUERIES, 3))
                       .astype(np.float32))
  return jax.block_until_ready(fns.encode(params, cloud)), points


def measure(fn, *args) -> tuple[float, float]:
  """(first call s, steady median s) of `fn(*args)`, blocking."""
  call = lambda: jax.block_until_ready(fn(*args))
  first = common.time_first_call(call)
  median, _ = common.time_call(call, warmup=1, iters=10, min_time=2.0)
  return first, median


def run() -> list[dict]:
  """Decode and gradient throughput records."""
  model = factory.make_model({"arch": "conv_onet_grid"}, rngs=nnx.Rngs(0))
  records = []
  for chunk_size, suffix in ((4096, ""), (None, "_unchunked")):
    fns, params = occupancy.occupancy_functions(model, chunk_size=chunk_size)
    field, points = make_inputs(fns, params)
    config = {"arch": "conv_onet_grid", "points_per_call": NUM_QUERIES,
              "chunk_size": chunk_size}
    first, median = measure(fns.logits, params, field, points)
    records.append(common.record(f"decode_points_per_s{suffix}",
                                 NUM_QUERIES / median, "points/s", False,
                                 config))
    if not suffix:
      records.append(common.record("decode_compile_s", first, "s", True,
                                   config))
    first, median = measure(fns.logits_and_grad, params, field, points)
    records.append(common.record(f"grad_points_per_s{suffix}",
                                 NUM_QUERIES / median, "points/s", False,
                                 {**config, "of": "logit"}))
    if not suffix:
      records.append(common.record("grad_compile_s", first, "s", True,
                                   config))
  return records + run_lattice(model)


def run_lattice(model) -> list[dict]:
  """Decode and gradient-norm throughput on a lattice slab and its points."""
  fns, params = occupancy.occupancy_functions(model)
  field, _ = make_inputs(fns, params)
  axis = jnp.asarray(grid.VoxelGrid(128, 1.5).axis())
  lattice = Lattice(x=axis[61:67], y=axis, z=axis)
  points = lattice.points(xnp=jnp, batch=1)
  norm = jax.jit(transforms.value_and_grad_norm(fns.logits))
  config = {"arch": "conv_onet_grid", "points_per_call": lattice.num_points,
            "lattice": "6 x 128 x 128 voxel centres", "chunk_size": 4096}
  decode = lambda q: jax.block_until_ready(fns.logits(params, field, q))
  grad = lambda q: jax.block_until_ready(norm(params, field, q))
  records = []
  for kind, fn, extra in (("decode", decode, {}),
                          ("grad_norm", grad, {"of": "logit"})):
    medians = common.time_interleaved(
      {"lattice": lambda fn=fn: fn(lattice),
       "grid_points": lambda fn=fn: fn(points)},
      iters=10)
    for name, median in medians.items():
      records.append(common.record(f"{kind}_{name}_per_s",
                                   lattice.num_points / median, "points/s",
                                   False, {**config, **extra}))
  return records


if __name__ == "__main__":
  common.main(run)
