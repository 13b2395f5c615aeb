"""What the point-metric ablations (fill, mirror) share: a view's metrics,
their means over views, and the table files.

Each ablation scores a variant's occupied and uncertain regions at a view's
query points (`view_values`), means them per variant (`summary`) and writes
a markdown table with a JSON beside it (`write_tables`).
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from jaxsc import atomic
from jaxsc.evaluation import metrics, views


def view_values(element: dict, occupied: np.ndarray,
                uncertain: np.ndarray) -> dict:
  """`metrics.view_metrics` and `metrics.handle_coverage` of one view's
  `(q,)` regions, as floats, with the view's `handle_view` kind."""
  values = metrics.view_metrics(element["labels"], occupied, uncertain)
  values.update(metrics.handle_coverage(element["labels"], element["handle"],
                                        occupied, uncertain))
  return {"handle_view": views.handle_view(element),
          **{k: float(v) for k, v in values.items()}}


def mean(rows: list[dict], key: str, kind: str | None = None) -> float:
  """The mean of a finite `key` over rows (of `handle_view` `kind`)."""
  values = [r[key] for r in rows if kind in (None, r["handle_view"])
            and np.isfinite(r.get(key, np.nan))]
  return float(np.mean(values)) if values else float("nan")


def summary(rows: list[dict]) -> dict:
  """Occupied IoU, precision, recall and the handle recalls of `rows`."""
  return {"occupied_iou": mean(rows, "occupied/iou"),
          "occupied_precision": mean(rows, "occupied/precision"),
          "occupied_recall": mean(rows, "occupied/recall"),
          "visible_handle_recall": mean(rows, "handle/recall", "visible"),
          "hidden_handle_recall": mean(rows, "handle/recall", "hidden"),
          "views": len(rows)}


def write_tables(output: str, lines: list[str], table: list[dict]) -> None:
  """The markdown `lines` at `output` and `table` as JSON beside it."""
  out = pathlib.Path(output)
  atomic.write_text(out, "\n".join(lines) + "\n")
  atomic.write_text(out.with_suffix(".json"), json.dumps(table, indent=1)
                    + "\n")
  print(f"wrote {out}")
