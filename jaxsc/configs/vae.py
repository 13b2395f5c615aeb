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

Result: not yet trained.
"""

from jaxsc.configs import default


def get_config(arg=None):
  """The shared defaults with PSSNet and its optimizer settings."""
  del arg
  config = default.get_config()
  config.model.arch = "vae"
  config.data.num_queries = 4096
  config.train.batch_size = 16
  config.train.learning_rate = 1e-3
  config.train.scale_lr = False
  return config
