"""How well a voxel grid can represent the dataset's shapes at all.

  python experiments/voxel_ceiling.py --dataset=data/vessels --views=30

For evenly spread validation views, every query point takes the majority
occupancy of the stored query points in its voxel (the grid of a voxel
baseline, net cube [-1.25, 1.25]^3), and the occupied IoU of that against
the truth is printed per resolution. It is an optimistic ceiling (the
same points vote and are scored) for the MC-dropout net (40^3) and the
VAE (64^3; 32^3 CPU-sized) whatever their training.
"""

from __future__ import annotations

import argparse

import numpy as np

from jaxsc.data import pipeline
from jaxsc.geometry import voxels


def ceiling_iou(queries: np.ndarray, occupied: np.ndarray, resolution: int,
                padding: float) -> float:
  """Occupied IoU of the voxel-majority occupancy at the query points.

  Args:
    queries: `(q, 3)` net-frame points.
    occupied: `(q,)` bool true occupancy.
    resolution: voxels per axis.
    padding: the net cube's padding.
  """
  index, _ = voxels.voxel_indices(queries, resolution, padding)
  index = np.asarray(index)
  flat = (index[:, 0] * resolution + index[:, 1]) * resolution + index[:, 2]
  votes = np.bincount(flat, occupied, resolution ** 3)
  counts = np.bincount(flat, None, resolution ** 3)
  predicted = (votes / np.maximum(counts, 1))[flat] > 0.5
  union = (predicted | occupied).sum()
  return float((predicted & occupied).sum() / union) if union else 1.0


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--dataset", required=True)
  parser.add_argument("--views", type=int, default=30)
  parser.add_argument("--resolutions", default="32,40,64,128")
  args = parser.parse_args()
  padding = 1.5
  ds = pipeline.evaluation_dataset(
    args.dataset, "novel_instance", "val",
    pipeline.PipelineConfig(padding=padding, augment=None))
  picks = np.unique(np.linspace(0, len(ds) - 1, args.views).round())
  elements = [ds[int(i)] for i in picks]
  for r in map(int, args.resolutions.split(",")):
    ious = [ceiling_iou(np.asarray(e["queries"]), np.asarray(e["occupancy"]),
                        r, padding) for e in elements]
    print(f"{r:4d}^3: occupied IoU ceiling {100 * np.mean(ious):.1f} % "
          f"({len(ious)} views)")


if __name__ == "__main__":
  main()
