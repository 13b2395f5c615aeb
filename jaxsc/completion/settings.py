"""How a completion runs: resolved, validated settings and grid constants.

`Model.settings` builds a `Settings` from the caller's options and the
model's tuned thresholds; everything downstream (`prepare`, `grids`,
`model`) reads it and nothing else.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxsc.completion import preprocess

FRAMES = ("input", "world")
# Named threshold pairs a model may store (`jaxsc sweep --write_model`):
# "safe" covers hidden handles at the least uncertain volume, "iou" is the
# paper's pair of maximum IoU.
OPERATING_POINTS = ("safe", "iou")
# One chunk size for every grid call, so each field compiles once.
CHUNK_SIZE = 16384
BASE_RESOLUTION = 32
REFERENCE_RESOLUTION = 32
# Multiresolution also refines coarse cells whose occupancy logits come
# within this much of the level: a handle thinner than a 32^3 cell shows
# only as corners just below it. With 1 logit the committed trinary model's
# multiresolution grids equal its dense ones on test views, for 0.4 % more
# points (the uncertain fields are masked, flat outside: no margin).
OCCUPIED_MARGIN = 1.0
# Host-side refinement stays the default until bm_complete.py's
# complete_views_per_s_*_device records, run on an idle machine, show the
# device program at least as fast (a loaded 2-core CPU could not tell).
DEVICE_MULTIRES = False
# A quarter of each level's points: four times the widest refinement
# measured (multires_device's docstring).
MULTIRES_CAPACITY = 0.25
# The official uncertain-mesh filter drops components under 1000 faces at
# 128^3; face counts scale with the square of the resolution.
MIN_FACES_AT_128 = 1000


@dataclasses.dataclass(frozen=True)
class Settings:
  """How a call completes its views (resolved defaults, validated).

  Attributes:
    method: a name of `methods.METHODS`.
    threshold: tau.
    uncertain_threshold: tau_u.
    resolution: voxels per axis of the output grid.
    multires: refine near the surfaces only (else a dense grid).
    frame: "input" (the capture's camera frame) or "world" (its
      camera_to_world frame, else the gravity-aligned frame).
    cleanup: the `preprocess.Cleanup` steps; its crop box is in the
      output frame and units, its other lengths in metres.
    seed: seeds resampling, RANSAC and the stochastic passes.
    operating_point: where the thresholds came from: "safe", "iou" or
      "custom" (given explicitly).
    device_multires: refine both fields in one device program
      (`meshing.multires_device`) instead of level by level on the host;
      the same grids either way.
    multires_capacity: the device program's buffers, a fraction of each
      level's worst case (`multires_device.make_plan`); a batch that
      overflows them is refined on the host.
    carve: leave the space the camera saw as free out of the uncertain
      region (`completion.carving`); off by default: it changes nothing
      for the committed models (docs/carving_ablation.md).
  """

  method: str
  threshold: float
  uncertain_threshold: float
  resolution: int = 128
  multires: bool = True
  frame: str = "input"
  cleanup: preprocess.Cleanup = preprocess.Cleanup()
  seed: int = 0
  operating_point: str = "iou"
  device_multires: bool = DEVICE_MULTIRES
  multires_capacity: float = MULTIRES_CAPACITY
  carve: bool = False

  def min_uncertain_faces(self) -> int:
    """Components of a filtered uncertain mesh smaller than this drop."""
    return round(MIN_FACES_AT_128 * (self.resolution / 128) ** 2)


def base_resolution(resolution: int, multires: bool) -> int:
  """The first level of multiresolution evaluation; checks `resolution`."""
  if not isinstance(resolution, int | np.integer) or resolution < 8:
    raise ValueError(f"resolution must be an integer >= 8, got "
                     f"{resolution!r}")
  base = min(BASE_RESOLUTION, int(resolution))
  ratio = resolution // base
  if multires and (ratio * base != resolution or ratio & (ratio - 1)):
    raise ValueError(f"resolution {resolution} cannot be refined from "
                     f"{base}^3 by doubling (use 32, 64, 128, 256, ...), or "
                     f"evaluate densely (--nomultires)")
  return base
