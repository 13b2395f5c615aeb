"""What filling the seen surface's shell into the occupied region buys.

  python experiments/fill_ablation.py --data=data/vessels --max_views=120 \\
      --output=docs/fill_ablation.md

The mesh loses about half of a handle in plain sight (visible-handle
recall ~49 %, issue 13) and thin walls score worst: the camera saw those
surfaces, the network did not keep them. This asks whether marking as
occupied every query just behind a measured point
(`geometry.visibility.seen_solid`: up to a thickness behind the nearest
range of its direction bin, from a noise margin in front of it) helps.
For each committed model at its `iou` pair, one network pass over the
validation views, then the occupied region with and without the shell at
each thickness (net units: the input's largest extent is 1): occupied
IoU, precision and recall, and the handle recall of visible- and
hidden-handle views (mesh or uncertain region). Writes a markdown table
and a JSON beside it. An experiment: nothing in `jaxsc complete` fills.
"""

from __future__ import annotations

import argparse

import numpy as np
import point_ablation

from jaxsc import completion
from jaxsc.completion import methods
from jaxsc.evaluation import views
from jaxsc.geometry import visibility

MODELS = (("trinary", "trinary"), ("binary", "gradient"))
THICKNESSES = (0.0, 0.01, 0.02, 0.04, 0.08)
MARGIN = 0.01  # net units: about Algorithm 1's noise


def _view_rows(model, method, args) -> list[dict]:
  """Per view and thickness: the point metrics of the filled region."""
  settings = model.settings(method=method, operating_point="iou")
  config = views.pipeline_config(model, seed=0)
  rows = []
  for batch in views.view_batches(args.data, "instance", args.split, config,
                                  max_views=args.max_views, batch_size=4):
    encoded = model.encode_views(batch.cloud, settings)
    outputs = views.query_outputs(model, encoded.fields, encoded.state,
                                  batch.queries)
    regions = methods.get(method).regions(
      outputs, settings.threshold, settings.uncertain_threshold,
      encoded.reference)
    for i, element in enumerate(batch.elements):
      count = int(batch.counts[i])
      queries = batch.queries[i, :count]
      image = views.camera_view(element)
      occupied = regions.occupied[i, :count]
      uncertain = regions.uncertain[i, :count]
      for thickness in THICKNESSES:
        shell = (visibility.seen_solid(image, queries, thickness,
                                       args.margin)
                 if thickness > 0 else np.zeros(count, bool))
        filled = occupied | shell
        rows.append({"thickness": thickness, **point_ablation.view_values(
          element, filled, uncertain & ~filled)})
  return rows


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--data", required=True)
  parser.add_argument("--split", default="val")
  parser.add_argument("--max_views", type=int, default=120)
  parser.add_argument("--output", default="docs/fill_ablation.md")
  parser.add_argument("--margin", type=float, default=MARGIN,
                      help="net units in front of the nearest range the "
                           "shell starts (negative: behind it)")
  args = parser.parse_args()
  table = []
  for name, method in MODELS:
    model = completion.load_model(name)
    rows = _view_rows(model, method, args)
    for thickness in THICKNESSES:
      entry = point_ablation.summary(
        [r for r in rows if r["thickness"] == thickness])
      table.append({"model": f"{name} ({method})", "thickness": thickness,
                    **entry})
      print(table[-1], flush=True)
  lines = [f"Validation split ({args.split}), {table[0]['views']} views, "
           f"novel-instance protocol, each model at its `iou` pair; the "
           f"shell's margin {args.margin} net units "
           f"(`python experiments/fill_ablation.py --data={args.data} "
           f"--max_views={args.max_views} --margin={args.margin}`). "
           "Percent.", "",
           "| model | shell thickness (net units) | occupied IoU | precision "
           "| recall | visible-handle recall | hidden-handle recall |",
           "|---|---|---|---|---|---|---|"]
  for e in table:
    lines.append(
      f"| {e['model']} | {e['thickness']:g} | {100 * e['occupied_iou']:.1f} "
      f"| {100 * e['occupied_precision']:.1f} | "
      f"{100 * e['occupied_recall']:.1f} | "
      f"{100 * e['visible_handle_recall']:.1f} | "
      f"{100 * e['hidden_handle_recall']:.1f} |")
  point_ablation.write_tables(args.output, lines, table)


if __name__ == "__main__":
  main()
