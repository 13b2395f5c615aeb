"""The paper's trinary ConvONet (free / occupied / uncertain), grid 32^3.

  jaxsc data --output=data/mugs
  jaxsc train --config=jaxsc/configs/trinary_grid32.py \
      --workdir=runs/trinary_grid32 --config.data.directory=data/mugs

Unweighted per-point 3-way cross-entropy, batch 32, AdamW lr 1e-4; the
best validation F1 of the occupied class (tau = 0.5) selects the
checkpoint, and the uncertain class is scored with p_uncertain >= 0.5.
Tune both thresholds on the validation split afterwards (`jaxsc sweep`).

Result: trained for 800 steps at batch 8 only (55 minutes on the 2-core
CPU), docs/paper_results.md: a quarter below the committed tri-plane
models' occupied IoU; the weights are in experiments/models/.
"""

from jaxsc.configs import default


def get_config(arg=None):
  """The binary defaults with the three-class head."""
  del arg
  config = default.get_config()
  config.model.num_classes = 3
  return config
