"""The MC-dropout voxel baseline (Lundell et al. 2019, 40^3 voxels).

  jaxsc data --output=data/mugs
  jaxsc train --config=jaxsc/configs/dropout.py \
      --workdir=runs/dropout --config.data.directory=data/mugs

Voxel BCE with every dropout on (rate 0.2) and BatchNorm in training mode;
each voxel's target is the occupancy of its nearest query point, so the
run draws 4096 queries per view (the official code voxelises all 100k
loaded points). AdamW lr 1e-3 at batch 32: the official config's 1e-3 is
scaled by the batch as well (0.032), which the method brief judges
unintended. Validation uses the deterministic pass; test-time sampling is
`jaxsc evaluate`'s.

`:size=cpu` is the 2-core CPU variant the committed `dropout` model was
trained with (docs/baselines.md): the same layers at a quarter of the
widths, channels (16, 32, 64) and a 512-wide bottleneck, 2,266,497
parameters instead of 35,534,289, on the vessel recipe of the default
models (batch 8, novel instance), AdamW 5e-4 on a cosine schedule over
`:steps=N` (default 10,000), and `voxel_targets = "queries"`.
"""

from jaxsc.configs import cpu_vessels, default

# The widths of the CPU-sized variant (`:size=cpu`).
CPU_SIZES = {"channels": (16, 32, 64), "latent": 512}


def get_config(arg=None):
  """The dropout net, paper-sized (default) or `:size=cpu,steps=N`."""
  args = default.parse_arg(arg, size="paper", steps=10_000)
  config = default.get_config()
  config.model.arch = "mc_dropout"
  config.data.num_queries = 4096
  config.train.learning_rate = 1e-3
  cpu_vessels.apply_baseline_size(config, args.size, CPU_SIZES, args.steps)
  return config
