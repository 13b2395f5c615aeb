"""`jaxsc views`: a picture of procedural mugs and one synthesized view.

  jaxsc views -o out/views.png --seed=0 --num_mugs=4

The top row shows `num_mugs` procedural mugs in their canonical frame; the
bottom row shows one random robot view of the first mug with a handle: the
augmented point cloud over the posed mesh (world frame, table z = 0), the
depth image, and the cloud in the gravity-aligned frame the network sees.

Exit status: 0 on success, 1 if the picture cannot be written, 2 for a
usage error.
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")  # headless: must precede pyplot

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from jaxsc import atomic  # noqa: E402
from jaxsc.cli import command  # noqa: E402
from jaxsc.data import augment, views  # noqa: E402
from jaxsc.geometry import cameras  # noqa: E402
from jaxsc.shapes import mugs  # noqa: E402

COMMAND = command.Command("views", __doc__)
_OUTPUT = COMMAND.output("views.png", "PNG file to write")
_SEED = COMMAND.seed("first mug seed; also seeds the view")
_NUM_MUGS = COMMAND.define("integer", "num_mugs", 4, "mugs in the top row",
                           lower_bound=1, upper_bound=8)


def _draw_mesh(ax, vertices: np.ndarray, faces: np.ndarray, alpha: float):
  """Draws a `(v, 3)`, `(f, 3)` triangle mesh shaded by face normal z."""
  triangles = vertices[faces]
  normals = np.cross(triangles[:, 1] - triangles[:, 0],
                     triangles[:, 2] - triangles[:, 0])
  normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True),
                        1e-12)
  shade = 0.55 + 0.45 * np.abs(normals @ np.array([0.3, -0.4, 0.85]))
  colors = plt.cm.Greys(0.2 + 0.6 * shade)
  colors[:, 3] = alpha
  ax.add_collection3d(Poly3DCollection(triangles, facecolors=colors,
                                       edgecolors="none"))


def _equal_axes(ax, points: np.ndarray):
  """Sets a cube of axis limits around `(k, 3)` points."""
  centre = (points.max(axis=0) + points.min(axis=0)) / 2
  half = np.ptp(points, axis=0).max() / 2 * 1.05
  for axis, c in zip("xyz", centre, strict=True):
    getattr(ax, f"set_{axis}lim")(c - half, c + half)
  ax.set_box_aspect((1, 1, 1))


def _draw_mugs(fig, grid, seeds):
  for col, seed in enumerate(seeds):
    shape = mugs.make_mug(seed)
    ax = fig.add_subplot(grid[0, col], projection="3d")
    _draw_mesh(ax, shape.mesh.vertices, shape.mesh.faces, alpha=1.0)
    _equal_axes(ax, shape.mesh.vertices)
    ax.view_init(elev=20, azim=-60)
    handle = shape.params.get("handle", "no")
    ax.set_title(f"mug {seed} ({'no' if handle == 'none' else handle} "
                 "handle)", fontsize=9)
    ax.set_axis_off()


def _draw_view(fig, grid, seed: int, num_cols: int):
  shape = mugs.make_mug(seed)
  rng = np.random.default_rng(seed)
  view = views.synthesize_view(shape, rng)
  noisy = augment.augment(view.points_cam, view.normals_cam, rng)
  world = cameras.apply_transform(view.camera_to_world, noisy)
  mesh_world = cameras.apply_transform(view.object_to_world,
                                       shape.mesh.vertices)
  thirds = [slice(0, max(1, num_cols // 3)),
            slice(max(1, num_cols // 3), max(2, 2 * num_cols // 3)),
            slice(max(2, 2 * num_cols // 3), max(3, num_cols))]

  ax = fig.add_subplot(grid[1, thirds[0]], projection="3d")
  _draw_mesh(ax, mesh_world, shape.mesh.faces, alpha=0.25)
  ax.scatter(*world.T, s=0.5, c=world[:, 2], cmap="viridis")
  _equal_axes(ax, mesh_world)
  eye = cameras.camera_center(view.world_to_camera)
  ax.view_init(elev=np.degrees(view.elevation),
               azim=np.degrees(np.arctan2(eye[1], eye[0])) + 60)
  ax.set_title(f"view: {len(noisy)} points, elevation "
               f"{np.degrees(view.elevation):.0f} deg", fontsize=9)
  ax.set_axis_off()

  ax = fig.add_subplot(grid[1, thirds[1]])
  rows, cols = np.nonzero(view.depth > 0)
  pad = 10  # pixels around the object: the full frame is mostly empty
  crop = (slice(max(rows.min() - pad, 0), rows.max() + pad),
          slice(max(cols.min() - pad, 0), cols.max() + pad))
  depth = np.where(view.depth > 0, view.depth, np.nan)[crop]
  image = ax.imshow(depth, cmap="magma")
  fig.colorbar(image, ax=ax, shrink=0.7, label="z-depth (m)")
  ax.set_title("depth image (cropped)", fontsize=9)
  ax.set_axis_off()

  ax = fig.add_subplot(grid[1, thirds[2]])
  gravity = cameras.apply_transform(view.camera_to_gravity, noisy)
  ax.scatter(gravity[:, 0], gravity[:, 2], s=0.5, c="tab:blue")
  ax.set_aspect("equal")
  ax.set_xlabel("gravity x (m), away from camera")
  ax.set_ylabel("gravity z (m), up")
  ax.set_title("side view, gravity-aligned frame", fontsize=9)


def write_figure(path: str, seed: int, num_mugs: int) -> None:
  """Draws the mugs and one view and writes a PNG atomically.

  Args:
    path: output PNG path; its folder is created.
    seed: first mug seed.
    num_mugs: mugs in the top row, 1-8.
  """
  if not 1 <= num_mugs <= 8:
    raise ValueError(f"--num_mugs must lie in [1, 8], got {num_mugs}")
  cols = max(num_mugs, 3)
  fig = plt.figure(figsize=(3.2 * cols, 6.6))
  grid = fig.add_gridspec(2, cols)
  seeds = range(seed, seed + num_mugs)
  _draw_mugs(fig, grid, seeds)
  # Show the view of a mug with a handle where the row has one.
  handled = [s for s in seeds if mugs.make_mug(s).handle_mesh is not None]
  _draw_view(fig, grid, (handled or [seed])[0], cols)
  fig.tight_layout()
  try:
    with atomic.replacing(path) as tmp:
      fig.savefig(tmp, dpi=110, format="png")
  finally:
    plt.close(fig)


def main(argv: list[str]) -> int:
  """Draws the picture (absl main); returns the exit status."""
  del argv  # no positional arguments (the builder checks)
  try:
    write_figure(_OUTPUT.value, _SEED.value, _NUM_MUGS.value)
  except OSError as err:
    print(f"error: cannot write {_OUTPUT.value} ({err})", file=sys.stderr)
    return 1
  if not COMMAND.quiet.value:
    print(f"wrote {_OUTPUT.value}")
  return 0


def run(argv: list[str]) -> None:
  """Entry point used by `jaxsc.cli.main`."""
  COMMAND.run(main, argv)


if __name__ == "__main__":
  run([COMMAND.program] + sys.argv[1:])
