"""Training step time: the paper's grid32 ConvONet and the CPU default.

The CPU default is `cpu_fast.py`, the committed models' recipe (3 x 32^2
planes, batch 8); `cpu_binary.py` (3 x 64^2, batch 16) is timed beside it.

One jitted, donated AdamW step (forward, backward, update) at
`b x 3000` input points and `b x 2048` query points, on synthetic shapes.
PyTorch's ConvONet grid32 step at batch 32 takes 20.4 s on this project's
2-core CPU (3-plane: 4.2 s; shared/reference/pytorch_convonet_cpu_
performance.md). Compilation is timed apart from the steady state.

  python benchmarks/bm_train_step.py            # the recorded cases
  python benchmarks/bm_train_step.py --sweep    # grid32/3plane x b 8/16/32
  python benchmarks/bm_train_step.py --conv_ab  # grid32 b32: conv VJP vs
                                                # autodiff, one session
"""

from __future__ import annotations

import itertools
import os
import sys

import jax
from flax import nnx

sys.path.insert(0, os.path.dirname(__file__))
import common  # noqa: E402

from jaxsc.models import factory  # noqa: E402
from jaxsc.train import config as config_lib  # noqa: E402
from jaxsc.train import parallel, state, step, synthetic  # noqa: E402

_CONFIGS = config_lib.CONFIG_DIR
NUM_POINTS, NUM_QUERIES = 3000, 2048
SWEEP = tuple(itertools.product(("conv_onet_grid", "conv_onet_3plane"),
                                (8, 16, 32)))


def make_step(config):
  """A step closure over its own state and batch; each call runs a step.

  Returns:
    `(run_step, num_params)`; `run_step()` blocks until the step is done.
  """
  mesh = parallel.make_mesh(1)
  model = factory.make_model(config.model, rngs=nnx.Rngs(0))
  graphdef, params, model_state = state.split_model(model)
  tx = state.make_optimizer(config.train)
  holder = [parallel.replicate(
    state.create_train_state(params, model_state, tx), mesh)]
  train_step = step.make_train_step(graphdef, step.make_loss_fn(config), tx,
                                    mesh, config.train.microbatches)
  batch = parallel.shard_batch(synthetic.make_batch(synthetic.SyntheticConfig(
    seed=0, num_shapes=8, batch_size=config.train.batch_size,
    num_points=config.data.num_points, num_queries=config.data.num_queries,
    padding=config.model.padding, trinary=config.model.num_classes == 3),
    0), mesh)
  key = parallel.replicate(jax.random.key(0), mesh)

  def run_step():
    holder[0], metrics = train_step(holder[0], batch, key)
    jax.block_until_ready(metrics)

  return run_step, state.num_params(params)


def _paper_config(arch: str, batch_size: int):
  # Parts of 8 views keep the grid32 step within this machine's 24 GB (the
  # whole batch of 32 at once needs more); the update is the same.
  microbatches = max(1, batch_size // 8) if arch == "conv_onet_grid" else 1
  overrides = {"model.arch": arch, "train.batch_size": batch_size,
               "train.microbatches": microbatches,
               "data.source": "synthetic", "data.num_points": NUM_POINTS,
               "data.num_queries": NUM_QUERIES}
  return config_lib.load_config(os.path.join(_CONFIGS, "binary_grid32.py"),
                                overrides)


def _config(name: str):
  return config_lib.load_config(os.path.join(_CONFIGS, name),
                                {"data.source": "synthetic"})


def _time_case(name: str, config, iters: int) -> list[dict]:
  run_step, num_params = make_step(config)
  compile_s = common.time_first_call(run_step)
  step_s, _ = common.time_call(run_step, warmup=1, iters=iters)
  info = {"arch": config.model.arch, "batch": config.train.batch_size,
          "microbatches": config.train.microbatches,
          "points": config.data.num_points,
          "queries": config.data.num_queries, "params": num_params}
  print(f"{name}: compile {compile_s:.1f} s, step {step_s:.3f} s", flush=True,
        file=sys.stderr)
  return [common.record(f"{name}_s", step_s, "s", True, info),
          common.record(f"{name}_compile_s", compile_s, "s", True, info),
          common.record(f"{name}_steps_per_s", 1.0 / step_s, "steps/s",
                        False, info)]


def run(sweep: bool = False) -> list[dict]:
  """The grid32 step at batch 32 and the CPU default's steps/s (plus the
  grid32/3plane x batch sweep if `sweep`)."""
  records = _time_case("train_step_grid32_b32",
                       _paper_config("conv_onet_grid", 32), iters=3)
  # The CPU default is the committed models' recipe; cpu_binary.py (3 x 64^2
  # planes, batch 16) is the larger tri-plane model beside it.
  records += _time_case("train_step_3plane64_b16", _config("cpu_binary.py"),
                        iters=3)
  out = _time_case("train_step_default", _config("cpu_fast.py"), iters=5)
  records += [r for r in out if not r["name"].endswith("steps_per_s")]
  per_s = next(r for r in out if r["name"].endswith("steps_per_s"))
  records.append({**per_s, "name": "train_steps_per_s_default"})
  if sweep:
    for arch, batch in SWEEP:
      if (arch, batch) == ("conv_onet_grid", 32):
        continue
      short = "grid32" if arch == "conv_onet_grid" else "3plane"
      records += _time_case(f"train_step_{short}_b{batch}",
                            _paper_config(arch, batch), iters=3)
  return records


def conv_ab() -> list[dict]:
  """The grid32 b32 step with the Winograd convolutions' own backward pass
  and with autodiff of their forward, in one process."""
  from jaxsc.models import winograd

  own = (winograd.CONV_F4, winograd.CONV_F2)
  records = _time_case("train_step_grid32_b32_conv_vjp",
                       _paper_config("conv_onet_grid", 32), iters=2)
  winograd.CONV_F4 = lambda x, k: winograd.winograd_forward(x, k, winograd.F4)
  winograd.CONV_F2 = lambda x, k: winograd.winograd_forward(x, k, winograd.F2)
  try:
    records += _time_case("train_step_grid32_b32_conv_autodiff",
                          _paper_config("conv_onet_grid", 32), iters=2)
  finally:
    winograd.CONV_F4, winograd.CONV_F2 = own
  return records


if __name__ == "__main__":
  if "--conv_ab" in sys.argv:
    sys.argv.remove("--conv_ab")
    common.main(conv_ab)
  elif "--sweep" in sys.argv:
    sys.argv.remove("--sweep")
    common.main(lambda: run(sweep=True))
  else:
    common.main(run)
