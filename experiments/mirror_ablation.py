"""What averaging a view with its mirror image buys (test-time augmentation).

  python experiments/mirror_ablation.py --data=data/vessels --max_views=240 \\
      --output=docs/mirror_ablation.md

The net frame keeps the camera's azimuth (x is the horizontal optical
axis, `geometry.frames`), so rotations about the up axis are not
symmetries of the data, but the mirror y -> -y is: the camera lies in
the x-z plane and the shape family is mirror-symmetric. A model that has
learnt the family should predict the mirrored field of the mirrored view;
averaging the two predictions is the one test-time augmentation the frame
allows, at twice the network's cost.

For each committed model at its `iou` pair, over the validation views:
the prediction of the view itself, of its mirror image (read back at the
mirrored queries), and of their average (trinary: the mean of the two
softmax probabilities; the gradient rule: the mean logit and the mean
gradient norm, the per-view reference kept from the view itself). Occupied
IoU, precision and recall, uncertain IoU, and the handle recall of
visible- and hidden-handle views. Writes a markdown table and a JSON
beside it. An experiment: `jaxsc complete` does not average.
"""

from __future__ import annotations

import argparse

import numpy as np
import point_ablation

from jaxsc import completion
from jaxsc.completion import methods
from jaxsc.evaluation import views
from jaxsc.types import PointCloud

MODELS = (("trinary", "trinary"), ("binary", "gradient"))
MIRROR = np.array([1.0, -1.0, 1.0], np.float32)
PASSES = ("view", "mirror", "average")


def _softmax(logits: np.ndarray) -> np.ndarray:
  shifted = np.exp(logits - logits.max(-1, keepdims=True))
  return shifted / shifted.sum(-1, keepdims=True)


def _average(method: str, first, second):
  """The rule inputs of the two passes' mean prediction."""
  if method == "trinary":
    first, second = (np.asarray(x, np.float64) for x in (first, second))
    # log of the mean probabilities: logits of the averaged softmax.
    return np.log(0.5 * (_softmax(first) + _softmax(second)))
  return tuple(0.5 * (np.asarray(a) + np.asarray(b))
               for a, b in zip(first, second, strict=True))


def _outputs(model, settings, cloud: PointCloud, queries: np.ndarray):
  encoded = model.encode_views(cloud, settings)
  return encoded, views.query_outputs(model, encoded.fields, encoded.state,
                                      queries)


def _view_rows(model, method: str, args) -> list[dict]:
  """Per view and pass: the point metrics of its regions."""
  settings = model.settings(method=method, operating_point="iou")
  config = views.pipeline_config(model, seed=0)
  rule = methods.get(method)
  rows = []
  for batch in views.view_batches(args.data, "instance", args.split, config,
                                  max_views=args.max_views, batch_size=4):
    encoded, first = _outputs(model, settings, batch.cloud, batch.queries)
    mirrored = PointCloud(points=batch.cloud.points * MIRROR,
                          mask=batch.cloud.mask)
    _, second = _outputs(model, settings, mirrored, batch.queries * MIRROR)
    passes = dict(zip(PASSES, (first, second,
                               _average(method, first, second)),
                      strict=True))
    for name, outputs in passes.items():
      regions = rule.regions(outputs, settings.threshold,
                             settings.uncertain_threshold, encoded.reference)
      for i, element in enumerate(batch.elements):
        count = int(batch.counts[i])
        occupied = np.asarray(regions.occupied)[i, :count]
        uncertain = np.asarray(regions.uncertain)[i, :count]
        rows.append({"pass": name, **point_ablation.view_values(
          element, occupied, uncertain)})
  return rows


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--data", required=True)
  parser.add_argument("--split", default="val")
  parser.add_argument("--max_views", type=int, default=240)
  parser.add_argument("--output", default="docs/mirror_ablation.md")
  args = parser.parse_args()
  table = []
  for name, method in MODELS:
    model = completion.load_model(name)
    rows = _view_rows(model, method, args)
    for pass_name in PASSES:
      chosen = [r for r in rows if r["pass"] == pass_name]
      table.append({"model": f"{name} ({method})", "pass": pass_name,
                    **point_ablation.summary(chosen),
                    "uncertain_iou": point_ablation.mean(chosen,
                                                         "uncertain/iou")})
      print(table[-1], flush=True)
  lines = [f"Validation split ({args.split}), {table[0]['views']} views, "
           "novel-instance protocol, each model at its `iou` pair "
           f"(`python experiments/mirror_ablation.py --data={args.data} "
           f"--max_views={args.max_views}`). Percent.", "",
           "| model | prediction | occupied IoU | precision | recall "
           "| uncertain IoU | visible-handle recall | hidden-handle recall |",
           "|---|---|---|---|---|---|---|---|"]
  for e in table:
    lines.append(
      f"| {e['model']} | {e['pass']} | {100 * e['occupied_iou']:.1f} "
      f"| {100 * e['occupied_precision']:.1f} | "
      f"{100 * e['occupied_recall']:.1f} | "
      f"{100 * e['uncertain_iou']:.1f} | "
      f"{100 * e['visible_handle_recall']:.1f} | "
      f"{100 * e['hidden_handle_recall']:.1f} |")
  point_ablation.write_tables(args.output, lines, table)


if __name__ == "__main__":
  main()
