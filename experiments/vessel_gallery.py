"""Draws procedural vessels (jaxsc.shapes.vessels) into docs/vessels.png.

  python experiments/vessel_gallery.py [--output=docs/vessels.png]

Four rows of six train-split vessels (seeds 0-23) and one row of six
stress-split vessels (seeds 0-5), each titled with its kind, handle style
and metric size.
"""

from __future__ import annotations

import argparse

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxsc.cli.views import _draw_mesh, _equal_axes
from jaxsc.shapes import vessels

_COLS = 6


def _title(shape) -> str:
  p = shape.params
  handle = "" if p["handle"] == "none" else f", {p['handle']}"
  return (f"{p['kind']} {p['seed']}{handle}\n"
          f"{100 * p['size_m']:.0f} cm, h/d {p['height'] / 2 / p['radius']:.2f}"
          f", wall {100 * p['wall'] / 2 / p['radius']:.1f}%")


def write_gallery(path: str, train: int = 24, stress: int = _COLS) -> None:
  """Draws `train` train-split and `stress` stress-split vessels.

  Args:
    path: output PNG path.
    train: number of train-split seeds (0, 1, ...).
    stress: number of stress-split seeds (0, 1, ...).
  """
  shapes = [vessels.make_vessel(s) for s in range(train)]
  shapes += [vessels.make_vessel(s, "stress") for s in range(stress)]
  rows = -(-train // _COLS) + -(-stress // _COLS)
  fig = Figure(figsize=(2.6 * _COLS, 2.9 * rows))
  FigureCanvasAgg(fig)
  grid = fig.add_gridspec(rows, _COLS)
  for i, shape in enumerate(shapes):
    row, col = divmod(i, _COLS) if i < train else (
        -(-train // _COLS) + (i - train) // _COLS, (i - train) % _COLS)
    ax = fig.add_subplot(grid[row, col], projection="3d")
    _draw_mesh(ax, shape.mesh.vertices, shape.mesh.faces, alpha=1.0)
    _equal_axes(ax, shape.mesh.vertices)
    # From the front left: the handle (+x) on the right, a spout (-x) on
    # the left.
    ax.view_init(elev=25, azim=-75)
    stressed = shape.params["split"] == "stress"
    ax.set_title(("STRESS " if stressed else "") + _title(shape),
                 fontsize=7, color="tab:red" if stressed else "black")
    ax.set_axis_off()
  fig.subplots_adjust(left=0, right=1, bottom=0, top=0.97, wspace=0,
                      hspace=0.25)
  fig.savefig(path, dpi=90)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--output", default="docs/vessels.png")
  args = parser.parse_args()
  write_gallery(args.output)
  print(f"wrote {args.output}")


if __name__ == "__main__":
  main()
