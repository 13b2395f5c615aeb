"""experiments/paper_figures.py draws each figure from real inputs."""

import json
import pathlib

import completion_helpers
import numpy as np
import pytest
from matplotlib import image as mpimg

from jaxsc.evaluation import thresholds


@pytest.fixture(scope="module")
def figures():
  return completion_helpers.experiment_module("paper_figures")


@pytest.fixture(scope="module")
def models(random_model):
  return {"trinary": random_model(3, metadata={"num_points": 256}),
          "gradient": random_model(1, seed=1, metadata={"num_points": 256})}


def _check_png(path: pathlib.Path) -> np.ndarray:
  image = mpimg.imread(path)
  assert image.shape[0] > 200 and image.shape[1] > 200
  # Not a blank canvas: many distinct colours, far from uniform.
  assert image[..., :3].std() > 0.05
  assert len(np.unique(image[..., :3].reshape(-1, 3), axis=0)) > 50
  return image


def _sweep_folder(path: pathlib.Path) -> pathlib.Path:
  """A sweep whose json chose tau 0.3 although its CSV peaks at 0.5."""
  taus, taus_u = np.array([0.3, 0.5, 0.7]), np.array([0.05, 0.1, 0.2])
  sweep = thresholds.ThresholdSweep(
    taus, taus_u, np.array([0.4, 0.6, 0.5]),
    np.array([[0.1, 0.3, 0.2], [0.2, 0.25, 0.1], [0.05, 0.1, np.nan]]),
    0.5, 0.1)
  path.mkdir()
  thresholds.write_sweep_csv(path / "sweep.csv", sweep)
  (path / "sweep.json").write_text(json.dumps({
    "method": "trinary", "threshold": 0.3, "uncertain_threshold": 0.1,
    "occupied_iou": 0.4, "uncertain_iou": 0.3,
    "safe": {"threshold": 0.3, "uncertain_threshold": 0.05}}))
  return path


def test_sweeps_marks_the_json_choice(figures, tmp_path):
  folder = _sweep_folder(tmp_path / "sweep_trinary")
  read = thresholds.read_sweep_csv(folder / "sweep.csv")
  assert (read.best_tau, read.best_tau_u) == (0.5, 0.1)
  np.testing.assert_allclose(read.uncertain_iou[2, :2], [0.05, 0.1])
  assert np.isnan(read.uncertain_iou[2, 2])
  out = figures.run(["sweeps", f"--sweep=trinary={folder}",
                     f"--sweep=gradient={folder}", f"--output={tmp_path}"])
  assert out == tmp_path / "sweeps.png"
  _check_png(out)
  fig = figures.sweeps_figure([("trinary", folder)])
  ax = fig.axes[0]
  verticals = {(line.get_color(), line.get_linestyle()):
               float(line.get_xdata()[0]) for line in ax.lines[2:]}
  assert verticals == {("tab:blue", ":"): 0.3, ("tab:red", ":"): 0.1,
                       ("tab:blue", "--"): 0.3, ("tab:red", "--"): 0.05}
  # The uncertain curve is the row of the chosen tau, not of the best.
  np.testing.assert_allclose(ax.lines[1].get_ydata(), [10, 30, 20])


def test_sweeps_rejects_a_folder_without_a_sweep(figures, tmp_path):
  with pytest.raises(SystemExit):
    figures.run(["sweeps", f"--sweep=trinary={tmp_path}"])
  (tmp_path / "sweep.csv").write_text("tau,iou\n0.5,0.1\n")
  with pytest.raises(ValueError, match="sweep.csv: not a sweep CSV"):
    thresholds.read_sweep_csv(tmp_path / "sweep.csv")


def _args(figures, kind, root, models, tmp_path, *extra):
  return figures.parser().parse_args([
    kind, f"--dataset={root}", "--protocol=view", "--split=test",
    f"--model={models['trinary']}", "--method=trinary",
    f"--model={models['gradient']}", "--method=gradient",
    "--truth_cells=16", f"--output={tmp_path}", *extra])


def test_slice_cuts_through_the_handle(figures, small_dataset, models,
                                       tmp_path):
  args = _args(figures, "slice", small_dataset, models, tmp_path,
               "--slice_resolution=40", "--band=0.01")
  fig, drawn = figures.slice_figure(args, figures._models(args))
  _check_png(figures._save(fig, tmp_path / "slice.png"))
  assert len(fig.axes) == 4  # two panels and their colour bars
  plane = drawn["plane"]
  st, distance = plane.coords(drawn["handle"])
  # The plane passes through the handle (its points on both sides), on
  # the side it calls positive s, and is vertical.
  assert distance.min() < 0 < distance.max()
  assert np.median(st[:, 0]) > 0
  assert abs(plane.v[2]) > 0.99 and abs(plane.u[2]) < 1e-9
  # The true uncertain region crosses the slice, next to the handle.
  region = drawn["region"] > 0.5
  assert region.any()
  points, _ = plane.grid(40)
  assert np.median(plane.coords(points[region])[0][:, 0]) > 0
  assert len(drawn["near"])


def test_qualitative_grid(figures, small_dataset, models, tmp_path):
  args = _args(figures, "qualitative", small_dataset, models, tmp_path,
               "--rows=2", "--resolution=32")
  fig, shown = figures.qualitative_figure(args, figures._models(args))
  image = _check_png(figures._save(fig, tmp_path / "qualitative.png"))
  assert image.shape[1] > image.shape[0]  # 4 columns, 2 rows
  assert len(fig.axes) == 2 * 4 and len(set(shown)) == 2
  # Two objects: the first view of each kind-matching object.
  from jaxsc.data import dataset as dataset_lib
  ds = dataset_lib.Dataset(small_dataset)
  assert len({ds.view(v).object_index for v in shown}) == 2
