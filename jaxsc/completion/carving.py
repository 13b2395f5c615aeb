"""The uncertain region minus the space the camera saw as free.

A hidden part cannot lie where the camera looked through empty space, and
the ground-truth uncertain labels leave that space out (`data.uncertain`);
a network's uncertain field, thresholded low for a safe operating point,
leaks into it all the same. Carving removes it from the prediction, from
the input alone: the net-frame cloud and the camera's centre, which is
the gravity-aligned frame's origin, `-center / scale` in the net frame
(`geometry.frames`). `geometry.visibility` says how a point is judged seen
free; nothing else of the region changes, and the occupied region is never
carved.

Completion (`Model`, `jaxsc complete --carve`) and threshold sweeps
(`sweeps.collect_outputs(carve=True)`) carve through `seen_free`. It is
off by default: on 60 validation views the committed trinary and binary
models put no uncertain query where the camera saw free space (5.4 % of
the queries), so carving changed no figure (docs/carving_ablation.md);
models whose region leaks there (other data, other methods) may differ.
"""

from __future__ import annotations

import numpy as np

from jaxsc.geometry import visibility
from jaxsc.meshing.grid import VoxelGrid

# Net units (the input's largest extent is 1): about two voxels of the
# 128^3 grid over the 2.5-wide cube, a few times Algorithm 1's noise.
MARGIN = 0.04


def camera_centre(center: np.ndarray, scale: float) -> np.ndarray:
  """`(3,)` the camera's centre in the net frame of `(center, scale)`."""
  return -np.asarray(center, np.float64) / float(scale)


def camera_view(points: np.ndarray, mask: np.ndarray, center: np.ndarray,
                scale: float) -> visibility.RangeImage:
  """What the camera measured, seen from its centre in the net frame.

  Args:
    points: `(n, 3)` the net-frame input cloud.
    mask: `(n,)` bool, its real points.
    center: `(3,)` the net frame's centre in the gravity-aligned frame.
    scale: its scale (metres per net unit).

  Returns:
    The `visibility.RangeImage` that `seen_free` and `carve_field` test
    against (build it once per view).
  """
  return visibility.range_image(np.asarray(points)[np.asarray(mask, bool)],
                                camera_centre(center, scale))


def seen_free(image: visibility.RangeImage, queries: np.ndarray,
              margin: float = MARGIN) -> np.ndarray:
  """`(m,)` bool: net-frame queries `(m, 3)` in front of what the camera
  measured (`image` from `camera_view`), by `margin` net units."""
  return visibility.seen_free(image, queries, margin)


def carve_field(uncertain: np.ndarray, level: float,
                image: visibility.RangeImage,
                padding: float) -> tuple[np.ndarray, int]:
  """An uncertain field whose region leaves out the seen-free voxels.

  Args:
    uncertain: `(r, r, r)` the method's masked uncertain field (region
      `>= level`) on the net-frame grid of `padding`.
    level: the region's level, `logit(tau_u)`.
    image: the view's `camera_view`.
    padding: the grid's cube side is `1 + padding`.

  Returns:
    The carved field (`level - 0.1` at carved voxels, as
    `rules.masked_field` sets outside a region) and the number of voxels
    carved.
  """
  region = np.argwhere(uncertain >= level)
  if len(region) == 0:
    return uncertain, 0
  grid = VoxelGrid(uncertain.shape[0], padding)
  free = seen_free(image, grid.index_to_points(region))
  if not free.any():
    return uncertain, 0
  out = np.array(uncertain, copy=True)
  out[tuple(region[free].T)] = level - 0.1
  return out, int(free.sum())
