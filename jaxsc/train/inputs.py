"""Where a run's batches come from: the view dataset or analytic shapes.

`config.data.source` picks one, explicitly: "views" reads a dataset that
`jaxsc data` wrote (grain pipeline of `jaxsc.data.pipeline`), "synthetic"
draws spheres and boxes (`jaxsc.train.synthetic`) and needs no files.
Both give fixed-shape `Batch`es of numpy arrays and an iterator with
`get_state` / `set_state`, so a resumed run continues the stream exactly.

In a multi-host run every process reads only its own rows of each global
batch (`pipeline.ProcessRows`); the synthetic shapes, cheap to draw, are
drawn whole and sliced.
"""

from __future__ import annotations

import jax
import numpy as np

from jaxsc.train import config as config_lib
from jaxsc.train import synthetic
from jaxsc.types import Batch


def _synthetic_config(config, batch_size: int, num_queries: int
                      ) -> synthetic.SyntheticConfig:
  return synthetic.SyntheticConfig(
    seed=config.seed, num_shapes=config.data.synthetic_shapes,
    batch_size=batch_size, num_points=config.data.num_points,
    num_queries=num_queries, padding=config.model.padding,
    trinary=config.model.num_classes == 3)


def process_slice(batch: Batch) -> Batch:
  """This process's rows of a global host batch (all of it on one host)."""
  count, index = jax.process_count(), jax.process_index()
  size = batch.labels.shape[0] // count
  return jax.tree.map(lambda x: x[index * size:(index + 1) * size], batch)


class _ProcessSlices:
  """Wraps a global-batch iterator; yields this process's slices."""

  def __init__(self, iterator):
    self._iterator = iterator

  def __iter__(self):
    return self

  def __next__(self) -> Batch:
    return process_slice(next(self._iterator))

  def get_state(self) -> dict:
    return self._iterator.get_state()

  def set_state(self, state: dict) -> None:
    self._iterator.set_state(state)


class _ViewBatches:
  """The grain training iterator, yielding typed `Batch`es."""

  def __init__(self, iterator):
    self._iterator = iterator

  def __iter__(self):
    return self

  def __next__(self) -> Batch:
    from jaxsc.data import pipeline

    return pipeline.to_batch(next(self._iterator))

  def get_state(self) -> dict:
    return self._iterator.get_state()

  def set_state(self, state: dict) -> None:
    self._iterator.set_state(state)


def pipeline_config(config, batch_size: int):
  """The grain pipeline's settings for this run (`jaxsc.data.pipeline`)."""
  from jaxsc.data import augment, pipeline

  d = config.data
  return pipeline.PipelineConfig(
    batch_size=batch_size, num_points=d.num_points,
    num_queries=d.num_queries, padding=config.model.padding,
    query_kinds=config_lib.query_kinds(config),
    trinary=config.model.num_classes == 3,
    augment=augment.AugmentConfig() if d.augment else None,
    seed=config.seed, handle_fraction=d.handle_queries,
    stretch=d.stretch,
    read_threads=d.read_threads, workers=d.num_workers)


def train_iterator(config):
  """The endless training stream of `config.data`.

  Every process steps through the same global batches, reading only its
  own rows of them, so all processes share one iterator state (the one
  the checkpoint stores).

  Returns:
    An iterator of this process's `Batch`es, `(b / processes, ...)`, with
    `get_state() -> dict` (JSON-able) and `set_state(dict)`.
  """
  if config.data.source == "synthetic":
    source = synthetic.SyntheticIterator(_synthetic_config(
      config, config.train.batch_size, config.data.num_queries))
    return _ProcessSlices(source)
  from jaxsc.data import pipeline

  dataset = pipeline.training_dataset(
    config_lib.training_directories(config), config.data.protocol, "train",
    pipeline_config(config, config.train.batch_size),
    process=(jax.process_index(), jax.process_count()))
  return _ViewBatches(iter(dataset))


def pad_batch(batch: Batch, size: int) -> Batch:
  """Pads a batch to `size` views by repeating its last view; the padding
  views get label -1 (ignored by the validation counts)."""
  have = batch.labels.shape[0]
  if have == size:
    return batch

  def pad(x):
    return np.concatenate([x, np.repeat(x[-1:], size - have, axis=0)])

  padded = jax.tree.map(pad, batch)
  labels = padded.labels.copy()
  labels[have:] = -1
  return padded.replace(labels=labels)


def _view_eval_batches(config) -> list[Batch]:
  """The val split's views, or `eval.num_views` of them spread evenly over
  it (a split lists each object's views together)."""
  from jaxsc.data import pipeline

  views = pipeline.evaluation_dataset(
    config.data.directory, config.data.protocol, "val",
    pipeline_config(config, config.eval.batch_size),
    num_queries=config.eval.num_queries)
  count = len(views)
  if config.eval.num_views:
    picks = np.unique(np.round(np.linspace(
      0, count - 1, min(config.eval.num_views, count)))).astype(int)
  else:
    picks = np.arange(count)
  elements = [views[int(i)] for i in picks]
  size = config.eval.batch_size
  return [pipeline.to_batch({k: np.stack([e[k] for e in elements[i:i + size]])
                             for k in ("points", "mask", "queries",
                                       "labels")})
          for i in range(0, len(elements), size)]


def eval_batches(config) -> list[Batch]:
  """The validation views of `config.data`, in global batches of exactly
  `config.eval.batch_size` (the last one padded, see `pad_batch`)."""
  if config.data.source == "synthetic":
    views = config.eval.num_views or config.data.synthetic_shapes
    batches = synthetic.eval_batches(
      _synthetic_config(config, config.eval.batch_size,
                        config.eval.num_queries), views)
  else:
    batches = _view_eval_batches(config)
  return [pad_batch(b, config.eval.batch_size) for b in batches]
