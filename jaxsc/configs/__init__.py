"""Training configs (ml_collections), by name: `jaxsc train --config=NAME`.

  default         every key a run reads: the paper's binary grid32 ConvONet
  binary_grid32   the paper's binary model (grid 32^3, batch 32, lr 1e-4)
  trinary_grid32  the paper's trinary model
  dropout         the MC-dropout voxel baseline
  vae, realnvp    the PSSNet VAE baseline and its bounding-box flow
  cpu_binary      a tri-plane ConvONet sized for a 2-core CPU
  cpu_trinary     the same with the three-class head
  cpu_fast        the recipe of the committed default models
  cpu_vessels     the vessel family's ablation candidates (planes32,
                  planes64, grid32)
  tiny            a minute on a CPU, on analytic shapes (tests)

A config module's `get_config(arg=None)` returns the ConfigDict; configs
build on each other through `from jaxsc.configs import default`, so they
load the same from a source tree and from an installed wheel.
`jaxsc.train.config` (with `jaxsc.cli`) is their only reader.
"""
