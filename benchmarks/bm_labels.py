"""Labelling speed: one view's 100k+ labelled query points and its region.

Records
- `labelled_view_s`: one hidden-handle view (the expensive kind: 72 pose
  renders, the region, the labels) once its object is set up;
- `label_object_setup_s`: per object, once: queries, occupancy oracle,
  occupancy of every query, pose orbits;
- `labelled_view_amortised_s`: setup plus the views of the default recipe
  (40 views per object, the default view mix), per view.
"""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

import common  # noqa: E402

from jaxsc.data import (  # noqa: E402
  dataset,
  generation,
  queries,
  uncertain,
  views,
)
from jaxsc.render import raycast  # noqa: E402
from jaxsc.shapes import mugs  # noqa: E402
from jaxsc.shapes.occupancy import OccupancyOracle  # noqa: E402

_SEED = 1
_VIEWS = 40


class _Object:
  """Everything a view's labels need from its object."""

  def __init__(self, shape, config: dataset.DatasetConfig):
    self.points, kinds = queries.sample_queries(
      shape.mesh, np.random.default_rng(0), config.queries)
    oracle = OccupancyOracle(shape.mesh)
    self.occupancy = oracle.contains(self.points)
    self.renderer = raycast.Renderer(shape.mesh)
    self.labeller = uncertain.RegionLabeller(
      shape, self.points, kinds == queries.QueryKind.UNIFORM, oracle,
      self.renderer, config.uncertain)


def _label(obj: _Object, shape, view_kwargs: dict) -> np.ndarray:
  view = views.synthesize_view_at(shape, renderer=obj.renderer,
                                  **view_kwargs)
  region = obj.labeller.region(view)
  return uncertain.labels_of(obj.occupancy, region.uncertain)


def run() -> list[dict]:
  """Times object setup, one hidden-handle view and the recipe's mix."""
  config = dataset.DatasetConfig()
  shape = mugs.make_mug(_SEED)
  info = {"mug_seed": _SEED, "queries": config.queries.num_queries,
          "poses": len(config.uncertain.angles),
          "pose_pixels": config.uncertain.pose_pixels}
  _Object(shape, config)  # warm-up: embree, caches
  setup_s, _ = common.time_call(lambda: _Object(shape, config), warmup=0,
                                iters=2)
  obj = _Object(shape, config)
  hidden = dict(handle_azimuth=np.pi, elevation=np.deg2rad(25.0),
                distance=0.6, size=0.1)
  labels = _label(obj, shape, hidden)
  assert (labels == uncertain.UNCERTAIN).any(), "expected a region"
  view_s, _ = common.time_call(lambda: _label(obj, shape, hidden), iters=5)
  rng = np.random.default_rng(0)

  def recipe_views():
    for _ in range(_VIEWS):
      view = generation.random_view(config, shape, rng, obj.renderer)
      obj.labeller.region(view)

  mix_s, _ = common.time_call(recipe_views, warmup=0, iters=1)
  return [
    common.record("labelled_view_s", view_s, "s", True, info),
    common.record("label_object_setup_s", setup_s, "s", True, info),
    common.record("labelled_view_amortised_s", (setup_s + mix_s) / _VIEWS,
                  "s", True, {**info, "views_per_object": _VIEWS}),
  ]


if __name__ == "__main__":
  common.main(run)
