"""The CPU default, binary: the ConvONet this 2-core machine trains best in
about 1.5 hours.

  jaxsc data --output=data/mugs
  jaxsc train --config=jaxsc/configs/cpu_binary.py \
      --workdir=runs/cpu_binary --config.data.directory=data/mugs

Why tri-plane, batch 16: measured train steps (3000 input points, 2048
queries, benchmarks/bm_train_step.py, machine shared, load ~5.5):

  grid32   b8 14.0 s  b16 29.3 s  b32 57.5 s   (~1.8 s per view)
  3plane   b8  4-12 s b16  6.4 s  b32 13.8 s   (~0.4 s per view)

The tri-plane model sees four times as many views per hour, which for a
budget of ~1.5 hours outweighs grid32's better accuracy at convergence;
batch 16 costs the same per view as 32 and updates twice as often. The
paper's AdamW rule (3.125e-6 per sample, 5e-5 here), 1500 steps (24k views,
about 3 epochs of the default 8k training views; 1.5 h at ~3.6 s per step,
longer on a busy machine), validation on 50 views every 250 steps.

Result: not yet trained.
"""

from jaxsc.configs import default


def get_config(arg=None):
  """The paper's recipe on the cheaper tri-plane model."""
  del arg
  config = default.get_config()
  config.model.arch = "conv_onet_3plane"
  config.train.batch_size = 16
  config.train.num_steps = 1500
  config.train.checkpoint_every = 250
  config.eval.every = 250
  config.eval.num_views = 50
  return config
