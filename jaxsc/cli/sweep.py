r"""`jaxsc sweep`: tune a model's thresholds on a validation split.

  jaxsc sweep --model=runs/trinary/model_best.npz --dataset=data/mugs \
      --split=val --output=sweep/ --write_model

Runs the model once over the split's views and scores the IoU of the
occupied region at each tau and of the uncertain region at each
(tau, tau_u), at the labelled query points, as the paper tunes both on
validation views (its Fig. "hyper"): tau maximises the occupied IoU, then
tau_u the uncertain IoU at that tau. For the gradient method the gradient of
the logit (official code) and of the probability (paper) are both swept and
the better kept. It also picks the `safe` pair: at the tuned tau, of all
tau_u whose mean recall of hidden handles (the share of a hidden handle's
volume inside the predicted occupied or uncertain region, on views whose
handle the camera does not see) reaches --safe_recall with
--safe_confidence (the mean's one-sided bootstrap lower bound must reach
it: a validation split has few hidden-handle views, and a mean that just
meets the target misses it on new views about half the time; 0 compares
the mean itself), the one with the least uncertain volume, else the one
of highest bound (stored with
"met": false); tau stays, because a lower tau covers handles only by
swelling the whole mesh. Datasets without stored handles (mesh
directories) have none.

Writes OUT/sweep.csv (tau, tau_u, occupied_iou, uncertain_iou), OUT/sweep.png
(IoU against threshold), OUT/sweep.json (the best pair), for the gradient
method also OUT/sweep_gradient_of_{logit,prob}.csv, and prints both
pairs. --write_model stores them in the model's sidecar `<model>.json`
(threshold, uncertain_threshold: the iou pair; operating_points: iou and
safe; gradient_of), which `jaxsc.load_model`, `jaxsc complete
--operating_point` and `jaxsc evaluate` read.

Exit status: 0 on success, 1 if the model or the dataset cannot be read, 2
for a usage error.
"""

from __future__ import annotations

import itertools
import json
import math
import pathlib
import sys

from absl import app

from jaxsc.cli import command
from jaxsc.completion import methods

COMMAND = command.Command("sweep", __doc__, quiet="errors and the result")
_define = COMMAND.define
_DATA = command.define_split_flags(COMMAND, split="val")
_MODEL = _define("string", "model", None,
                 "model .npz file (or a committed model name)",
                 required=True)
_METHOD = _define("enum", "method", None, "method; default the model's own",
                  enum_values=list(methods.METHODS))
_MAX_QUERIES = _define("integer", "max_queries", 20_000,
                       "labelled query points per view (a random subset); "
                       "0 for all", lower_bound=0)
_TAUS = _define("list", "taus", None,
                "occupancy thresholds, comma-separated; default "
                "0.05,0.10,...,0.95")
_TAUS_U = _define("list", "taus_u", None,
                  "uncertainty thresholds, comma-separated; default per "
                  "method (trinary 0.0005..0.03 and as --taus; gradient "
                  "0.005..0.4; dropout and vae 0.01..0.4)")
_WRITE_MODEL = _define("bool", "write_model", False,
                       "store the iou and safe pairs in the model's "
                       "<model>.json")
_SAFE_RECALL = _define("float", "safe_recall", 0.95,
                       "hidden-handle recall the safe pair must reach",
                       lower_bound=0.0, upper_bound=1.0)
_SAFE_CONFIDENCE = _define(
  "float", "safe_confidence", 0.9,
  "one-sided confidence with which the safe pair's mean recall reaches "
  "--safe_recall (bootstrap over the hidden-handle views); 0: the mean "
  "itself", lower_bound=0.0, upper_bound=0.999)
_SAFE_RESAMPLE = _define(
  "enum", "safe_resample", "objects",
  "what the safe pair's bootstrap resamples: whole objects (the views of "
  "one object share its handle, so their recalls are not independent) or "
  "single views (the bound of sidecars written before 2026-12-21)",
  enum_values=["objects", "views"])
_SAFE_BY_KIND = _define(
  "bool", "safe_by_kind", True,
  "weigh the hidden-handle views' shape kinds (mug, jug, ...) by their "
  "share of the dataset's training objects in the safe pair's recall, not "
  "by the share the split happens to have")


def parse_thresholds(values: list[str] | None, name: str
                     ) -> tuple[float, ...] | None:
  """A threshold list flag as increasing probabilities."""
  if values is None:
    return None
  try:
    out = tuple(float(v) for v in values)
  except ValueError:
    raise app.UsageError(f"--{name}: not numbers: {values}") from None
  if not out or not all(0.0 < v < 1.0 for v in out) or any(
      b <= a for a, b in itertools.pairwise(out)):
    raise app.UsageError(f"--{name}: need increasing thresholds in (0, 1), "
                         f"got {values}")
  return out


def _percent(value: float) -> str:
  return "-" if math.isnan(value) else f"{100 * value:.2f} %"


def report(result) -> dict:
  """The best pair and its IoUs, per `gradient_of` variant too."""
  from jaxsc.evaluation import report as report_lib
  from jaxsc.evaluation import sweeps

  finite = report_lib.finite_or_none
  tau, tau_u = result.best
  out = {"method": result.method, "views": result.num_views,
         "threshold": tau, "uncertain_threshold": finite(tau_u),
         "occupied_iou": finite(result.occupied_iou),
         "uncertain_iou": finite(result.uncertain_iou)}
  if result.safe is not None:
    out["safe"] = result.safe.to_json()
  if result.gradient_of is not None:
    out["gradient_of"] = result.gradient_of
    out["uncertain_iou_by_gradient_of"] = {
      of: finite(sweeps.best_uncertain_iou(s))
      for of, s in result.sweeps.items()}
  return out


def sweep() -> int:
  """Runs the command; returns the exit status."""
  taus = parse_thresholds(_TAUS.value, "taus")
  taus_u = parse_thresholds(_TAUS_U.value, "taus_u")
  from tqdm import tqdm

  from jaxsc import atomic, completion
  from jaxsc.data.dataset import DatasetError
  from jaxsc.evaluation import sweeps, thresholds
  from jaxsc.io.errors import InputError

  def log(text):
    print(text, file=sys.stderr)

  try:
    model = completion.load_model(_MODEL.value)
    method = model.settings(method=_METHOD.value).method
  except InputError as err:
    log(f"error: {err}")
    return 1
  from jaxsc.completion import model as model_lib

  if _WRITE_MODEL.value and model.path.parent == model_lib.ASSET_DIR.resolve():
    # Writing there would change every user's defaults of this install.
    raise app.UsageError(
      f"--write_model: {model.path} is a model of the installed package; "
      f"copy it (and its .json) elsewhere and sweep the copy")
  found = command.split_views(_DATA, log)
  if found is None:
    return 1
  protocol, total, views = found
  passes = len(methods.get(method).variants)
  if not _DATA.quiet.value:
    log(f"sweeping {model.id} ({method}) on {views} of {total} "
        f"{protocol} {_DATA.split.value} views")
  with tqdm(total=views * passes, unit="view", file=sys.stderr,
            disable=_DATA.quiet.value) as bar:
    try:
      result = sweeps.sweep_split(
        model, _DATA.dataset.value, method=method, taus=taus, taus_u=taus_u,
        protocol=protocol, split=_DATA.split.value,
        max_views=_DATA.max_views.value,
        max_queries=_MAX_QUERIES.value or None,
        batch_size=_DATA.batch_size.value, augment=_DATA.augment.value,
        seed=_DATA.seed.value, target=_SAFE_RECALL.value,
        confidence=_SAFE_CONFIDENCE.value,
        by_object=_SAFE_RESAMPLE.value == "objects",
        by_kind=_SAFE_BY_KIND.value,
        **_DATA.selection(), progress=bar.update)
    except DatasetError as err:
      log(f"error: --dataset: {err}")
      return 1
    except ValueError as err:
      # The flags were checked before the run: this is the data's or the
      # model's problem, not a usage error.
      log(f"error: {err}")
      return 1
  out = pathlib.Path(_DATA.output.value)
  thresholds.write_sweep_csv(out / "sweep.csv", result.sweep)
  thresholds.plot_sweep(out / "sweep.png", result.sweep)
  if result.gradient_of is not None:
    for of, variant in result.sweeps.items():
      thresholds.write_sweep_csv(out / f"sweep_gradient_of_{of}.csv",
                                 variant)
  summary = report(result)
  # The path as given: an absolute one would name this machine's folders
  # in committed model files.
  tuned_on = {"dataset": _DATA.dataset.value,
              "protocol": protocol, "split": _DATA.split.value,
              "view_distribution": _DATA.views.value,
              "objects": _DATA.objects.value}
  atomic.write_text(out / "sweep.json", json.dumps(
    {**summary, **tuned_on, "model": model.id}, indent=1) + "\n")
  tau, tau_u = result.best
  print(f"best: threshold {tau:.3g} (occupied IoU "
        f"{_percent(result.occupied_iou)}), uncertain_threshold "
        f"{tau_u:.3g} (uncertain IoU {_percent(result.uncertain_iou)})")
  if result.gradient_of is not None:
    by = summary["uncertain_iou_by_gradient_of"]
    print("gradient of " + ", ".join(
      f"{of}: uncertain IoU {_percent(math.nan if v is None else v)}"
      for of, v in by.items()) + f" -> gradient_of {result.gradient_of}")
  if result.safe is not None:
    safe = result.safe
    print(f"safe: threshold {safe.threshold:.3g}, uncertain_threshold "
          f"{safe.uncertain_threshold:.3g} (hidden-handle recall "
          f"{_percent(safe.handle_recall)} on {safe.num_views} views"
          + (f" of {safe.num_objects} objects" if safe.num_objects else "")
          + (f", lower bound {_percent(safe.recall_bound)} at "
             f"{safe.confidence:.0%} resampling {safe.resampled}"
             if safe.confidence else "")
          + (", kinds weighed " + ", ".join(
            f"{k} {w:.0%}" for k, w in safe.kind_weights.items())
             if safe.kind_weights else "")
          + f", uncertain volume {safe.volume_ratio:.1f}x the handle's"
          + ("" if safe.met else f"; target {_percent(safe.target)} not "
             "reached") + ")")
  if _WRITE_MODEL.value:
    try:
      path = sweeps.store_thresholds(model, result, tuned_on)
    except OSError as err:
      log(f"error: cannot write {model.path.with_suffix('.json')} ({err})")
      return 1
    if not _DATA.quiet.value:
      log(f"stored in {path}")
  if not _DATA.quiet.value:
    log(f"wrote {out}/sweep.csv, sweep.png, sweep.json")
  return 0


def main(argv: list[str]) -> int:
  """Runs the command (absl main); returns the exit status."""
  del argv  # no positional arguments (the builder checks)
  return sweep()


def run(argv: list[str]) -> None:
  """Entry point used by `jaxsc.cli.main`."""
  COMMAND.run(main, argv)


if __name__ == "__main__":
  run([COMMAND.program] + sys.argv[1:])
