"""What carving the seen-free space out of the uncertain region buys.

  python experiments/carving_ablation.py --data=data/vessels \
      --max_views=120 --output=docs/carving_ablation.md

For each committed model (trinary: trinary method; binary: gradient rule)
one pass of the network over validation views (`sweeps.collect_outputs`),
then the same threshold sweeps and safe point with and without
`completion.carving` (the carved queries are left out of the uncertain
region, nothing else changes): the best uncertain IoU and its pair, and the
safe pair's hidden-handle recall and uncertain volume (relative to the
handle's). Writes a markdown table and a JSON beside it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib

import numpy as np

from jaxsc import completion
from jaxsc.evaluation import sweeps

MODELS = (("trinary", "trinary"), ("binary", "gradient"))


def _rows(outputs: sweeps.PointOutputs, label: str) -> dict:
  sweep = sweeps.sweep_outputs(outputs)
  safe = sweeps.safe_point(outputs, (sweep.best_tau,))
  carved = (0.0 if outputs.carved is None
            else float(outputs.carved.sum() / outputs.counts.sum()))
  return {"model": label, "carve": outputs.carved is not None,
          "views": int(len(outputs.labels)),
          "carved_query_fraction": carved,
          "iou_tau": sweep.best_tau, "iou_tau_u": sweep.best_tau_u,
          "uncertain_iou": float(sweeps.best_uncertain_iou(sweep)),
          "safe": None if safe is None else dataclasses.asdict(safe)}


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--data", required=True)
  parser.add_argument("--split", default="val")
  parser.add_argument("--max_views", type=int, default=120)
  parser.add_argument("--output", default="docs/carving_ablation.md")
  args = parser.parse_args()
  rows = []
  for name, method in MODELS:
    model = completion.load_model(name)
    outputs = sweeps.collect_outputs(model, args.data, protocol="instance",
                                     split=args.split, method=method,
                                     max_views=args.max_views, carve=True)
    label = f"{name} ({method})"
    rows.append(_rows(dataclasses.replace(outputs, carved=None), label))
    rows.append(_rows(outputs, label))
    print(rows[-2], rows[-1], flush=True)
  lines = [f"Validation split, {rows[0]['views']} views "
           f"(`python experiments/carving_ablation.py --data=... "
           f"--max_views={args.max_views}`), percent:", "",
           "| model | carving | best uncertain IoU (tau, tau_u) | safe pair "
           "| hidden-handle recall (safe) | uncertain volume / handle (safe) "
           "| queries carved |", "|---|---|---|---|---|---|---|"]
  for row in rows:
    safe = row["safe"]
    safe_cells = (["-", "-", "-"] if safe is None else [
      f"({safe['threshold']:g}, {safe['uncertain_threshold']:g})",
      f"{100 * safe['handle_recall']:.1f}", f"{safe['volume_ratio']:.1f}x"])
    lines.append(
      f"| {row['model']} | {'yes' if row['carve'] else 'no'} | "
      f"{100 * row['uncertain_iou']:.2f} ({row['iou_tau']:g}, "
      f"{row['iou_tau_u']:g}) | " + " | ".join(safe_cells)
      + f" | {100 * row['carved_query_fraction']:.1f} |")
  out = pathlib.Path(args.output)
  out.write_text("\n".join(lines) + "\n")
  out.with_suffix(".json").write_text(json.dumps(rows, indent=1,
                                                 default=float))
  print("\n".join(lines))


if __name__ == "__main__":
  np.seterr(all="ignore")
  main()
