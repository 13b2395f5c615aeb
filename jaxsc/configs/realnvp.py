"""The VAE's box flow: RealNVP (24-d, 8 couplings) on bounding boxes.

Train it before vae.py:

  jaxsc data --output=data/mugs
  jaxsc train --config=jaxsc/configs/realnvp.py \
      --workdir=runs/realnvp --config.data.directory=data/mugs

Maximum likelihood of the 8 corners of each view's box in the net frame,
each coordinate jittered by up to +-0.1 as the official training. The box is
that of the view's occupied query points (the official data carries the
complete surface's). The lowest validation NLL selects `model_best.npz`.
Deviations: batch 256 and lr 1e-4 instead of 1500 and 1e-5 (1000 epochs
with ReduceLROnPlateau), to train in hours; a constant rate.

`:size=cpu` is the flow of the committed `vae` model (docs/baselines.md):
the same widths, on the vessel recipe's novel-instance split, batch 64 and
lr 3e-4 on a cosine schedule over `:steps=N` (default 1500), since reading
256 views a step is what bounds a step on two CPU cores.
"""

from jaxsc.configs import default


def get_config(arg=None):
  """The flow: boxes only, so small input clouds."""
  args = default.parse_arg(arg, size="paper", steps=1500)
  config = default.get_config()
  config.model.arch = "realnvp"
  config.data.num_points = 256
  config.train.batch_size = 256
  config.train.learning_rate = 1e-4
  config.train.scale_lr = False
  config.train.num_steps = 20_000
  config.eval.every = 500
  config.eval.batch_size = 50
  if args.size == "cpu":
    config.data.protocol = "novel_instance"
    config.train.batch_size = 64
    config.train.learning_rate = 3e-4
    config.train.schedule = "cosine"
    config.train.warmup_steps = 100
    config.train.num_steps = args.steps
    config.train.checkpoint_every = 250
    config.eval.every = 250
  elif args.size != "paper":
    raise ValueError(f"size must be paper or cpu, got {args.size!r}")
  return config
