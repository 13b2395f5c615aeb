"""The recipe of the committed default models: a small tri-plane ConvONet.

  jaxsc data --output=data/mugs
  jaxsc train --config=experiments/configs/cpu_fast.py \
      --workdir=runs/cpu_trinary --config.data.directory=data/mugs \
      --config.model.num_classes=3 --config.data.protocol=novel_instance

Run single-threaded (XLA_FLAGS="--xla_cpu_multi_thread_eigen=false
intra_op_parallelism_threads=1") so that the binary and trinary runs share
the two cores: 0.6-1.3 steps/s each. lr 3e-4 without batch scaling, because
a run of a few thousand steps cannot afford the paper's 2.5e-5 at batch 8.

Result (novel-instance val, 48 views, tau = 0.5): binary 1,500 steps in
28 min, occupied IoU 46.6 %; trinary 450 steps, occupied IoU 27.2 %,
uncertain IoU 0 % at tau_u = 0.5.
"""

import os
import sys

import ml_collections

sys.path.insert(0, os.path.dirname(__file__))
import cpu_binary  # noqa: E402


def get_config(arg=None):
  """cpu_binary.py shrunk to 3 x 32^2 planes and a 16-channel U-Net."""
  config = cpu_binary.get_config(arg)
  config.model.plane_resolution = 32
  config.model.sizes = ml_collections.ConfigDict(
    {"unet_start": 16, "unet_depth": 3})
  config.train.batch_size = 8
  config.train.scale_lr = False
  config.train.learning_rate = 3e-4
  config.train.num_steps = 2200
  config.eval.every = 250
  config.eval.num_views = 48
  config.train.checkpoint_every = 100
  config.train.log_every = 25
  return config
