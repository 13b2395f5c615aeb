"""The committed models' quality table, per shape kind, from `jaxsc evaluate`.

  python experiments/quality_table.py --eval test_safe=runs/eval_test_safe \
      --eval test_iou=runs/eval_test_iou --eval stress_safe=... \
      [--previous prev32_=docs/default_models_quality.json] \
      --output docs/default_models_quality.md

Each `--eval NAME=FOLDER` is one `jaxsc evaluate` output (its views.csv,
one row per column and view). For every column of every folder, writes a
row per shape group:

  all          every view
  mugs         kind "mug"
  thin-walled  walls under 3 % of the diameter (any kind)
  squat        height / diameter under 0.8
  tall         height / diameter over 1.4
  jugs         kind "jug" (spouted, handled)
  handle-less  objects without a handle (cups, tumblers, bowls)

with occupied IoU, uncertain IoU (over every view where it is defined,
and over the hidden-handle views alone: a handle-less cup looks like a mug
whose handle is hidden, so a model that covers hidden handles predicts a
region on cups too, where the truth has none and the view scores 0),
Chamfer-L1 of the occupied mesh (x100, in ground-truth extents), and
handle coverage: hidden-handle recall (the
handle's volume inside mesh or uncertain region, over the group's
hidden-handle views) with the uncertain volume / handle volume on those
views, and visible-handle recall (over its visible-handle views). For
handle-less objects the last column is the uncertain volume / body
volume instead, so that a region which swallows every cup shows. Writes
the markdown table and a JSON of the same numbers beside it.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import pathlib

GROUPS = (
  ("all", lambda row: True),
  ("mugs", lambda row: row["kind"] == "mug"),
  ("thin-walled", lambda row: "thin-walled" in row["tags"].split(";")),
  ("squat", lambda row: "squat" in row["tags"].split(";")),
  ("tall", lambda row: "tall" in row["tags"].split(";")),
  ("jugs", lambda row: row["kind"] == "jug"),
  ("handle-less", lambda row: row["handle_view"] == "none"),
)
# (header, key, the views it averages over, scale)
COLUMNS = (
  ("occ IoU %", "occupied/iou", None, 100),
  ("unc IoU %", "uncertain/iou", None, 100),
  ("unc IoU % (hidden)", "uncertain/iou", "hidden", 100),
  ("CD-L1 x100", "occupied/chamfer_l1", None, 100),
  ("hidden recall %", "handle/recall", "hidden", 100),
  ("unc vol / handle (hidden)", "handle/volume_ratio", "hidden", 1),
  ("true unc vol / handle (hidden)", "handle/true_volume_ratio", "hidden", 1),
  ("visible recall %", "handle/recall", "visible", 100),
  ("unc vol / body (none)", "handle/body_ratio", "none", 1),
)


def _mean(rows, key) -> float:
  values = [float(r[key]) for r in rows if r.get(key, "") not in ("", None)]
  values = [v for v in values if math.isfinite(v)]
  return sum(values) / len(values) if values else math.nan


def group_table(rows: list[dict]) -> dict[str, dict[str, float]]:
  """Per group: `{"views": n, header: mean}` (NaN where undefined).

  Args:
    rows: views.csv rows of one column.

  Returns:
    `{group: {"views": int, "hidden views": int, ..., header: float}}`.
  """
  table = {}
  for name, member in GROUPS:
    chosen = [r for r in rows if member(r)]
    if not chosen:
      continue
    cells = {"views": len(chosen)}
    for view in ("hidden", "visible", "none"):
      cells[f"{view} views"] = sum(r["handle_view"] == view for r in chosen)
    for header, key, view, scale in COLUMNS:
      subset = [r for r in chosen if view is None or r["handle_view"] == view]
      cells[header] = scale * _mean(subset, key)
    table[name] = cells
  return table


def read_columns(folder: pathlib.Path) -> dict[str, dict]:
  """`{column: {"info": summary column, "rows": [views.csv rows]}}`."""
  with open(folder / "views.csv", newline="") as f:
    rows = list(csv.DictReader(f))
  summary = json.loads((folder / "summary.json").read_text())
  out = {}
  for column, info in summary["columns"].items():
    # The model's path names this machine's folders: the id identifies it.
    info = {k: v for k, v in info.items() if k != "path"}
    out[column] = {"info": info,
                   "rows": [r for r in rows if r["column"] == column]}
  return out


def _cell(value: float) -> str:
  if math.isnan(value):
    return "-"
  return f"{value:.1f}" if abs(value) >= 10 else f"{value:.2f}"


def markdown(results: dict) -> str:
  """One table: evaluation, column, operating point, group rows."""
  headers = [h for h, *_ in COLUMNS]
  lines = ["| eval | column | tau / tau_u | group | views (hidden / "
           "visible / none) | " + " | ".join(headers) + " |",
           "|---|---|---|---|---|" + "---|" * len(headers)]
  for name, columns in results.items():
    for column, entry in columns.items():
      info = entry["info"]
      pair = (f"{info['threshold']:.3g} / {info['uncertain_threshold']:.3g}"
              f" ({info.get('operating_point', '?')})")
      for group, cells in entry["groups"].items():
        views = (f"{cells['views']} ({cells['hidden views']} / "
                 f"{cells['visible views']} / {cells['none views']})")
        # An earlier table's JSON may lack the newer columns.
        values = (_cell(cells.get(h, math.nan)) for h in headers)
        lines.append(f"| {name} | {column} | {pair} | {group} | {views} | "
                     + " | ".join(values) + " |")
  return "\n".join(lines) + "\n"


def compact(results: dict, safe: str, iou: str, stress: str | None) -> str:
  """The README's table: shape groups as rows, both columns side by side.

  Occupied IoU and CD-L1 at the `iou` evaluation (the same tau as `safe`),
  uncertain IoU at `iou`, handle recalls and volumes at `safe`; a last row
  for the stress split's group "all". The true region's volume / handle
  (the same for every model) is the floor of a region that covers hidden
  handles by covering the true region.
  """
  def pair(name, group, header):
    cells = []
    for column in results[name]:
      value = results[name][column]["groups"].get(group, {}).get(header)
      cells.append("-" if value is None else _cell(value))
    return " / ".join(cells)

  columns = " / ".join(results[safe])
  lines = [f"| group ({columns}) | views | occupied IoU | CD-L1 x100 | "
           "uncertain IoU (iou) | hidden-handle recall (safe) | uncertain "
           "volume / handle (safe) | true region / handle | visible-handle "
           "recall (safe) |",
           "|---|---|---|---|---|---|---|---|---|"]
  rows = [(iou, safe, g, g) for g, _ in GROUPS]
  if stress:
    # Without an `iou` evaluation of the stress split, its occupied figures
    # come from `safe` (the same tau); its uncertain IoU is then `safe`'s.
    occupied_from = f"{stress}_iou" if f"{stress}_iou" in results else (
      f"{stress}_safe")
    rows.append((occupied_from, f"{stress}_safe", "all", "stress split"))
  for iou_name, safe_name, group, label in rows:
    first = next(iter(results[safe_name].values()))["groups"].get(group)
    if first is None:
      continue
    lines.append(
      f"| {label} | {first['views']} | "
      f"{pair(iou_name, group, 'occ IoU %')} | "
      f"{pair(iou_name, group, 'CD-L1 x100')} | "
      f"{pair(iou_name, group, 'unc IoU %')} | "
      f"{pair(safe_name, group, 'hidden recall %')} | "
      f"{pair(safe_name, group, 'unc vol / handle (hidden)')} | "
      f"{_cell(first['true unc vol / handle (hidden)'])} | "
      f"{pair(safe_name, group, 'visible recall %')} |")
  return "\n".join(lines) + "\n"


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--eval", action="append", required=True,
                      help="NAME=FOLDER of a jaxsc evaluate output")
  parser.add_argument("--previous", action="append", default=[],
                      help="PREFIX=JSON: also list the evaluations of an "
                      "earlier table's JSON (the models committed before), "
                      "after these; those named as one of these get PREFIX")
  parser.add_argument("--output", required=True, help="markdown file")
  parser.add_argument("--compact", default=None,
                      help="also write the README's table here (needs "
                      "evaluations named test_safe, test_iou and, for its "
                      "last row, stress_safe and stress_iou)")
  args = parser.parse_args()
  results = {}
  for item in args.eval:
    name, sep, folder = item.partition("=")
    if not sep:
      parser.error(f"--eval {item!r}: expected NAME=FOLDER")
    columns = read_columns(pathlib.Path(folder))
    results[name] = {
      column: {"info": entry["info"], "groups": group_table(entry["rows"])}
      for column, entry in columns.items()}
  for item in args.previous:
    prefix, sep, file = item.partition("=")
    if not sep:
      parser.error(f"--previous {item!r}: expected PREFIX=JSON")
    earlier = json.loads(pathlib.Path(file).read_text())
    fresh = set(results)
    for name, columns in earlier.items():
      kept = f"{prefix}{name}" if name in fresh else name
      if kept in results:
        parser.error(f"--previous {item!r}: {kept!r} is listed twice")
      results[kept] = columns
  output = pathlib.Path(args.output)
  output.write_text(markdown(results))
  if args.compact:
    stress = "stress" if "stress_safe" in results else None
    pathlib.Path(args.compact).write_text(
      compact(results, "test_safe", "test_iou", stress))
  output.with_suffix(".json").write_text(
    json.dumps(results, indent=1, default=float) + "\n")


if __name__ == "__main__":
  main()
