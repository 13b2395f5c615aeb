"""The CPU default, trinary: cpu_binary.py with the three-class head.

  jaxsc data --output=data/mugs
  jaxsc train --config=experiments/configs/cpu_trinary.py \
      --workdir=runs/cpu_trinary --config.data.directory=data/mugs

Result: not yet trained.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
import cpu_binary  # noqa: E402


def get_config(arg=None):
  """cpu_binary.py, free / occupied / uncertain."""
  config = cpu_binary.get_config(arg)
  config.model.num_classes = 3
  return config
