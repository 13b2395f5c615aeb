"""The paper's binary ConvONet: grid 32^3, batch 32, AdamW lr 1e-4.

  jaxsc data --output=data/mugs
  jaxsc train --config=jaxsc/configs/binary_grid32.py \
      --workdir=runs/binary_grid32 --config.data.directory=data/mugs

Labels are the true occupancy (the hidden handle counts as occupied), the
checkpoint of the best validation F1 (occupied, tau = 0.5) is kept, as the
official code does. On this 2-core CPU a step takes tens of seconds
(benchmarks/bm_train_step.py); train it on a GPU, or use cpu_binary.py.

Result: trained for 800 steps at batch 8 only (55 minutes on the 2-core
CPU), docs/paper_results.md: a quarter below the committed tri-plane
models' occupied IoU; the weights are in experiments/models/.
"""

from jaxsc.configs import default


def get_config(arg=None):
  """The shared defaults are this model (see default.py)."""
  del arg
  return default.get_config()
