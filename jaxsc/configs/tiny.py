"""A small ConvONet on analytic shapes that trains in about a minute on CPU.

For tests and smoke runs; needs no dataset (`data.source = "synthetic"`).

  jaxsc train --config=jaxsc/configs/tiny.py --workdir=/tmp/tiny
  jaxsc train --config=jaxsc/configs/tiny.py:trinary=true \
      --workdir=/tmp/tiny3

Result (binary, measured): validation IoU 0.92 / F1 0.96 of the occupied
class at step 300, in 80 s on this project's 2-core CPU while shared
(load ~6); tests/train/loop_test.py asserts IoU > 0.9.
"""

from jaxsc.configs import default


def get_config(arg=None):
  """Tiny grid ConvONet on 4 synthetic shapes; `:trinary=true` for 3 classes.
  """
  args = default.parse_arg(arg, trinary=False)
  config = default.get_config()
  config.model.num_classes = 3 if args.trinary else 1
  config.model.grid_resolution = 8
  config.model.sizes = dict(hidden_dim=16, feature_dim=16, num_blocks=3,
                            unet_channels=(16, 32), unet_groups=4)
  config.data.source = "synthetic"
  config.data.synthetic_shapes = 4
  config.data.num_points = 512
  config.data.num_queries = 1024
  config.train.batch_size = 8
  config.train.num_steps = 300
  config.train.learning_rate = 2e-3
  config.train.scale_lr = False
  config.train.log_every = 50
  config.train.checkpoint_every = 100
  config.eval.every = 100
  config.eval.num_views = 8
  config.eval.batch_size = 8
  config.eval.num_queries = 4096
  return config
