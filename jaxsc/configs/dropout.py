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

Result: not yet trained.
"""

from jaxsc.configs import default


def get_config(arg=None):
  """The shared defaults with the dropout net, its rate and queries."""
  del arg
  config = default.get_config()
  config.model.arch = "mc_dropout"
  config.data.num_queries = 4096
  config.train.learning_rate = 1e-3
  return config
