"""jaxsc against the PyTorch ConvONet grid32, in turns within one process.

  python benchmarks/bm_vs_torch.py [--json FILE] [--notrain]
  JAXSC_BENCH_QUICK=1 python benchmarks/bm_vs_torch.py   # smoke test

This machine switches between fast and slow spells within minutes. Ratios
of two benchmarks run one after the other can swing by a quarter (encode
read 1.08x and 1.30x in two runs of the same code). Here every jaxsc call
and its PyTorch counterpart alternate (`common.time_interleaved`), so a
slow spell hits both, and the ratios are recorded themselves.

PyTorch is timed at its best. Its decoder queries are cut into chunks of
4096, 16,384 and 100,000 points (ConvONet's generator uses 100k), each
chunk size timed as its own candidate in the same turns. Every ratio is
against the fastest of them, and the per-chunk records show how flat
PyTorch is across sizes. jaxsc runs its defaults: point chunks of 4096,
`Lattice` slabs for the dense grid.

Both models are the paper's binary grid32 ConvONet (1,063,265
parameters), with random weights, float32, on the inputs of
`bm_torch_reference` (one cloud of 3000 points uniform in [-0.5, 0.5]^3;
100k queries uniform in [-1.25, 1.25]^3):

* `encode_vs_torch`: PointNet + 3-D U-Net on the cloud (PyTorch time /
  jaxsc time, so > 1 means jaxsc is faster; the same for every ratio).
* `decode_vs_torch`, `grad_vs_torch`: logits at the 100k points; logits
  and d(sum of logits)/d(points).
* `dense128_vs_torch`: encode, then p(occupied) at the 128^3 voxel
  centres; no marching cubes.
* `train_step_vs_torch`: one AdamW step at batch 32 x 3000 points and
  2048 queries (jaxsc: 4 microbatches of 8, as `bm_train_step`); skipped
  with `--notrain`.

Records also hold each side's median (`*_jaxsc_*`, `*_torch_*`). Needs
torch (`pip install torch==2.13.0`); without it, no records.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

import bm_torch_reference as ref  # noqa: E402
import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from flax import nnx  # noqa: E402

from jaxsc.meshing import grid  # noqa: E402
from jaxsc.models import factory, occupancy  # noqa: E402
from jaxsc.types import PointCloud  # noqa: E402

TORCH_CHUNKS = (4096, 16_384, 100_000)
WHOLE = "whole"  # an unchunked PyTorch call


def _sizes(quick: bool) -> dict:
  if quick:
    return dict(queries=8192, grid=32, iters=2, dense_iters=1, batch=2,
                train_iters=1, chunks=(4096, 8192))
  return dict(queries=100_000, grid=128, iters=10, dense_iters=3, batch=32,
              train_iters=2, chunks=TORCH_CHUNKS)


def _torch_chunked(fn, points, chunk: int):
  """`fn` on `points (1, M, 3)` in chunks of `chunk`, outputs joined."""
  import torch

  parts = [fn(points[:, start:start + chunk])
           for start in range(0, points.shape[1], chunk)]
  if isinstance(parts[0], tuple):
    return tuple(torch.cat(p, dim=1) for p in zip(*parts, strict=True))
  return torch.cat(parts, dim=1)


def _ratio_records(op: str, jaxsc_s: float, torch_s: dict[int, float],
                   work: float, unit: str, config: dict) -> list[dict]:
  """Per-side records and `<op>_vs_torch` against PyTorch's best chunk."""
  best = min(torch_s, key=torch_s.get)
  records = [common.record(f"{op}_jaxsc_s", jaxsc_s, "s", True, config)]
  for chunk, seconds in torch_s.items():
    name = f"{op}_torch_s" if chunk == WHOLE else f"{op}_torch_c{chunk}_s"
    records.append(common.record(name, seconds, "s", True,
                                 {**config, "torch_chunk": chunk}))
  if unit:
    per_s = unit.replace("/", "_per_")
    records.append(common.record(f"{op}_jaxsc_{per_s}", work / jaxsc_s,
                                 unit, False, config))
    records.append(common.record(f"{op}_torch_best_{per_s}",
                                 work / torch_s[best], unit, False,
                                 {**config, "torch_chunk": best}))
  records.append(common.record(
    f"{op}_vs_torch", torch_s[best] / jaxsc_s, "x", False,
    {**config, "torch_chunk": best, "of": "PyTorch s / jaxsc s"}))
  return records


def _interleave(jaxsc_fn, torch_fns: dict[int, object], iters: int):
  """Times jaxsc and each PyTorch chunk size in turns; medians."""
  fns = {"jaxsc": jaxsc_fn, **{f"torch_{c}": f for c, f in torch_fns.items()}}
  medians = common.time_interleaved(fns, warmup=1, iters=iters)
  return medians["jaxsc"], {c: medians[f"torch_{c}"] for c in torch_fns}


def time_inference(sizes: dict, config: dict) -> list[dict]:
  """Encode, decode, gradient and dense-grid ratios."""
  import torch

  rng = np.random.default_rng(0)
  cloud_np = rng.uniform(-0.5, 0.5, (1, ref.NUM_POINTS, 3)).astype(np.float32)
  queries_np = rng.uniform(-1.25, 1.25, (1, sizes["queries"], 3)).astype(
    np.float32)
  model = factory.make_model({"arch": "conv_onet_grid"}, rngs=nnx.Rngs(0))
  fns, params = occupancy.occupancy_functions(model)
  cloud = PointCloud.from_points(jnp.asarray(cloud_np))
  queries = jnp.asarray(queries_np)
  field = jax.block_until_ready(fns.encode(params, cloud))
  tmodel = ref.make_model()
  tcloud, tqueries = torch.from_numpy(cloud_np), torch.from_numpy(queries_np)
  records = []
  block = jax.block_until_ready
  with torch.no_grad():
    vol = tmodel.encoder(tcloud)
    jaxsc_s, torch_s = _interleave(
      lambda: block(fns.encode(params, cloud)),
      {WHOLE: lambda: tmodel.encoder(tcloud)}, sizes["iters"])
    records += _ratio_records("encode", jaxsc_s, torch_s, 0, "",
                              {**config, "points": ref.NUM_POINTS})
    jaxsc_s, torch_s = _interleave(
      lambda: block(fns.logits(params, field, queries)),
      {c: lambda c=c: _torch_chunked(lambda q: tmodel.decoder(q, vol),
                                     tqueries, c)
       for c in sizes["chunks"]}, sizes["iters"])
  records += _ratio_records("decode", jaxsc_s, torch_s, sizes["queries"],
                            "points/s",
                            {**config, "points_per_call": sizes["queries"]})

  def torch_grad(q):
    q = q.clone().requires_grad_()
    logits = tmodel.decoder(q, vol)
    return logits, torch.autograd.grad(logits.sum(), q)[0]

  jaxsc_s, torch_s = _interleave(
    lambda: block(fns.logits_and_grad(params, field, queries)),
    {c: lambda c=c: _torch_chunked(torch_grad, tqueries, c)
     for c in sizes["chunks"]}, sizes["iters"])
  records += _ratio_records("grad", jaxsc_s, torch_s, sizes["queries"],
                            "points/s",
                            {**config, "points_per_call": sizes["queries"],
                             "of": "logit"})
  records += _time_dense(sizes, config, fns, params, cloud, tmodel, tcloud)
  return records


def _time_dense(sizes, config, fns, params, cloud, tmodel, tcloud):
  """Encode + p(occupied) on the dense grid, jaxsc and PyTorch in turns."""
  import torch

  r = sizes["grid"]
  probabilities = jax.jit(
    lambda field, lattice: jax.nn.sigmoid(fns.logits(params, field, lattice)))

  def jaxsc_dense():
    field = fns.encode(params, cloud)
    return grid.evaluate_grid(lambda lat: probabilities(field, lat),
                              resolution=r, padding=ref.PADDING,
                              chunk_size=6 * r * r, batch_size=1,
                              lattice=True)

  with torch.no_grad():
    jaxsc_s, torch_s = _interleave(
      jaxsc_dense,
      {c: lambda c=c: ref.dense_probabilities(tmodel, tcloud, r, c)
       for c in sizes["chunks"]}, sizes["dense_iters"])
  return _ratio_records(f"dense{r}", jaxsc_s, torch_s, 0, "",
                        {**config, "resolution": r,
                         "stages": "encode, probabilities; no meshes"})


def time_train_step(sizes: dict, config: dict) -> list[dict]:
  """jaxsc's and PyTorch's grid32 AdamW step, in turns."""
  import bm_train_step
  import torch
  from torch.nn import functional as F

  batch = sizes["batch"]
  run_step, _ = bm_train_step.make_step(
    bm_train_step._paper_config("conv_onet_grid", batch))  # noqa: SLF001
  compile_s = common.time_first_call(run_step)
  tmodel = ref.make_model(train=True)
  optimizer = torch.optim.AdamW(tmodel.parameters(), lr=1e-4)
  rng = np.random.default_rng(1)
  tcloud = ref.uniform(rng, -0.5, 0.5, (batch, ref.NUM_POINTS, 3))
  tqueries = ref.uniform(rng, -1.25, 1.25, (batch, ref.TRAIN_QUERIES, 3))
  labels = torch.from_numpy(
    rng.integers(0, 2, (batch, ref.TRAIN_QUERIES)).astype(np.float32))

  def torch_step():
    optimizer.zero_grad(set_to_none=True)
    loss = F.binary_cross_entropy_with_logits(tmodel(tcloud, tqueries),
                                              labels)
    loss.backward()
    optimizer.step()
    return loss.item()

  jaxsc_s, torch_s = _interleave(run_step, {WHOLE: torch_step},
                                 sizes["train_iters"])
  info = {**config, "batch": batch, "points": ref.NUM_POINTS,
          "queries": ref.TRAIN_QUERIES, "jaxsc_compile_s": compile_s}
  return _ratio_records("train_step", jaxsc_s, torch_s, 0, "", info)


def run(train: bool = True) -> list[dict]:
  """The ratio records (module docstring); [] without torch."""
  if ref.torch is None:
    print("bm_vs_torch: torch is not installed; pip install torch==2.13.0",
          file=sys.stderr)
    return []
  import torch

  quick = os.environ.get(ref.QUICK_ENV, "") not in ("", "0")
  sizes = _sizes(quick)
  # Both frameworks on the machine's cores: XLA's pool takes them all.
  torch.set_num_threads(1 if quick else os.cpu_count() or 1)
  torch.manual_seed(0)
  config = {"arch": "conv_onet_grid", "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(), "quick": quick}
  records = time_inference(sizes, config)
  if train:
    records += time_train_step(sizes, config)
  return records


if __name__ == "__main__":
  parser = argparse.ArgumentParser(add_help=False)
  parser.add_argument("--notrain", action="store_true")
  known, rest = parser.parse_known_args()
  sys.argv = [sys.argv[0], *rest]
  common.main(lambda: run(train=not known.notrain))
