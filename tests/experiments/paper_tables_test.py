"""experiments/paper_tables.py: the claims it checks and the tables it
writes, on hand-made evaluation summaries."""

import json

import completion_helpers
import pytest


@pytest.fixture(scope="module")
def tables():
  return completion_helpers.experiment_module("paper_tables")


def _interval(mean, half=0.01, views=10):
  return {"mean": mean, "lo": mean - half, "hi": mean + half,
          "views": views}


def _summary(occupied, uncertain, half=0.01):
  """Four columns with the given occupied and uncertain IoUs."""
  columns = {}
  for method, occ, unc in zip(("trinary", "gradient", "dropout", "vae"),
                              occupied, uncertain, strict=True):
    columns[method] = {
      "threshold": 0.5, "uncertain_threshold": 0.5, "operating_point": "iou",
      "intervals": {"occupied/iou": _interval(occ, half),
                    "uncertain/iou": _interval(unc, half),
                    "ignored/gcr": _interval(0.3), "considered/gcr":
                    _interval(0.2)},
      "empty_predictions": {"views": 10, "uncertain_mesh": 1}}
  return {"info": {"protocol": "novel_instance", "split": "test",
                   "views": "10 of 10", "dataset": "d", "inputs": "clean",
                   "mesh grid": "64^3", "chamfer": "off"},
          "columns": columns}


def _claims(tables, tmp_path, summary):
  (tmp_path / "summary.json").write_text(json.dumps(summary))
  _, figures = tables.load(tmp_path)
  return {c["claim"]: c for c in tables.claims(figures)}


def test_orderings_as_the_paper_hold_clearly(tables, tmp_path):
  claims = _claims(tables, tmp_path, _summary(
    (0.70, 0.71, 0.50, 0.55), (0.20, 0.07, 0.05, 0.04)))
  best = claims["trinary segments the uncertain region best (IoU)"]
  assert best["holds"] and best["clear"]
  assert claims["the VAE beats dropout on occupied IoU"]["holds"]
  similar = [c for name, c in claims.items() if "similar" in name]
  assert similar[0]["holds"]
  # Figures the summary lacks are not claimed either way.
  cd = claims["trinary's uncertain mesh is closest (CD-L1)"]
  assert cd["holds"] is None


def test_a_broken_ordering_fails_and_overlap_is_reported(tables, tmp_path):
  # VAE below dropout by far: fails clearly; gradient vs dropout on
  # uncertain IoU within the intervals: holds, not clearly.
  claims = _claims(tables, tmp_path, _summary(
    (0.60, 0.65, 0.40, 0.30), (0.06, 0.011, 0.010, 0.005), half=0.005))
  vae = claims["the VAE beats dropout on occupied IoU"]
  assert vae["holds"] is False and vae["clear"]
  both = claims["both proposed methods beat both baselines on uncertain IoU"]
  assert both["holds"] and not both["clear"]
  similar = [c for name, c in claims.items() if "similar" in name]
  assert similar[0]["holds"] is False  # 5 points apart


def test_the_table_sets_the_papers_numbers_beside_ours(tables, tmp_path):
  summary = _summary((0.70, 0.71, 0.50, 0.55), (0.20, 0.07, 0.05, 0.04))
  (tmp_path / "summary.json").write_text(json.dumps(summary))
  loaded, figures = tables.load(tmp_path)
  text = tables.table_markdown("instance_x", loaded, figures)
  row = next(line for line in text.splitlines()
             if line.startswith("| occupied IoU"))
  assert "70.00 [69.00, 71.00] (10)" in row and "69.24 / 69.94" in row
  with pytest.raises(SystemExit, match="does not exist"):
    tables.load(tmp_path / "missing")


def test_novel_instances_harder_than_novel_views(tables, tmp_path):
  def figures(occupied, uncertain):
    folder = tmp_path / f"{occupied[0]}_{uncertain[0]}"
    folder.mkdir()
    (folder / "summary.json").write_text(json.dumps(_summary(occupied,
                                                             uncertain)))
    return tables.load(folder)[1]

  instance = figures((0.60, 0.61, 0.40, 0.30), (0.06, 0.02, 0.02, 0.01))
  view = figures((0.70, 0.72, 0.45, 0.35), (0.07, 0.02, 0.05, 0.02))
  claims = {c["claim"]: c for c in tables.protocol_claims(
    {"view_uniform": view, "instance_uniform": instance,
     "instance_ours": instance})}
  # Only the view set measured under both protocols is claimed.
  assert len(claims) == 2 and all("uniform" in name for name in claims)
  occupied = claims["novel instances are harder than novel views (occupied "
                    "IoU of every method, uniform views)"]
  assert occupied["holds"] and occupied["clear"]
  # The gradient rule's uncertain IoU is the same under both: fails.
  uncertain = claims["novel instances are harder than novel views "
                     "(uncertain IoU of every method, uniform views)"]
  assert uncertain["holds"] is False and not uncertain["clear"]


def _write(folder, summary, csv_rows=None):
  folder.mkdir()
  (folder / "summary.json").write_text(json.dumps(summary))
  if csv_rows is not None:
    keys = list(csv_rows[0])
    lines = [",".join(keys)] + [",".join(str(r[k]) for k in keys)
                                for r in csv_rows]
    (folder / "views.csv").write_text("\n".join(lines) + "\n")
  return folder


def test_folders_merge_and_old_intervals_resample_objects(tables, tmp_path):
  # The new folder re-evaluated two methods; the old one holds all four,
  # with intervals over single views, and its views.csv.
  new = _summary((0.70, 0.71, 0.0, 0.0), (0.20, 0.07, 0.0, 0.0))
  for method in ("dropout", "vae"):
    del new["columns"][method]
  new["bootstrap"] = {"samples": 200, "seed": 0, "resampled": "objects"}
  old = _summary((0.60, 0.61, 0.50, 0.55), (0.10, 0.05, 0.05, 0.04))
  old["bootstrap"] = {"samples": 200, "seed": 0}
  rows = [{"column": method, "object": view // 2,
           "occupied/iou": 0.4 + 0.1 * view, "uncertain/iou": "nan"}
          for method in ("trinary", "gradient", "dropout", "vae")
          for view in range(4)]
  summary, figures = tables.load(_write(tmp_path / "new", new),
                                 _write(tmp_path / "old", old, rows))
  # The new folder's columns win; the old one gives the other two.
  assert figures["trinary"]["occupied/iou"]["mean"] == pytest.approx(70)
  dropout = figures["dropout"]["occupied/iou"]
  # Drawn again from views.csv: its mean, two objects of two views each.
  assert dropout["mean"] == pytest.approx(55.0)
  assert dropout["views"] == 4
  assert 40 < dropout["lo"] < 55 < dropout["hi"] < 70
  assert figures["dropout"]["uncertain/iou"] is None  # no defined view
  text = tables.table_markdown("instance_x", summary, figures)
  assert "resampling objects" in text
  other = _summary((0.6,) * 4, (0.1,) * 4)
  other["info"]["views"] = "9 of 10"
  with pytest.raises(SystemExit, match="different views"):
    tables.load(tmp_path / "new", _write(tmp_path / "other", other))
