"""The CPU default, trinary: cpu_binary.py with the three-class head.

  jaxsc data --output=data/mugs
  jaxsc train --config=jaxsc/configs/cpu_trinary.py \
      --workdir=runs/cpu_trinary --config.data.directory=data/mugs

Result: not yet trained.
"""

from jaxsc.configs import cpu_binary


def get_config(arg=None):
  """cpu_binary.py, free / occupied / uncertain."""
  config = cpu_binary.get_config(arg)
  config.model.num_classes = 3
  return config
