r"""`jaxsc evaluate`: score models on a dataset split, as the paper's tables.

  jaxsc evaluate --model=runs/trinary/model_best.npz --dataset=data/mugs \
      --protocol=view --split=test --output=eval/
  jaxsc evaluate --model=binary.npz --method=gradient \
      --model=trinary.npz --method=trinary --dataset=data/mugs \
      --max_views=100 --output=eval/

Each --model (a committed name or a .npz) with its --method (given once per
model, or left out for every model's own) fills one column: IoU, F1,
precision, recall of the occupied and uncertain regions at the labelled
query points, Chamfer-L1 of the occupied and of the uncertain region's mesh
(extracted as `jaxsc complete` does, at --resolution; the true uncertain
region is rebuilt on a grid of --uncertain_cells per object size), and the
grasp risks GER, GCR, GMR with uncertainty ignored and considered. Empty
predictions count as failures (IoU, precision, recall 0, CD 1 object size)
and are counted in the summary. Thresholds are each model's tuned ones
(`jaxsc sweep --write_model`) at --operating_point (default safe where
stored, else iou) unless --threshold/--uncertain_threshold set them for
every column.

Writes OUT/views.csv (one row per column and view; metric values are
fractions, CD in ground-truth extents), OUT/summary.md (the table in
percent, CD x100, then every figure as `mean [lo, hi] (views)` with its
95 % bootstrap interval over the views, --bootstrap resamples seeded by
--seed, and the empty predictions) and OUT/summary.json (the same numbers),
and prints the table.

Exit status: 0 on success, 1 if a model or the dataset cannot be read, 2
for a usage error.
"""

from __future__ import annotations

import pathlib
import sys

from absl import app

from jaxsc.cli import command
from jaxsc.completion import methods

COMMAND = command.Command("evaluate", __doc__, quiet="errors and the table")
_define = COMMAND.define
_DATA = command.define_split_flags(COMMAND, split="test")
_MODEL = _define("multi_string", "model", [],
                 "model name (trinary, binary, dropout, vae) or .npz file; "
                 "repeat for several columns")
_METHOD = _define("multi_enum", "method", [],
                  "method of each --model, in order (once per model, or "
                  "never: each model's own)",
                  enum_values=list(methods.METHODS))
_RESOLUTION = _define("integer", "resolution", 128,
                      "mesh grid voxels per axis")
_MULTIRES = _define("bool", "multires", True,
                    "refine the mesh grid near surfaces only")
_CHAMFER = _define("bool", "chamfer", True,
                   "extract meshes and score Chamfer-L1 (--nochamfer: point "
                   "metrics only, much faster)")
_CHAMFER_SAMPLES = _define("integer", "chamfer_samples", 100_000,
                           "surface samples per mesh for Chamfer-L1",
                           lower_bound=1)
_UNCERTAIN_CELLS = _define(
  "integer", "uncertain_cells", 64,
  "grid nodes per object size of the true uncertain region's mesh (0: no "
  "uncertain Chamfer-L1)", lower_bound=0)
_BOOTSTRAP = _define("integer", "bootstrap", 1000,
                     "bootstrap resamples of the objects (all the views of "
                     "each) for the summary's "
                     "95 % intervals (0: off)", lower_bound=0)
_POINT = _define("enum", "operating_point", None,
                 "each model's tuned (tau, tau_u) pair: safe or iou; "
                 "default safe where the model stores it, else iou",
                 enum_values=["safe", "iou"])
_THRESHOLD = _define("float", "threshold", None,
                     "tau of every column; default each model's tuned one")
_UNCERTAIN = _define("float", "uncertain_threshold", None,
                     "tau_u of every column; default each model's tuned one")


def pairs(models: list[str], method_flags: list[str]
          ) -> list[tuple[str, str | None]]:
  """`(model, method or None)` per column from the repeated flags."""

  if not models and not method_flags:
    raise app.UsageError("give at least one --model (or --method, for its "
                         "committed model)")
  if not models:
    models = [methods.get(m).model for m in method_flags]
  if method_flags and len(method_flags) != len(models):
    raise app.UsageError(f"give --method once per --model or never; got "
                         f"{len(models)} model(s) and {len(method_flags)} "
                         "method(s)")
  return list(zip(models, method_flags or [None] * len(models),
                  strict=True))


def column_names(methods_used: list[str], model_names: list[str]
                 ) -> list[str]:
  """One column per pair: the method, with the model where it repeats."""
  names = []
  for method, model in zip(methods_used, model_names, strict=True):
    name = method if methods_used.count(method) == 1 else (
      f"{method}:{model}")
    while name in names:
      name += "'"
    names.append(name)
  return names


def _load(pairs_, log):
  """`(model, settings)` per column, or None after printing why not."""
  from jaxsc import completion
  from jaxsc.io.errors import InputError

  out = []
  for name, method in pairs_:
    try:
      model = completion.load_model(name)
      settings = model.settings(
        method=method, threshold=_THRESHOLD.value,
        uncertain_threshold=_UNCERTAIN.value,
        resolution=_RESOLUTION.value, multires=_MULTIRES.value,
        operating_point=_POINT.value)
    except InputError as err:
      log(f"error: {err}")
      return None
    except ValueError as err:
      raise app.UsageError(f"--model {name}: {err}") from None
    out.append((model, settings))
  return out


def evaluate() -> int:
  """Runs the command; returns the exit status."""
  from tqdm import tqdm

  from jaxsc import atomic
  from jaxsc.data.dataset import DatasetError
  from jaxsc.evaluation import report, views

  def log(text):
    print(text, file=sys.stderr)

  if 0 < _UNCERTAIN_CELLS.value < 4:
    raise app.UsageError(f"--uncertain_cells must be 0 (off) or at least 4, "
                         f"got {_UNCERTAIN_CELLS.value}")
  columns_in = pairs(_MODEL.value, _METHOD.value)
  loaded = _load(columns_in, log)
  if loaded is None:
    return 1
  found = command.split_views(_DATA, log)
  if found is None:
    return 1
  protocol, total, num_views = found
  names = column_names([s.method for _, s in loaded],
                       [m.name for m, _ in loaded])
  rows, means, columns, intervals, empty = [], {}, {}, {}, {}
  # One set for every column: each view's true region is labelled once.
  try:
    truths = views.make_truths(_DATA.dataset.value, _CHAMFER.value,
                               _UNCERTAIN_CELLS.value)
  except DatasetError as err:
    log(f"error: --dataset: {err}")
    return 1
  for name, (model, settings) in zip(names, loaded, strict=True):
    if not _DATA.quiet.value:
      log(f"{name}: {model.id}, tau {settings.threshold:.3g}, tau_u "
          f"{settings.uncertain_threshold:.3g} ({settings.operating_point}), "
          f"{num_views} of {total} views")
    with tqdm(total=num_views, unit="view", file=sys.stderr,
              disable=_DATA.quiet.value) as bar:
      try:
        column_rows = views.evaluate_views(
          model, _DATA.dataset.value, protocol=protocol,
          split=_DATA.split.value,
          method=settings.method, threshold=settings.threshold,
          uncertain_threshold=settings.uncertain_threshold,
          resolution=_RESOLUTION.value, multires=_MULTIRES.value,
          chamfer=_CHAMFER.value, chamfer_samples=_CHAMFER_SAMPLES.value,
          uncertain_cells=_UNCERTAIN_CELLS.value,
          max_views=_DATA.max_views.value,
          batch_size=_DATA.batch_size.value, augment=_DATA.augment.value,
          seed=_DATA.seed.value, **_DATA.selection(),
          truths=truths, progress=bar.update)
      except DatasetError as err:
        log(f"error: --dataset: {err}")
        return 1
    rows += [{"column": name, **row} for row in column_rows]
    means[name] = views.mean_view_metrics(column_rows)
    intervals[name] = views.view_intervals(column_rows, _BOOTSTRAP.value,
                                           _DATA.seed.value)
    empty[name] = report.empty_predictions(column_rows)
    columns[name] = {"model": model.id, "path": str(model.path),
                     "method": settings.method,
                     "threshold": settings.threshold,
                     "uncertain_threshold": settings.uncertain_threshold,
                     "operating_point": settings.operating_point,
                     "views": len(column_rows)}
  info = {"dataset": _DATA.dataset.value,
          "protocol": protocol, "split": _DATA.split.value,
          "views": f"{num_views} of {total}" + _DATA.describe(),
          "mesh grid": f"{_RESOLUTION.value}^3"
          + (" multiresolution" if _MULTIRES.value else " dense"),
          "chamfer": (f"{_CHAMFER_SAMPLES.value} samples per surface"
                      + (f", true uncertain region on {_UNCERTAIN_CELLS.value}"
                         " nodes per object size"
                         if _UNCERTAIN_CELLS.value else "")
                      if _CHAMFER.value else "off"),
          "inputs": ("Algorithm 1 noise" if _DATA.augment.value else "clean")
          + f", seed {_DATA.seed.value}"}
  out = pathlib.Path(_DATA.output.value)
  report.write_csv(out / "views.csv", rows)
  coverage = report.coverage_markdown(rows)
  resampling = {"samples": _BOOTSTRAP.value, "seed": _DATA.seed.value,
                "confidence": 0.95, "resampled": "objects"}
  atomic.write_text(out / "summary.md", report.summary_markdown(
    means, columns, info) + coverage + "\n" + report.intervals_markdown(
      intervals, empty, resampling))
  atomic.write_text(out / "summary.json", report.summary_json(
    means, columns, info, intervals, empty, resampling))
  print(report.summary_table(means))
  print(coverage)
  if not _DATA.quiet.value:
    log(f"wrote {out}/views.csv, summary.md, summary.json")
  return 0


def main(argv: list[str]) -> int:
  """Runs the command (absl main); returns the exit status."""
  del argv  # no positional arguments (the builder checks)
  return evaluate()


def run(argv: list[str]) -> None:
  """Entry point used by `jaxsc.cli.main`."""
  COMMAND.run(main, argv)


if __name__ == "__main__":
  run([COMMAND.program] + sys.argv[1:])
