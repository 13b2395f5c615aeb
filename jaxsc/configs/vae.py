"""The VAE voxel baseline (PSSNet, Saund & Berenson 2020, 64^3 voxels).

Needs the box flow of realnvp.py:

  jaxsc train --config=jaxsc/configs/realnvp.py \
      --workdir=runs/realnvp --config.data.directory=data/mugs
  jaxsc train --config=jaxsc/configs/vae.py --workdir=runs/vae \
      --config.data.directory=data/mugs \
      --config.train.flow_params=runs/realnvp/model_best.npz

Loss: BCE summed over voxels + KL of the feature latents + NLL of the true
box latent (the frozen flow's inverse of the view's box) under the box
posterior, averaged over the batch. Voxel targets take the occupancy of the
nearest of 4096 query points. AdamW lr 1e-3, batch 16, no lr scaling, as
the official config; its ReduceLROnPlateau is replaced by a constant rate.

`:size=cpu` is the 2-core CPU variant the committed `vae` model was trained
with (docs/baselines.md): the same layers on 32^3 voxels at a quarter of the
widths, encoder (16, 32, 64, 128) and generator (64, 32, 16, 8) channels,
789,433 parameters instead of 22,465,073, on the vessel recipe of the
default models (batch 8, novel instance), AdamW 5e-4 on a cosine schedule
over `:steps=N` (default 10,000), and `voxel_targets = "queries"`.
"""

from jaxsc.configs import cpu_vessels, default

# The widths of the CPU-sized variant (`:size=cpu`).
CPU_SIZES = {"resolution": 32, "channels": (16, 32, 64, 128),
             "generator_channels": (64, 32, 16, 8)}


def get_config(arg=None):
  """PSSNet, paper-sized (default) or `:size=cpu,steps=N`."""
  args = default.parse_arg(arg, size="paper", steps=10_000)
  config = default.get_config()
  config.model.arch = "vae"
  config.data.num_queries = 4096
  config.train.batch_size = 16
  config.train.learning_rate = 1e-3
  config.train.scale_lr = False
  cpu_vessels.apply_baseline_size(config, args.size, CPU_SIZES, args.steps)
  return config
