"""The recipe of the committed default models: a small tri-plane ConvONet.

  jaxsc data --output=data/mugs
  jaxsc train --config=jaxsc/configs/cpu_fast.py \
      --workdir=runs/cpu_trinary --config.data.directory=data/mugs \
      --config.model.num_classes=3 --config.data.protocol=novel_instance
  jaxsc sweep --model=runs/cpu_trinary/model_best.npz --dataset=data/mugs \
      --protocol=instance --split=val --max_views=100 --write_model

(and the same without `num_classes` for the binary model). Run
single-threaded (XLA_FLAGS="--xla_cpu_multi_thread_eigen=false
intra_op_parallelism_threads=1") so that the binary and trinary runs share
the two cores: about 1.4 steps/s each. lr 3e-4 without batch scaling,
because a run of a few thousand steps cannot afford the paper's 2.5e-5 at
batch 8.

Result (2026-12-17, both runs at once on the 2-core CPU, 8,000 steps in
95 min each; best validation F1 at the last step, so longer runs should
help): novel-instance val (48 views, tau = 0.5) occupied IoU 63.3 %
trinary, 62.2 % binary; novel-instance test at the swept thresholds in
README.md ("Training").
"""

import ml_collections

from jaxsc.configs import cpu_binary


def get_config(arg=None):
  """cpu_binary.py shrunk to 3 x 32^2 planes and a 16-channel U-Net."""
  config = cpu_binary.get_config(arg)
  config.model.plane_resolution = 32
  config.model.sizes = ml_collections.ConfigDict(
    {"unet_start": 16, "unet_depth": 3})
  config.train.batch_size = 8
  config.train.scale_lr = False
  config.train.learning_rate = 3e-4
  config.train.num_steps = 8000
  config.eval.every = 250
  config.eval.num_views = 48
  config.train.checkpoint_every = 100
  config.train.log_every = 25
  return config
