"""CPU recipes for the vessel family: the architecture ablation's candidates.

  jaxsc data --output=data/vessels --family=vessels
  jaxsc train --config=cpu_vessels:candidate=planes64 \
      --workdir=runs/planes64 --config.data.directory=data/vessels

Candidates, all trinary, batch 8, AdamW 3e-4 (docs/ablation.md compares
them at equal wall time on the 2-core CPU, single-threaded each):

  planes32  3 x 32^2 planes, a 3-level 2-D U-Net of 16 start channels: the
            committed models' architecture (cpu_fast); a cell is ~4 % of
            the net cube's side, wider than a handle's section.
  planes64  3 x 64^2 planes, a 4-level U-Net of 16 start channels: cells
            of ~2 %, two or three across a handle's section.
  grid32    a 32^3 feature grid with a 3-D U-Net of (16, 32, 64) channels.

`schedule=cosine` decays the rate to 2 % over `num_steps` after 200 warm-up
steps.
"""

import ml_collections

from jaxsc.configs import default

CANDIDATES = ("planes32", "planes64", "grid32")


def get_config(arg=None):
  """A candidate (`:candidate=planes64`, `:schedule=cosine`, `:steps=N`)."""
  args = default.parse_arg(arg, candidate="planes64", schedule="constant",
                           steps=20000)
  if args.candidate not in CANDIDATES:
    raise ValueError(f"candidate must be one of {CANDIDATES}, got "
                     f"{args.candidate!r}")
  config = default.get_config()
  config.model.num_classes = 3
  if args.candidate == "grid32":
    config.model.arch = "conv_onet_grid"
    config.model.grid_resolution = 32
    config.model.sizes = ml_collections.ConfigDict(
      {"unet_channels": (16, 32, 64), "unet_groups": 8})
  else:
    config.model.arch = "conv_onet_3plane"
    config.model.plane_resolution = 32 if args.candidate == "planes32" else 64
    config.model.sizes = ml_collections.ConfigDict(
      {"unet_start": 16,
       "unet_depth": 3 if args.candidate == "planes32" else 4})
  config.train.learning_rate = 3e-4
  apply_recipe(config, args.schedule, args.steps)
  return config


def apply_baseline_size(config: ml_collections.ConfigDict, size: str,
                        cpu_sizes: dict, steps: int) -> None:
  """A voxel baseline's `:size=`: "paper" leaves `config` as it is; "cpu"
  sets the CPU widths `cpu_sizes`, AdamW 5e-4, query voxel targets and the
  vessel recipe over `steps` (dropout.py, vae.py).

  Raises:
    ValueError: for another size.
  """
  if size == "cpu":
    config.model.sizes = ml_collections.ConfigDict(cpu_sizes)
    config.train.learning_rate = 5e-4
    config.train.voxel_targets = "queries"
    apply_recipe(config, "cosine", steps)
  elif size != "paper":
    raise ValueError(f"size must be paper or cpu, got {size!r}")


def apply_recipe(config: ml_collections.ConfigDict, schedule: str,
                 steps: int) -> None:
  """The default models' data and loop settings, set on `config` in place.

  Novel-instance protocol, batch 8 without rate scaling, `schedule`
  ("constant" or "cosine" with 200 warm-up steps) over `steps`, checkpoints
  and validations (48 views) every 250 steps. The baselines (dropout.py,
  vae.py `:size=cpu`) share it, so that all four methods see the same data.
  """
  config.data.protocol = "novel_instance"
  config.train.batch_size = 8
  config.train.scale_lr = False
  config.train.schedule = schedule
  config.train.warmup_steps = 200 if schedule == "cosine" else 0
  config.train.num_steps = steps
  config.train.checkpoint_every = 250
  config.train.log_every = 25
  config.eval.every = 250
  config.eval.num_views = 48
