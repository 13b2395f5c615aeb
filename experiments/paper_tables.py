"""The paper's Tables I and II beside ours, and its ordering claims checked.

  python experiments/paper_tables.py \
      --eval=instance_uniform=runs/paper/instance_uniform \
      --eval=instance_ours=runs/paper/instance_ours \
      --output=docs/paper/tables.md

A NAME may take several folders of the same views, newest first
(`--eval=instance_uniform=NEW,OLD`): each method's column comes from the
first folder that has it, so one re-evaluated model updates its column.
Intervals of folders written before `jaxsc evaluate` resampled objects are
drawn again, resampling objects, from the folder's views.csv.

Each `--eval NAME=FOLDER` is one `jaxsc evaluate` output whose columns are
the four methods (named trinary, gradient, dropout, vae: `jaxsc evaluate`
names a column after its method). NAME starts with the protocol, "view" or
"instance", which picks the paper's table to set beside it (Table I novel
views, Table II novel instances). For every folder the script writes our
table (each figure `mean [lo, hi]`, the 95 % bootstrap interval of
`jaxsc evaluate`, in percent, CD x100), the paper's, and the paper's
claims, each with "holds" or "fails" and whether the intervals separate
the methods.
The same numbers go to a JSON beside the markdown.

The paper's numbers are its Tables I and II (ShapeNet mugs, 201 objects,
views uniform over the upper hemisphere); its IEQ needs a grasp-quality
simulator and is not reproduced.
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib

METHODS = ("trinary", "gradient", "dropout", "vae")
PROPOSED, BASELINES = ("trinary", "gradient"), ("dropout", "vae")
# (row label, summary key, scale, True if higher is better).
ROWS = (
  ("occupied IoU", "occupied/iou", 100, True),
  ("occupied F1", "occupied/f1", 100, True),
  ("occupied precision", "occupied/precision", 100, True),
  ("occupied recall", "occupied/recall", 100, True),
  ("occupied CD-L1", "occupied/chamfer_l1", 100, False),
  ("uncertain IoU", "uncertain/iou", 100, True),
  ("uncertain F1", "uncertain/f1", 100, True),
  ("uncertain precision", "uncertain/precision", 100, True),
  ("uncertain recall", "uncertain/recall", 100, True),
  ("uncertain CD-L1", "uncertain/chamfer_l1", 100, False),
  ("GER ignored", "ignored/ger", 100, False),
  ("GCR ignored", "ignored/gcr", 100, False),
  ("GMR ignored", "ignored/gmr", 100, False),
  ("GER considered", "considered/ger", 100, False),
  ("GCR considered", "considered/gcr", 100, False),
  ("GMR considered", "considered/gmr", 100, False),
  ("handle recall", "handle/recall", 100, True),
  ("unc. volume / handle", "handle/volume_ratio", 1, False),
)
# The paper's Tables I (novel view) and II (novel instance): trinary,
# binary (gradient), dropout, vae, per summary key; percent, CD x100.
PAPER = {
  "view": {
    "occupied/iou": (78.83, 79.00, 54.92, 63.07),
    "occupied/f1": (86.08, 86.29, 69.27, 75.38),
    "occupied/precision": (84.97, 85.59, 64.66, 72.32),
    "occupied/recall": (90.92, 90.60, 79.50, 82.72),
    "occupied/chamfer_l1": (2.85, 2.77, 5.24, 4.50),
    "uncertain/iou": (31.05, 9.32, 4.92, 4.86),
    "uncertain/f1": (49.53, 31.76, 19.38, 18.72),
    "uncertain/precision": (44.63, 13.05, 7.19, 7.85),
    "uncertain/recall": (49.51, 45.46, 26.16, 23.58),
    "uncertain/chamfer_l1": (15.77, 22.86, 21.81, 23.56),
    "ignored/ger": (2.48, 2.31, 4.89, 3.78),
    "ignored/gcr": (18.07, 18.37, 28.25, 24.78),
    "ignored/gmr": (18.06, 17.07, 33.16, 26.77),
    "considered/ger": (2.83, 4.73, 7.93, 6.27),
    "considered/gcr": (14.49, 13.60, 25.63, 22.37),
    "considered/gmr": (18.06, 17.07, 33.16, 26.77),
  },
  "instance": {
    "occupied/iou": (69.24, 69.94, 52.52, 58.02),
    "occupied/f1": (80.13, 80.74, 67.63, 71.55),
    "occupied/precision": (81.63, 83.68, 65.25, 72.43),
    "occupied/recall": (82.91, 81.86, 75.19, 75.20),
    "occupied/chamfer_l1": (3.69, 3.64, 5.56, 5.11),
    "uncertain/iou": (19.36, 6.56, 4.93, 5.46),
    "uncertain/f1": (35.51, 23.11, 18.89, 20.07),
    "uncertain/precision": (32.04, 7.72, 7.08, 7.70),
    "uncertain/recall": (38.20, 52.07, 27.62, 28.19),
    "uncertain/chamfer_l1": (17.05, 25.32, 21.95, 25.64),
    "ignored/ger": (2.57, 2.05, 4.48, 3.58),
    "ignored/gcr": (26.70, 27.55, 33.34, 31.25),
    "ignored/gmr": (19.85, 16.60, 32.14, 26.87),
    "considered/ger": (2.77, 7.12, 8.05, 6.92),
    "considered/gcr": (25.79, 21.98, 30.64, 28.33),
    "considered/gmr": (19.85, 16.60, 32.14, 26.87),
  },
}
# Occupied IoU within this many points counts as "similar" (the paper:
# binary and trinary "perform similarly", 0.2 and 0.7 points apart).
SIMILAR_POINTS = 2.0


def _figure(column: dict, key: str, scale: float) -> dict | None:
  """`{mean, lo, hi, views}` of a column's metric, scaled; None if absent."""
  found = column.get("intervals", {}).get(key)
  if not found or found.get("mean") is None:
    return None
  return {name: (None if found.get(name) is None else scale * found[name])
          for name in ("mean", "lo", "hi")} | {"views": found["views"]}


def _cell(figure: dict | None) -> str:
  if figure is None:
    return "-"
  if figure["lo"] is None:
    return f"{figure['mean']:.2f} ({figure['views']})"
  return (f"{figure['mean']:.2f} [{figure['lo']:.2f}, {figure['hi']:.2f}] "
          f"({figure['views']})")


def _better(a: dict | None, b: dict | None, higher: bool
            ) -> tuple[bool, bool] | None:
  """`(a beats b, their intervals do not overlap)`, None if unknown; apart
  intervals make a win, or a loss, clear."""
  if a is None or b is None:
    return None
  beats = a["mean"] > b["mean"] if higher else a["mean"] < b["mean"]
  apart = None not in (a["lo"], b["lo"]) and (
    a["lo"] > b["hi"] or a["hi"] < b["lo"])
  return beats, bool(apart)


def _all_beat(figures: dict, winners, losers, key: str, higher: bool):
  """Whether every winner beats every loser on `key`, and whether that is
  clear: every pair's intervals apart if it holds, those of a pair that
  breaks it if not."""
  results = [_better(figures[w].get(key), figures[o].get(key), higher)
             for w in winners for o in losers]
  if not results or None in results:
    return None
  if all(r[0] for r in results):
    return True, all(r[1] for r in results)
  return False, any(r[1] for r in results if not r[0])


def claims(figures: dict[str, dict]) -> list[dict]:
  """The paper's ordering claims on one evaluation.

  Args:
    figures: method -> summary key -> `_figure` (scaled).

  Returns:
    One dict per claim: `claim`, `holds` (bool or None when a method or
    figure is missing), `clear` (every compared pair's intervals apart).
  """
  others = [m for m in METHODS if m != "trinary"]
  checks = [
    ("trinary segments the uncertain region best (IoU)",
     _all_beat(figures, ["trinary"], others, "uncertain/iou", True)),
    ("trinary segments the uncertain region best (F1)",
     _all_beat(figures, ["trinary"], others, "uncertain/f1", True)),
    ("trinary's uncertain mesh is closest (CD-L1)",
     _all_beat(figures, ["trinary"], others, "uncertain/chamfer_l1", False)),
    ("both proposed methods beat both baselines on uncertain IoU",
     _all_beat(figures, PROPOSED, BASELINES, "uncertain/iou", True)),
    ("both proposed methods beat both baselines on occupied IoU",
     _all_beat(figures, PROPOSED, BASELINES, "occupied/iou", True)),
    ("both proposed methods beat both baselines on occupied CD-L1",
     _all_beat(figures, PROPOSED, BASELINES, "occupied/chamfer_l1", False)),
    ("the VAE beats dropout on occupied IoU",
     _all_beat(figures, ["vae"], ["dropout"], "occupied/iou", True)),
  ]
  out = [{"claim": text, "holds": None if r is None else r[0],
          "clear": None if r is None else r[1]} for text, r in checks]
  a = figures["trinary"].get("occupied/iou")
  b = figures["gradient"].get("occupied/iou")
  out.append({"claim": f"trinary and binary are similar on occupied IoU "
                       f"(within {SIMILAR_POINTS:g} points)",
              "holds": None if a is None or b is None else
              abs(a["mean"] - b["mean"]) <= SIMILAR_POINTS, "clear": None})
  considered = []
  for method in METHODS:
    pair = (figures[method].get("considered/gcr"),
            figures[method].get("ignored/gcr"))
    considered.append(None if None in pair else
                      pair[0]["mean"] < pair[1]["mean"])
  out.append({"claim": "considering the uncertain region lowers the grasp "
                       "collision rate (GCR) of every method",
              "holds": None if None in considered else all(considered),
              "clear": None})
  return out


def protocol_claims(data: dict[str, dict]) -> list[dict]:
  """The paper's "novel instances are harder than novel views", on each
  view set evaluated under both protocols.

  Args:
    data: evaluation name (`view_<set>`, `instance_<set>`) -> its
      `figures` (method -> summary key -> `_figure`).

  Returns:
    One dict per view set and metric (occupied and uncertain IoU):
    `claim`, `holds` (every method higher on novel views; None if a
    figure is missing) and `clear` (every method's intervals apart if it
    holds, some failing method's if not).
  """
  out = []
  sets = sorted({name.split("_", 1)[1] for name in data if "_" in name})
  for view_set in sets:
    views, instances = (data.get(f"{p}_{view_set}")
                        for p in ("view", "instance"))
    if views is None or instances is None:
      continue
    for label, key in (("occupied", "occupied/iou"),
                       ("uncertain", "uncertain/iou")):
      results = [_better(views[m].get(key), instances[m].get(key), True)
                 for m in METHODS]
      if None in results:
        holds = clear = None
      else:
        holds = all(r[0] for r in results)
        clear = (all(r[1] for r in results) if holds
                 else any(r[1] for r in results if not r[0]))
      out.append({"claim": f"novel instances are harder than novel views "
                           f"({label} IoU of every method, {view_set} "
                           f"views)", "holds": holds, "clear": clear})
  return out


def _verdict(claim: dict) -> str:
  if claim["holds"] is None:
    return "not measured"
  text = "holds" if claim["holds"] else "fails"
  if claim["clear"] is not None:
    text += (", intervals apart" if claim["clear"]
             else ", intervals overlap")
  return text


def _resampled(summary: dict) -> str:
  """What the intervals resample: "objects" or "views"."""
  return ("objects" if summary.get("bootstrap", {}).get("resampled")
          == "objects" else "views")


def table_markdown(name: str, summary: dict, figures: dict) -> str:
  """Our table, the paper's, and the claims for one evaluation."""
  protocol = name.split("_", 1)[0]
  info = summary["info"]
  lines = [f"### {name}", "",
           f"{info['protocol']} {info['split']}, {info['views']} views of "
           f"{info['dataset']}; {info['inputs']}; mesh {info['mesh grid']};"
           f" Chamfer {info['chamfer']}; 95 % bootstrap intervals "
           f"resampling {_resampled(summary)}.", "",
           "| metric | " + " | ".join(METHODS) + " | paper: "
           + " / ".join(METHODS) + " |",
           "|---" * (len(METHODS) + 2) + "|"]
  paper = PAPER.get(protocol, {})
  for label, key, _, higher in ROWS:
    arrow = "↑" if higher else "↓"
    ours = [_cell(figures[m].get(key)) for m in METHODS]
    theirs = " / ".join(f"{v:g}" for v in paper[key]) if key in paper else "-"
    lines.append(f"| {label} {arrow} | " + " | ".join(ours)
                 + f" | {theirs} |")
  columns = summary["columns"]
  lines += ["", "Models and operating points: " + "; ".join(
    f"{m} {columns[m].get('model', '')} τ {columns[m]['threshold']:.3g}, τ_u "
    f"{columns[m]['uncertain_threshold']:.3g} ({columns[m]['operating_point']})"
    for m in METHODS if m in columns) + ".", ""]
  empty = "; ".join(
    f"{m}: {columns[m]['empty_predictions']['uncertain_mesh']} of "
    f"{columns[m]['empty_predictions']['views']}"
    for m in METHODS if m in columns and "empty_predictions" in columns[m])
  lines += [f"Views with an empty uncertain mesh (scored as failures: IoU, "
            f"precision and recall 0, CD one object size): {empty}.", "",
            "| paper's claim | here |", "|---|---|"]
  lines += [f"| {c['claim']} | {_verdict(c)} |" for c in claims(figures)]
  return "\n".join(lines) + "\n"


# The `info` entries two folders must share to be one table's columns.
_SAME_VIEWS = ("dataset", "protocol", "split", "views", "mesh grid",
               "chamfer", "inputs")


def _csv_rows(folder: pathlib.Path) -> dict[str, list[dict]]:
  """`views.csv`'s rows per column: the object and the metric entries."""
  out = {}
  with open(folder / "views.csv", newline="") as f:
    for row in csv.DictReader(f):
      entry = {k: float(v) for k, v in row.items() if "/" in k and v != ""}
      entry["object"] = int(row["object"]) if row.get("object") else None
      out.setdefault(row["column"], []).append(entry)
  return out


def _by_object(folder: pathlib.Path, summary: dict) -> dict:
  """`summary` with intervals that resample whole objects.

  Evaluations written before `jaxsc evaluate` resampled objects hold
  intervals over single views; they are drawn again from the folder's
  views.csv (`views.view_intervals`, the same draws as `jaxsc evaluate`
  now makes), so that columns of old and new folders compare alike.
  """
  resampling = summary.get("bootstrap", {})
  if (resampling.get("resampled") == "objects"
      or not (folder / "views.csv").is_file()):
    return summary
  from jaxsc.evaluation import report, views

  rows = _csv_rows(folder)
  for name, column in summary["columns"].items():
    column["intervals"] = report.intervals_json(views.view_intervals(
      rows[name], resampling.get("samples", 1000), resampling.get("seed", 0)))
  summary["bootstrap"] = {**resampling, "resampled": "objects"}
  return summary


def _read(folder: pathlib.Path) -> dict:
  path = folder / "summary.json"
  if not path.is_file():
    raise SystemExit(f"--eval: {path} does not exist (run jaxsc evaluate)")
  return _by_object(folder, json.loads(path.read_text()))


def load(*folders: pathlib.Path) -> tuple[dict, dict]:
  """`(summary, figures)` of one or more `jaxsc evaluate` folders of the
  same views; a method without a column gets no figures (its cells read
  "-", its claims "not measured").

  A method's column comes from the first folder that has it, so a model
  re-evaluated after it changed goes first and the others' columns are
  taken from the older folder.

  Raises:
    SystemExit: a folder lacks a summary.json, or the folders evaluated
      different views.
  """
  summary = _read(folders[0])
  for folder in folders[1:]:
    other = _read(folder)
    differ = [k for k in _SAME_VIEWS
              if other["info"].get(k) != summary["info"].get(k)]
    if differ:
      raise SystemExit(f"--eval: {folder} and {folders[0]} evaluated "
                       f"different views ({', '.join(differ)} differ)")
    for name, column in other["columns"].items():
      summary["columns"].setdefault(name, column)
  columns = summary["columns"]
  figures = {m: {key: _figure(columns[m], key, scale)
                 for _, key, scale, _ in ROWS} if m in columns else {}
             for m in METHODS}
  return summary, figures


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--eval", action="append", required=True,
                      help="NAME=FOLDER[,FOLDER...] of jaxsc evaluate "
                           "outputs of the same views (a method's column "
                           "from the first that has it); NAME starts with "
                           "view_ or instance_")
  parser.add_argument("--output", required=True, help="markdown file")
  args = parser.parse_args()
  parts, data = [], {}
  for item in args.eval:
    name, sep, folder = item.partition("=")
    if not sep or name.split("_", 1)[0] not in PAPER:
      raise SystemExit(f"--eval {item!r}: want NAME=FOLDER with NAME "
                       "starting view_ or instance_")
    summary, figures = load(*(pathlib.Path(f) for f in folder.split(",")))
    parts.append(table_markdown(name, summary, figures))
    data[name] = {"info": summary["info"],
                  "bootstrap": summary.get("bootstrap", {}),
                  "models": {m: c.get("model")
                             for m, c in summary["columns"].items()},
                  "figures": figures,
                  "claims": claims(figures)}
  across = protocol_claims({name: d["figures"] for name, d in data.items()})
  if across:
    parts.append("### novel views against novel instances\n\n"
                 "| paper's claim | here |\n|---|---|\n"
                 + "".join(f"| {c['claim']} | {_verdict(c)} |\n"
                           for c in across))
    data["across_protocols"] = {"claims": across}
  out = pathlib.Path(args.output)
  out.parent.mkdir(parents=True, exist_ok=True)
  # Written whole and renamed, so a failed run leaves the old tables.
  from jaxsc import atomic
  atomic.write_text(out, "\n".join(parts))
  atomic.write_text(out.with_suffix(".json"),
                    json.dumps(data, indent=1) + "\n")
  print(f"wrote {out} and {out.with_suffix('.json')}")


if __name__ == "__main__":
  main()
