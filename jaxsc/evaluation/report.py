"""Reports of an evaluation: the paper's table, markdown, JSON and CSV.

  rows = views.evaluate_views(model, "data/mugs", split="test")
  report.write_csv("eval/views.csv", rows)
  print(report.summary_table({"trinary": views.mean_view_metrics(rows)}))

Tables print percent (CD x100), methods as columns and metrics as rows, as
the paper's Tables I and II. Files are written to a temporary name, then
renamed (`jaxsc.atomic`).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence

import numpy as np

from jaxsc import atomic
from jaxsc.evaluation import bootstrap, metrics

# (row label, metric key suffix, higher is better); all printed x100.
_REGION_ROWS = (("IoU", "iou", True), ("F1", "f1", True),
                ("Prec.", "precision", True), ("Rec.", "recall", True),
                ("CD", "chamfer_l1", False))
_GRASP_ROWS = (("GER", "ger", False), ("GCR", "gcr", False),
               ("GMR", "gmr", False))
_BLOCKS = (((("occupied region", "occupied"),
             ("uncertain region", "uncertain")), _REGION_ROWS),
           ((("uncertainty ignored", "ignored"),
             ("uncertainty considered", "considered")), _GRASP_ROWS))
_LABEL_WIDTH = 8


def _cell(value: float, best: float | None, width: int) -> str:
  """One number in the paper's units, starred when best in its group."""
  if math.isnan(value):
    return f"{'-':>{width}} "
  return f"{100.0 * value:>{width}.2f}{'*' if value == best else ' '}"


def _block(methods, results, groups, rows, width: int) -> list[str]:
  """Title, header and metric lines of one half of the table."""
  span = len(methods) * (width + 1)
  title = " " * _LABEL_WIDTH + " | ".join(f"{t:^{span}}" for t, _ in groups)
  header = " " * _LABEL_WIDTH + " | ".join(
    "".join(f"{m:>{width}} " for m in methods) for _ in groups)
  lines = ["-" * len(header), title, header]
  for name, key, higher in rows:
    cells = []
    for _, prefix in groups:
      values = [float(results[m].get(f"{prefix}/{key}", math.nan))
                for m in methods]
      finite = [v for v in values if not math.isnan(v)]
      best = (max if higher else min)(finite) if finite else None
      cells.append("".join(_cell(v, best, width) for v in values))
    label = f"{name} {'↑' if higher else '↓'}"
    lines.append(f"{label:<{_LABEL_WIDTH}}" + " | ".join(cells))
  return lines


def summary_table(results: Mapping[str, Mapping[str, float]]) -> str:
  """The paper's results table: methods as columns, metrics as rows.

  Two blocks as in Tables I-II: segmentation metrics (IoU, F1, precision,
  recall, CD) of the occupied | uncertain region, then the grasp risks
  (GER, GCR, GMR) with uncertainty ignored | considered. Values print in
  percent (CD x100); the best of each row and group is starred; missing or
  undefined values print as "-". IEQ needs a grasp planner and is absent.

  Args:
    results: `{method: {metric key: value}}` with the keys of
      `view_metrics` (mean over views, e.g. by `mean_metrics`) plus
      `"occupied/chamfer_l1"` and `"uncertain/chamfer_l1"`.

  Returns:
    The table as text, one line per row.
  """
  if not results:
    raise ValueError("results: need at least one method")
  methods = list(results)
  width = max(7, *(len(m) for m in methods))
  lines = []
  for groups, rows in _BLOCKS:
    lines += _block(methods, results, groups, rows, width)
  return "\n".join(lines)


def write_csv(path, rows: Sequence[Mapping[str, object]]) -> None:
  """Writes per-view rows (e.g. `{"view": ..., **view_metrics}`) as CSV.

  Columns are the union of the rows' keys in first-seen order; missing
  entries are empty. The file is written to a temporary name in the same
  folder, then renamed.

  Args:
    path: output file.
    rows: one mapping per view.
  """
  keys = list(dict.fromkeys(k for row in rows for k in row))
  text = io.StringIO()
  writer = csv.DictWriter(text, fieldnames=keys, restval="",
                          lineterminator="\n")
  writer.writeheader()
  for row in rows:
    writer.writerow({k: _plain(v) for k, v in row.items()})
  atomic.write_text(path, text.getvalue())


def _plain(value):
  """numpy scalars as Python numbers, so CSV cells read back as floats."""
  return value.item() if isinstance(value, np.generic | np.ndarray) else value


def finite_or_none(value) -> float | None:
  """A float for JSON, None for NaN (JSON has no NaN)."""
  value = float(value)
  return None if math.isnan(value) else value


# Figures of the interval table beyond the paper's table: handle coverage.
_HANDLE_ROWS = (("handle recall", "handle/recall", "pct"),
                ("handle in mesh", "handle/recall_mesh", "pct"),
                ("handle in region", "handle/recall_uncertain", "pct"),
                ("unc vol / handle", "handle/volume_ratio", "x"),
                ("unc vol / body", "handle/body_ratio", "x"))


def interval_rows() -> list[tuple[str, str, str]]:
  """`(label, metric key, "pct" or "x")` of every figure with an interval:
  the paper's table, block by block, then the handle coverage."""
  out = []
  for groups, rows in _BLOCKS:
    for title, prefix in groups:
      out += [(f"{title}: {name}", f"{prefix}/{key}", "pct")
              for name, key, _ in rows]
  return out + list(_HANDLE_ROWS)


def empty_predictions(rows: Sequence[Mapping]) -> dict[str, int]:
  """How many views predict nothing, per region, at points and as meshes.

  Args:
    rows: one column's `views.evaluate_views` rows.

  Returns:
    `{"views", "truly_uncertain"` (views with true uncertain points),
    `"occupied_points", "occupied_mesh", "uncertain_points",
    "uncertain_mesh"` (all views), `"uncertain_points_truly_uncertain",
    "uncertain_mesh_truly_uncertain"}`: view counts; a mesh count is of
    views whose mesh was extracted and has no face.
  """
  def empty(row, region, kind):
    if kind == "points":
      return int(row[f"num_predicted_{region}"]) == 0
    return float(row[f"{region}/faces"]) == 0  # NaN (no mesh): False

  truly = [r for r in rows if int(r["num_uncertain"]) > 0]
  out = {"views": len(rows), "truly_uncertain": len(truly)}
  for region in ("occupied", "uncertain"):
    for kind in ("points", "mesh"):
      out[f"{region}_{kind}"] = sum(empty(r, region, kind) for r in rows)
  for kind in ("points", "mesh"):
    out[f"uncertain_{kind}_truly_uncertain"] = sum(
      empty(r, "uncertain", kind) for r in truly)
  return out


def _interval_cell(value: bootstrap.Interval, kind: str) -> str:
  """`mean [lo, hi] (n)` in the table's units."""
  if math.isnan(value.mean):
    return "-"
  scale, digits = (100.0, 2) if kind == "pct" else (1.0, 3)
  text = f"{scale * value.mean:.{digits}f}"
  if not math.isnan(value.lo):
    text += f" [{scale * value.lo:.{digits}f}, {scale * value.hi:.{digits}f}]"
  return f"{text} ({value.views})"


def intervals_markdown(
    intervals: Mapping[str, Mapping[str, bootstrap.Interval]],
    empty: Mapping[str, Mapping[str, int]], resampling: Mapping) -> str:
  """The bootstrap intervals of every figure and the empty predictions.

  Args:
    intervals: `{column: bootstrap.bootstrap_intervals(...)}`.
    empty: `{column: empty_predictions(rows)}`.
    resampling: `{"samples", "seed", "confidence", "resampled"}` of the
      intervals ("resampled": "objects" or "views").

  Returns:
    Markdown: one table of `mean [lo, hi] (views)` (percent, CD x100,
    volume ratios as ratios), one of empty-prediction counts.
  """
  columns = list(intervals)
  if resampling["samples"]:
    lines = [f"{100 * resampling['confidence']:.0f} % bootstrap intervals "
             f"({resampling['samples']} resamples of the "
             f"{resampling.get('resampled', 'views')}, seed "
             f"{resampling['seed']}): mean [lo, hi] (views with a value)."]
  else:
    lines = ["Means (views with a value); bootstrap off."]
  lines += ["", "| figure | " + " | ".join(columns) + " |",
            "|---|" + "---|" * len(columns)]
  for label, key, kind in interval_rows():
    cells = [_interval_cell(intervals[c].get(
      key, bootstrap.Interval(math.nan, math.nan, math.nan, 0)), kind)
      for c in columns]
    lines.append(f"| {label} | " + " | ".join(cells) + " |")
  lines += ["", "Views with an empty prediction (scored as failures: IoU, "
            f"precision, recall 0, CD {100 * metrics.EMPTY_CHAMFER:g}), at "
            "the query points / as a mesh:",
            "", "| column | views | occupied | uncertain | uncertain, of "
            "views with a true region |", "|---|---|---|---|---|"]
  for column in columns:
    e = empty[column]
    lines.append(
      f"| {column} | {e['views']} | {e['occupied_points']} / "
      f"{e['occupied_mesh']} | {e['uncertain_points']} / "
      f"{e['uncertain_mesh']} | {e['uncertain_points_truly_uncertain']} / "
      f"{e['uncertain_mesh_truly_uncertain']} of {e['truly_uncertain']} |")
  return "\n".join(lines) + "\n"


def summary_markdown(means: Mapping[str, Mapping[str, float]],
                     columns: Mapping[str, Mapping], info: Mapping) -> str:
  """`summary.md`: the settings, each column's model, the paper's table.

  Args:
    means: `{column: mean metrics}` (`metrics.mean_metrics`).
    columns: `{column: {"model", "method", "threshold",
      "uncertain_threshold", "views"}}`.
    info: `{name: value}` lines of the header (dataset, split, ...).

  Returns:
    Markdown text; `intervals_markdown` follows it in `jaxsc evaluate`'s
    file.
  """
  lines = ["# jaxsc evaluate", ""]
  lines += [f"- {key}: {value}" for key, value in info.items()]
  lines += ["", "| column | model | method | tau | tau_u | views |",
            "| --- | --- | --- | --- | --- | --- |"]
  for name, column in columns.items():
    lines.append(f"| {name} | {column['model']} | {column['method']} | "
                 f"{column['threshold']:.3g} | "
                 f"{column['uncertain_threshold']:.3g} | "
                 f"{column['views']} |")
  lines += ["", "Percent (CD x100), mean over views; * marks the best of "
            "each row and group.", "", "```text",
            summary_table(means), "```", ""]
  return "\n".join(lines)


def intervals_json(intervals: Mapping[str, bootstrap.Interval]) -> dict:
  """`{key: {"mean", "lo", "hi", "views"}}` of one column's intervals, NaN
  as None: `summary.json`'s `intervals`."""
  return {k: {"mean": finite_or_none(v.mean), "lo": finite_or_none(v.lo),
              "hi": finite_or_none(v.hi), "views": v.views}
          for k, v in intervals.items()}


def summary_json(means: Mapping[str, Mapping[str, float]],
                 columns: Mapping[str, Mapping], info: Mapping,
                 intervals: Mapping[str, Mapping[str, bootstrap.Interval]]
                 | None = None,
                 empty: Mapping[str, Mapping[str, int]] | None = None,
                 resampling: Mapping | None = None) -> str:
  """`summary.json`: what `summary_markdown` shows, NaN as null.

  Each column holds `metrics` (`{key: mean}`, as before) and, where given,
  `intervals` (`{key: {"mean", "lo", "hi", "views"}}`) and
  `empty_predictions` (`empty_predictions`); `resampling` (samples,
  seed, confidence) goes to "bootstrap", beside `info`.
  """
  data = {"info": dict(info)}
  if resampling is not None:
    data["bootstrap"] = dict(resampling)
  data["columns"] = {}
  for name, column in columns.items():
    entry = {**column, "metrics": {k: finite_or_none(v) for k, v in
                                   means[name].items()}}
    if intervals is not None:
      entry["intervals"] = intervals_json(intervals[name])
    if empty is not None:
      entry["empty_predictions"] = dict(empty[name])
    data["columns"][name] = entry
  return json.dumps(data, indent=1) + "\n"


# (header, metric key, format): the handle-coverage table's columns.
_COVERAGE = (("occ IoU", "occupied/iou", "pct"),
             ("unc IoU", "uncertain/iou", "pct"),
             ("handle recall", "handle/recall", "pct"),
             ("in mesh", "handle/recall_mesh", "pct"),
             ("in region", "handle/recall_uncertain", "pct"),
             ("unc vol / handle", "handle/volume_ratio", "x"),
             ("unc vol / body", "handle/body_ratio", "x"))


def grouped_means(rows: Sequence[Mapping], key: str
                  ) -> dict[str, dict[str, float]]:
  """Mean metrics ("region/name" keys) of rows grouped by `rows[key]`.

  Args:
    rows: per-view rows (`views.evaluate_views`), each with `key`.
    key: e.g. "handle_view" or "kind".

  Returns:
    `{group: {metric: nanmean, "views": count}}`, groups sorted.
  """
  groups: dict[str, list] = {}
  for row in rows:
    groups.setdefault(str(row[key]), []).append(row)
  out = {}
  for name in sorted(groups):
    means = metrics.mean_metrics(metrics.metric_entries(groups[name]))
    out[name] = {**means, "views": len(groups[name])}
  return out


def coverage_markdown(rows: Sequence[Mapping]) -> str:
  """Handle coverage by handle visibility and by shape kind, per column.

  What a grasp planner that trusts mesh and uncertain region needs: on
  views whose handle is hidden, how much of it lies inside either, and at
  what uncertain volume; on handle-less objects, how much uncertain volume
  is predicted anyway (relative to the body).

  Args:
    rows: per-view rows with a "column" key (`jaxsc evaluate`'s CSV rows).

  Returns:
    Markdown: one table per grouping.
  """
  lines = []
  for key, title in (("handle_view", "handle"), ("kind", "shape kind")):
    lines += ["", f"By {title} (percent; volumes as ratios):", "",
              f"| column | {title} | views | "
              + " | ".join(h for h, _, _ in _COVERAGE) + " |",
              "|---|---|---|" + "---|" * len(_COVERAGE)]
    columns = list(dict.fromkeys(r["column"] for r in rows))
    for column in columns:
      groups = grouped_means([r for r in rows if r["column"] == column], key)
      for group, means in groups.items():
        cells = [_format(means.get(k, math.nan), kind)
                 for _, k, kind in _COVERAGE]
        lines.append(f"| {column} | {group} | {means['views']} | "
                     + " | ".join(cells) + " |")
  return "\n".join(lines) + "\n"


def _format(value: float, kind: str) -> str:
  if math.isnan(value):
    return "-"
  return f"{100 * value:.1f}" if kind == "pct" else f"{value:.2f}"
