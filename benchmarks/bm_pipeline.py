"""Training-pipeline throughput: batches of 16 x 3000 points x 2048 queries.

Reads the dataset named by $JAXSC_BENCH_DATASET, or writes a small one
(4 procedural mugs x 8 views, default queries) to a temporary directory
first. Records `pipeline_batches_per_s` with Algorithm 1's augmentation,
in this process (read threads only) and with two grain worker processes.
"""

import dataclasses
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(__file__))

import common  # noqa: E402

from jaxsc.data import dataset, generation, pipeline  # noqa: E402

_BATCHES = 8


def _dataset(directory: str) -> str:
  root = os.environ.get("JAXSC_BENCH_DATASET")
  if root:
    return root
  config = dataset.DatasetConfig(num_objects=4, views_per_object=8)
  generation.write_dataset(directory, config, workers=2, progress=False)
  return directory


def _rate(root: str, config: pipeline.PipelineConfig) -> float:
  iterator = iter(pipeline.training_dataset(root, config=config))
  try:
    next(iterator)  # warm-up: opens shards, starts workers
    seconds, _ = common.time_call(
      lambda: [next(iterator) for _ in range(_BATCHES)], warmup=0, iters=2)
  finally:
    if hasattr(iterator, "close"):
      iterator.close()
  return _BATCHES / seconds


def run() -> list[dict]:
  """Times batches per second without and with worker processes."""
  base = pipeline.PipelineConfig(batch_size=16, num_points=3000,
                                 num_queries=2048)
  with tempfile.TemporaryDirectory() as directory:
    root = _dataset(directory)
    out = []
    for workers in (0, 2):
      config = dataclasses.replace(base, workers=workers)
      info = {"batch_size": 16, "num_points": 3000, "num_queries": 2048,
              "augment": True, "workers": workers,
              "read_threads": config.read_threads,
              "dataset_views": dataset.Dataset(root).manifest["counts"][
                "views"]}
      out.append(common.record("pipeline_batches_per_s",
                               _rate(root, config), "batches/s", False,
                               info))
  return out


if __name__ == "__main__":
  common.main(run)
