"""Tests of `jaxsc evaluate` and `jaxsc sweep`, run in-process."""

import csv
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(__file__)))

import completion_helpers  # noqa: E402

from jaxsc.cli import evaluate, main, sweep  # noqa: E402
from jaxsc.completion import model as model_lib  # noqa: E402

FAST = ["--resolution=32", "--chamfer_samples=2000", "--batch_size=2",
        "--uncertain_cells=24", "--bootstrap=200", "--quiet"]


@pytest.fixture(scope="module")
def root(small_dataset):
  return small_dataset


@pytest.fixture(scope="module")
def models(tmp_path_factory):
  folder = tmp_path_factory.mktemp("models")
  meta = {"num_points": 256}
  return {
    "trinary": completion_helpers.write_random_model(
      folder / "tri.npz", completion_helpers.tiny_config(3), metadata=meta),
    "binary": completion_helpers.write_random_model(
      folder / "bin.npz", completion_helpers.tiny_config(1), seed=3,
      metadata=meta)}


def _run(module, *args):
  return completion_helpers.run_command(
    module.run, f"jaxsc {module.__name__.rsplit('.', 1)[-1]}", *args)


def _read_csv(path):
  with open(path, newline="") as f:
    return list(csv.DictReader(f))


def test_evaluate_fills_one_column_per_model_and_method(root, models,
                                                        tmp_path, capsys):
  out = tmp_path / "eval"
  code = _run(evaluate, f"--model={models['trinary']}", "--method=trinary",
              f"--model={models['binary']}", "--method=gradient",
              f"--dataset={root}", "--protocol=view", "--split=test",
              f"--output={out}", "--max_views", 2, *FAST)
  assert code == 0
  rows = _read_csv(out / "views.csv")
  assert [r["column"] for r in rows] == ["trinary"] * 2 + ["gradient"] * 2
  assert {r["method"] for r in rows} == {"trinary", "gradient"}
  assert all(float(r["occupied/faces"]) >= 0 for r in rows)
  summary = json.loads((out / "summary.json").read_text())
  assert list(summary["columns"]) == ["trinary", "gradient"]
  column = summary["columns"]["gradient"]
  assert column["views"] == 2 and column["threshold"] == 0.5
  values = [float(r["considered/ger"]) for r in rows
            if r["column"] == "gradient"]
  assert column["metrics"]["considered/ger"] == pytest.approx(
    np.mean(values))
  chamfer = [float(r["occupied/chamfer_l1"]) for r in rows
             if r["column"] == "trinary"]
  markdown = (out / "summary.md").read_text()
  printed = capsys.readouterr().out
  for text in (markdown, printed):
    assert "trinary" in text and "gradient" in text and "GCR" in text
  if np.isfinite(chamfer).any():
    cd = 100 * np.nanmean(chamfer)
    assert f"{cd:.2f}" in printed
  assert "split: test" in markdown and "32^3" in markdown
  assert not list(out.glob(".*tmp"))
  _check_intervals_and_empty(out, rows, summary, markdown)
  _check_quality_table_reads(out, tmp_path)


def _check_intervals_and_empty(out, rows, summary, markdown):
  """Every figure's interval in summary.json and .md; empty counts."""
  assert summary["bootstrap"] == {"samples": 200, "seed": 0,
                                  "confidence": 0.95,
                                  "resampled": "objects"}
  for name, column in summary["columns"].items():
    mine = [r for r in rows if r["column"] == name]
    intervals = column["intervals"]
    for key in ("occupied/iou", "uncertain/iou", "considered/gcr",
                "occupied/chamfer_l1", "uncertain/chamfer_l1"):
      assert key in intervals
    iou = intervals["occupied/iou"]
    assert iou["mean"] == pytest.approx(column["metrics"]["occupied/iou"])
    assert iou["lo"] <= iou["mean"] <= iou["hi"] and iou["views"] == 2
    # The uncertain CD is defined on views with a true region only.
    truly = [r for r in mine if int(r["num_uncertain"]) > 0]
    values = [float(r["uncertain/chamfer_l1"]) for r in mine]
    assert np.isfinite(values).sum() <= len(truly)
    assert intervals["uncertain/chamfer_l1"]["views"] == (
      np.isfinite(values).sum())
    empty = column["empty_predictions"]
    assert empty["views"] == 2 and empty["truly_uncertain"] == len(truly)
    assert empty["uncertain_points"] == sum(
      int(r["num_predicted_uncertain"]) == 0 for r in mine)
    assert empty["occupied_mesh"] == sum(
      float(r["occupied/faces"]) == 0 for r in mine)
  mean = 100 * summary["columns"]["trinary"]["intervals"]["occupied/iou"][
    "mean"]
  assert f"| occupied region: IoU | {mean:.2f} [" in markdown
  assert "bootstrap intervals (200 resamples" in markdown
  assert "Views with an empty prediction" in markdown


def _check_quality_table_reads(out, tmp_path):
  """experiments/quality_table.py still reads the evaluation's files."""
  script = (pathlib.Path(__file__).parents[2] / "experiments"
            / "quality_table.py")
  table = tmp_path / "quality.md"
  subprocess.run([sys.executable, str(script), f"--eval=test={out}",
                  f"--output={table}"], check=True)
  text = table.read_text()
  assert "| test | trinary |" in text and "| test | gradient |" in text
  assert json.loads(table.with_suffix(".json").read_text())["test"][
    "trinary"]["groups"]["all"]["views"] == 2


def test_evaluate_point_metrics_only(root, models, tmp_path):
  out = tmp_path / "points"
  code = _run(evaluate, f"--model={models['trinary']}", f"--dataset={root}",
              f"--output={out}", "--nochamfer", "--threshold=0.4",
              "--uncertain_threshold=0.3", *FAST)
  assert code == 0
  rows = _read_csv(out / "views.csv")
  assert len(rows) == 2 and rows[0]["occupied/chamfer_l1"] == "nan"
  assert rows[0]["uncertain/chamfer_l1"] == "nan"
  assert {r["threshold"] for r in rows} == {"0.4"}
  # --views=hidden keeps them all here (every view hides the handle).
  hidden = _run(evaluate, f"--model={models['trinary']}", f"--dataset={root}",
                f"--output={out}", "--nochamfer", "--views=hidden", *FAST)
  assert hidden == 0 and len(_read_csv(out / "views.csv")) == 2
  summary = json.loads((out / "summary.json").read_text())
  assert "hidden distribution" in summary["info"]["views"]
  # --bootstrap=0: the means alone; meshes not extracted are not empty.
  off = _run(evaluate, f"--model={models['trinary']}", f"--dataset={root}",
             f"--output={out}", "--nochamfer", *FAST, "--bootstrap=0")
  assert off == 0
  summary = json.loads((out / "summary.json").read_text())
  column = summary["columns"]["trinary"]
  assert column["intervals"]["occupied/iou"]["lo"] is None
  assert column["empty_predictions"]["occupied_mesh"] == 0
  assert "bootstrap off" in (out / "summary.md").read_text()


def test_evaluate_reads_the_named_operating_point(root, tmp_path):
  points = {"iou": {"threshold": 0.5, "uncertain_threshold": 0.2},
            "safe": {"threshold": 0.6, "uncertain_threshold": 0.05}}
  model = completion_helpers.write_random_model(
    tmp_path / "tri.npz", completion_helpers.tiny_config(3),
    metadata={"num_points": 256, "operating_points": points})
  common = [f"--model={model}", f"--dataset={root}", "--nochamfer",
            "--max_views=1", *FAST]
  for point, expected in (("safe", "0.6"), ("iou", "0.5"), (None, "0.6")):
    out = tmp_path / f"eval_{point}"
    flags = [f"--operating_point={point}"] if point else []
    assert _run(evaluate, *common, *flags, f"--output={out}") == 0
    assert {r["threshold"] for r in _read_csv(out / "views.csv")} == {
      expected}
    column = json.loads((out / "summary.json").read_text())["columns"]
    assert column["trinary"]["operating_point"] == (point or "safe")
  # A model tuned before operating points has no safe pair: exit 1.
  old = completion_helpers.write_random_model(
    tmp_path / "old.npz", completion_helpers.tiny_config(3),
    metadata={"num_points": 256})
  assert _run(evaluate, f"--model={old}", f"--dataset={root}",
              "--operating_point=safe", f"--output={tmp_path / 'x'}",
              *FAST) == 1


def test_evaluate_errors(root, models, tmp_path):
  common = [f"--dataset={root}", f"--output={tmp_path / 'o'}", *FAST]
  trinary = f"--model={models['trinary']}"
  # Usage errors: unpaired methods, no output, no model, bad values.
  assert _run(evaluate, trinary, "--method=trinary", "--method=vae",
              *common) == 2
  assert _run(evaluate, trinary, f"--dataset={root}") == 2
  assert _run(evaluate, *common) == 2
  assert _run(evaluate, trinary, "--max_views=0", *common) == 2
  assert _run(evaluate, trinary, "--method=banana", *common) == 2
  assert _run(evaluate, trinary, *common, "--uncertain_cells=2") == 2
  assert _run(evaluate, trinary, *common, "--bootstrap=-1") == 2
  # Unreadable inputs: exit 1.
  assert _run(evaluate, f"--model={tmp_path / 'none.npz'}", *common) == 1
  assert _run(evaluate, trinary, "--method=gradient", *common) == 1
  assert _run(evaluate, trinary, f"--dataset={tmp_path}",
              f"--output={tmp_path / 'o'}") == 1
  # Two objects: the novel-instance test split is empty.
  assert _run(evaluate, trinary, "--protocol=instance", *common) == 1
  # Every view of this dataset hides the handle: none is uniform.
  assert _run(evaluate, trinary, "--views=uniform", *common) == 1
  assert _run(evaluate, trinary, "--views=sideways", *common) == 2
  assert not (tmp_path / "o").exists()


def test_sweep_writes_the_curves_and_the_model(root, models, tmp_path,
                                               capsys):
  # The evaluate tests' model, so its compiled functions are reused; only
  # its thresholds change.
  model = models["binary"]
  out = tmp_path / "sweep"
  code = _run(sweep, f"--model={model}", f"--dataset={root}", "--split=val",
              f"--output={out}", "--taus=0.3,0.5,0.7", "--taus_u=0.05,0.2",
              "--max_queries=1000", "--batch_size=2", "--write_model",
              "--quiet")
  assert code == 0
  rows = _read_csv(out / "sweep.csv")
  assert len(rows) == 6
  assert {float(r["tau"]) for r in rows} == {0.3, 0.5, 0.7}
  assert (out / "sweep.png").stat().st_size > 1000
  for of in ("logit", "prob"):
    assert len(_read_csv(out / f"sweep_gradient_of_{of}.csv")) == 6
  best = json.loads((out / "sweep.json").read_text())
  stored = json.loads(model.with_suffix(".json").read_text())
  assert stored["threshold"] == best["threshold"]
  assert stored["gradient_of"] == best["gradient_of"]
  assert stored["num_points"] == 256
  # The stored tau maximises the occupied IoU of the CSV.
  top = max(rows, key=lambda r: float(r["occupied_iou"]))
  assert float(top["tau"]) == best["threshold"]
  printed = capsys.readouterr().out
  assert f"best: threshold {best['threshold']:.3g}" in printed
  assert "gradient_of" in printed


def test_sweep_errors(root, models, tmp_path):
  common = [f"--model={models['binary']}", f"--dataset={root}",
            f"--output={tmp_path / 's'}", "--quiet"]
  assert _run(sweep, *common, "--taus=0.5,0.3") == 2
  assert _run(sweep, *common, "--taus=0.5,x") == 2
  assert _run(sweep, *common[1:]) == 2
  assert _run(sweep, *common, "--method=trinary") == 1
  assert not (tmp_path / "s").exists()


def test_commands_are_dispatched(capsys):
  for name in ("evaluate", "sweep"):
    with pytest.raises(SystemExit) as exit_:
      main.run(["jaxsc", name, "--help"])
    assert exit_.value.code == 0
    assert f"jaxsc {name}" in capsys.readouterr().out


def test_sweep_refuses_to_rewrite_the_installed_models(root, tmp_path,
                                                       capsys):
  sidecar = model_lib.ASSET_DIR / "trinary.json"
  before = sidecar.read_bytes()
  code = _run(sweep, "--model=trinary", f"--dataset={root}", "--split=val",
              f"--output={tmp_path / 'out'}", "--write_model")
  assert code == 2
  err = capsys.readouterr().err
  assert "installed package" in err and "Traceback" not in err
  assert sidecar.read_bytes() == before
