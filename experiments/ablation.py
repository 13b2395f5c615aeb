"""Equal-wall-time ablation of CPU-sized architectures on the vessel family.

  python experiments/ablation.py train --data=data/vessels --runs=runs/ab \
      --minutes=60
  python experiments/ablation.py report --data=data/vessels \
      --stress=data/vessels_stress --runs=runs/ab --output=docs/ablation.md

`train` starts every candidate of `jaxsc.configs.cpu_vessels` at once, each
single-threaded (so they share the cores equally), and stops them all after
`--minutes` of wall time. `report` reads each run's validation log up to
that time and scores its best export on the validation split and on the
stress split (objects from outside the training ranges), per shape kind
and handle visibility, and writes a markdown table and a JSON beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

_SINGLE_THREAD = ("--xla_cpu_multi_thread_eigen=false "
                  "intra_op_parallelism_threads=1")
_KEYS = ("occupied/iou", "uncertain/iou", "handle/recall",
         "handle/volume_ratio")


def train(args) -> None:
  """Runs every candidate at once for `--minutes`, then stops them."""
  from jaxsc.configs import cpu_vessels

  runs = pathlib.Path(args.runs)
  runs.mkdir(parents=True, exist_ok=True)
  env = dict(os.environ, XLA_FLAGS=_SINGLE_THREAD)
  procs = {}
  for name in cpu_vessels.CANDIDATES:
    log = open(runs / f"{name}.log", "a")  # noqa: SIM115
    procs[name] = subprocess.Popen(
      [sys.executable, __file__, "one", f"--candidate={name}",
       f"--runs={runs}", f"--data={args.data}"],
      stdout=log, stderr=subprocess.STDOUT, env=env)
  start = time.time()
  (runs / "started.json").write_text(json.dumps(
    {"start": start, "minutes": args.minutes}))
  while time.time() - start < 60 * args.minutes:
    if all(p.poll() is not None for p in procs.values()):
      break
    time.sleep(10)
  for p in procs.values():
    if p.poll() is None:
      p.send_signal(signal.SIGTERM)
  for p in procs.values():
    p.wait()


def one(args) -> None:
  """Trains one candidate (what `train` starts per candidate)."""
  from jaxsc.train import config as config_lib
  from jaxsc.train import loop

  config = config_lib.load_config(
    f"cpu_vessels:candidate={args.candidate}",
    {"data.directory": str(pathlib.Path(args.data).resolve())})
  loop.train_and_evaluate(config, str(pathlib.Path(args.runs)
                                      / args.candidate))


def _records(path: pathlib.Path, split: str, until: float) -> list[dict]:
  out = []
  for line in path.read_text().splitlines():
    try:
      record = json.loads(line)
    except json.JSONDecodeError:
      continue
    if record.get("split") == split and record["time"] <= until:
      out.append(record)
  return out


def report(args) -> None:
  """Scores each candidate's best export; writes markdown and JSON."""
  from jaxsc import completion
  from jaxsc.configs import cpu_vessels
  from jaxsc.evaluation import report as report_lib
  from jaxsc.evaluation import views
  from jaxsc.train.state import num_params

  runs = pathlib.Path(args.runs)
  started = json.loads((runs / "started.json").read_text())
  until = started["start"] + 60 * started["minutes"]
  results = {}
  for name in cpu_vessels.CANDIDATES:
    work = runs / name
    val_log = _records(work / "metrics.jsonl", "val", until)
    train_log = _records(work / "metrics.jsonl", "train", until)
    model = completion.load_model(work / "model_best.npz")
    scored = {}
    # The stress objects are never trained on: any of their views will
    # do, and the novel-view train split spreads over all of them.
    for split_name, root, protocol, split in (
        ("val", args.data, "instance", "val"),
        ("stress", args.stress, "view", "train")):
      rows = views.evaluate_views(
        model, root, protocol=protocol, split=split, chamfer=False,
        max_views=args.max_views, batch_size=4)
      scored[split_name] = {"all": views.mean_view_metrics(rows)
                            | {"views": len(rows)},
                            "kind": report_lib.grouped_means(rows, "kind"),
                            "handle_view": report_lib.grouped_means(
                              rows, "handle_view")}
    results[name] = {
      "params": num_params(model.params),
      "steps": max((r["step"] for r in train_log), default=0),
      "val_curve": [(r["step"], round(r["time"] - started["start"]),
                     r.get("iou_occupied")) for r in val_log],
      **scored}
  pathlib.Path(args.output).with_suffix(".json").write_text(
    json.dumps(results, indent=1, default=float) + "\n")
  pathlib.Path(args.output).write_text(_markdown(results, started, args))


def _pct(value) -> str:
  return "-" if value is None or value != value else f"{100 * value:.1f}"


def _markdown(results, started, args) -> str:
  lines = ["# Architecture ablation on the vessel family", "",
           f"Equal wall time: {started['minutes']} minutes per candidate, "
           "all at once, single-threaded each on the 2-core CPU; "
           "`python experiments/ablation.py train` then `report` "
           f"(`--max_views={args.max_views}`). Thresholds tau = 0.5, "
           "tau_u = 0.2 (untuned). Metrics in percent; volume ratio = "
           "predicted uncertain volume / true handle volume.", "",
           "| candidate | params | steps | split | occ IoU | unc IoU | "
           "hidden-handle recall | volume ratio (hidden) | "
           "visible-handle recall |",
           "|---|---|---|---|---|---|---|---|---|"]
  for name, r in results.items():
    for split in ("val", "stress"):
      hv = r[split]["handle_view"]
      hidden, visible = hv.get("hidden", {}), hv.get("visible", {})
      lines.append(
        f"| {name} | {r['params']:,} | {r['steps']:,} | {split} | "
        f"{_pct(r[split]['all'].get('occupied/iou'))} | "
        f"{_pct(r[split]['all'].get('uncertain/iou'))} | "
        f"{_pct(hidden.get('handle/recall'))} | "
        f"{hidden.get('handle/volume_ratio', float('nan')):.1f} | "
        f"{_pct(visible.get('handle/recall'))} |")
  lines += ["", "Occupied IoU per shape kind (val / stress):", "",
            "| candidate | " + " | ".join(
              sorted({k for r in results.values() for s in ("val", "stress")
                      for k in r[s]["kind"]})) + " |"]
  kinds = sorted({k for r in results.values() for s in ("val", "stress")
                  for k in r[s]["kind"]})
  lines.append("|---|" + "---|" * len(kinds))
  for name, r in results.items():
    cells = [f"{_pct(r['val']['kind'].get(k, {}).get('occupied/iou'))} / "
             f"{_pct(r['stress']['kind'].get(k, {}).get('occupied/iou'))}"
             for k in kinds]
    lines.append(f"| {name} | " + " | ".join(cells) + " |")
  lines += ["", "Validation curves (step, seconds, occupied IoU) are in the "
            "JSON beside this file.", ""]
  return "\n".join(lines)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("command", choices=("train", "one", "report"))
  parser.add_argument("--candidate")
  parser.add_argument("--data", required=True)
  parser.add_argument("--stress")
  parser.add_argument("--runs", required=True)
  parser.add_argument("--minutes", type=float, default=60.0)
  parser.add_argument("--max_views", type=int, default=120)
  parser.add_argument("--output", default="docs/ablation.md")
  args = parser.parse_args()
  {"train": train, "one": one, "report": report}[args.command](args)


if __name__ == "__main__":
  main()
