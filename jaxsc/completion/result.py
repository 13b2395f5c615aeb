"""What a completion returns, and how it is written to a folder.

`CompletionResult.save(folder)` writes

  mesh.<fmt>     the occupied region, for each mesh format (default ply;
                 also obj, off, stl),
  uncertain.<fmt>  the uncertain region, same formats,
  scene.glb      (format glb, default) input points + occupied mesh + red
                 translucent uncertain region, each its own node,
  labels.npz     the label grid, both probability grids (float16) and the
                 grid-index-to-output transform (`lookup`),
  uncertain_points.ply  the uncertain voxel centres with a `probability`,
  grasps.json    (with `grasps=`, from `CompletionResult.grasps`) gripper
                 poses in the output frame (`completion.grasps`); the best
                 few are drawn in scene.glb and preview.png too,
  preview.png    the same scene ray-cast from three sides (no OpenGL),
  result.json    frames, normalisation, thresholds, model, versions,
                 timings, volumes, warnings and the files written
                 (`docs/result.schema.json`),

as one folder written under a temporary name, then renamed. Meshes and
points are in the output frame (`frame`) and the caller's units; the grids
are in the net frame, `net_to_output` maps it to the output frame and
`index_to_output` grid indices to it. `CompletionResult.load` reads a
folder back; `query` looks points up in the grids.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import importlib.metadata
import json
import os
import pathlib

import numpy as np

from jaxsc import atomic
from jaxsc.completion import lookup, methods
from jaxsc.meshing import export
from jaxsc.meshing.grid import VoxelGrid
from jaxsc.meshing.mesh import Mesh

# `--formats`: mesh formats of mesh.<fmt> and uncertain.<fmt>; glb is the
# scene (its nodes are both meshes and the input points).
FORMATS = ("ply", "obj", "off", "stl", "glb")
DEFAULT_FORMATS = ("ply", "glb")
_VERSIONED = ("jaxsc", "jax", "jaxlib", "flax", "numpy", "trimesh",
              "scikit-image")


@dataclasses.dataclass
class CompletionResult:
  """One completed view.

  Attributes:
    source: the input's name (path, or "points"/"depth").
    occupied_surface: the occupied region's `Mesh`, output frame and units
      (`occupied_mesh`: the same as a trimesh).
    uncertain_surface: the uncertain region's `Mesh`, same frame
      (`uncertain_mesh`).
    uncertain_points: `(k, 3)` voxel centres of the uncertain region.
    points: `(n, 3)` the cleaned input points, output frame.
    labels: `(r, r, r)` uint8 grid, 0 free, 1 occupied, 2 uncertain,
      indexed `[x, y, z]` over the net-frame voxel centres.
    occupied_field: `(r, r, r)` float32 occupied field (logits).
    uncertain_field: `(r, r, r)` float32 uncertain field (masked logits,
      `lookup`: the method's `uncertain_meaning` inside the region, just
      below `logit(tau_u)` outside).
    grid_bounds: `(2, 3)` net-frame corners of the grid's cube.
    net_to_output: `(4, 4)` similarity from the net to the output frame.
    center: `(3,)` net-frame origin in the gravity-aligned frame, metres.
    scale: net-frame unit in metres (the input's max bbox extent).
    camera_to_gravity: `(4, 4)` camera -> gravity-aligned rotation.
    method: the completion method.
    threshold: tau, as a probability.
    uncertain_threshold: tau_u, as a probability.
    operating_point: which of the model's pairs gave them ("safe", "iou")
      or "custom".
    model: `{"id", "path", "arch", "num_classes", ...}`.
    frame: "camera", "world" or "gravity-aligned": the output frame.
    frame_source: how the camera's orientation was known.
    units: the output unit.
    counts: points left after each input step.
    timings: seconds per stage.
    warnings: one-line notes for the user.
  """

  source: str
  occupied_surface: Mesh
  uncertain_surface: Mesh
  uncertain_points: np.ndarray
  points: np.ndarray
  labels: np.ndarray
  occupied_field: np.ndarray
  uncertain_field: np.ndarray
  grid_bounds: np.ndarray
  net_to_output: np.ndarray
  center: np.ndarray
  scale: float
  camera_to_gravity: np.ndarray
  method: str
  threshold: float
  uncertain_threshold: float
  model: dict
  frame: str
  frame_source: str
  units: str
  counts: dict = dataclasses.field(default_factory=dict)
  timings: dict = dataclasses.field(default_factory=dict)
  warnings: list = dataclasses.field(default_factory=list)
  operating_point: str = "iou"

  def __post_init__(self):
    self.occupied_surface = Mesh.of(self.occupied_surface)
    self.uncertain_surface = Mesh.of(self.uncertain_surface)

  @functools.cached_property
  def occupied_mesh(self):
    """The occupied region as a `trimesh.Trimesh` (built on first use:
    writing a result never imports trimesh)."""
    return self.occupied_surface.to_trimesh()

  @functools.cached_property
  def uncertain_mesh(self):
    """The uncertain region as a `trimesh.Trimesh`."""
    return self.uncertain_surface.to_trimesh()

  @property
  def name(self) -> str:
    """The input's stem."""
    return pathlib.Path(self.source).stem

  @property
  def resolution(self) -> int:
    """Voxels per axis of the grids."""
    return int(self.labels.shape[0])

  @property
  def voxel_volume(self) -> float:
    """Volume of one voxel in output units cubed."""
    side = (self.grid_bounds[1, 0] - self.grid_bounds[0, 0]) / self.resolution
    return float(side ** 3 * abs(np.linalg.det(self.net_to_output[:3, :3])))

  @property
  def index_to_output(self) -> np.ndarray:
    """`(4, 4)` map from grid indices `(i, j, k, 1)` to the output frame."""
    return lookup.index_to_output(self.grid_bounds, self.resolution,
                                  self.net_to_output)

  @property
  def uncertain_probabilities(self) -> np.ndarray:
    """`(k,)` uncertain-field probability of each `uncertain_points` row."""
    flat = np.flatnonzero(self.labels.ravel() == 2)
    return lookup.probabilities(self.uncertain_field.ravel()[flat])

  def query(self, points) -> lookup.PointLabels:
    """Labels and probabilities at output-frame points.

    The fields are interpolated trilinearly (in logits, as marching cubes
    does) and thresholded as the grid's labels are: occupied where
    p(occupied) >= tau, else uncertain where the uncertain field's
    probability >= tau_u. Points beyond the grid are free, probability 0.

    Args:
      points: `(n, 3)` points in the output frame and units.

    Returns:
      `lookup.PointLabels`: `(n,)` uint8 labels, `(n,)` occupied and
      uncertain probabilities.
    """
    return lookup.query(points, self.occupied_field, self.uncertain_field,
                        self.index_to_output, self.threshold,
                        self.uncertain_threshold)

  def grasps(self, count: int = 10, *, avoid: str = "uncertain",
             **kwargs):
    """Parallel-jaw grasps on the completed shape, best first.

    Planned on the occupied mesh and checked against the occupied and
    uncertain regions, the input points and (z-up frames) the table;
    `completion.grasps.plan` says how, and what `kwargs` it takes
    (gripper, table_height, seed, ...).

    Args:
      count: grasps to keep at most.
      avoid: "uncertain": drop grasps whose open hand enters the uncertain
        region; "none": keep them (each still says whether it enters).

    Returns:
      `completion.grasps.ResultGrasps`: poses, widths and contacts in the
      output frame and units; `save(folder, grasps=...)` writes them.
    """
    from jaxsc.completion import grasps as grasps_lib

    return grasps_lib.plan(self, count, avoid=avoid, **kwargs)

  def to_open3d(self) -> dict:
    """Open3D geometries: "occupied", "uncertain", "points",
    "uncertain_points" (ImportError without Open3D)."""
    return lookup.to_open3d(self)

  @classmethod
  def load(cls, folder: str | os.PathLike) -> CompletionResult:
    """Reads a saved folder back (`result.json` and `labels.npz`; meshes and
    input points where their files are there), enough to `query` it.

    The fields come from the float16 probabilities, so a loaded result's
    queries match the saved one's to about 1e-3 in probability.

    Raises:
      InputError: naming the file that is missing or corrupt.
    """
    return cls(**lookup.result_fields(pathlib.Path(folder)))

  @property
  def volumes(self) -> dict[str, float]:
    """Occupied and uncertain volume in output units cubed, from the grid."""
    counts = np.bincount(self.labels.ravel(), minlength=3)
    return {"occupied": float(counts[1] * self.voxel_volume),
            "uncertain": float(counts[2] * self.voxel_volume)}

  def summary(self) -> dict:
    """The JSON record of `result.json` (everything but the arrays)."""
    return {
      "input": self.source,
      "model": self.model,
      "method": self.method,
      "thresholds": {"threshold": self.threshold,
                     "uncertain_threshold": self.uncertain_threshold,
                     "operating_point": self.operating_point},
      "resolution": self.resolution,
      "frame": {"output": self.frame, "orientation_from": self.frame_source,
                "units": self.units},
      "normalisation": {
        "center_gravity_m": self.center.tolist(),
        "scale_m": float(self.scale),
        "camera_to_gravity": self.camera_to_gravity.tolist(),
        "net_to_output": self.net_to_output.tolist(),
        "grid_bounds_net": self.grid_bounds.tolist(),
        "index_to_output": self.index_to_output.tolist()},
      "probabilities": {
        "occupied": "p(occupied), the sigmoid of the occupied field",
        "uncertain": methods.get(self.method).uncertain_meaning
        + " inside the uncertain region; just below uncertain_threshold "
        "outside it"},
      "points": self.counts,
      "volumes": {**self.volumes, "unit": f"{self.units}^3"},
      "meshes": {
        "occupied": {"vertices": len(self.occupied_surface.vertices),
                     "faces": len(self.occupied_surface.faces)},
        "uncertain": {"vertices": len(self.uncertain_surface.vertices),
                      "faces": len(self.uncertain_surface.faces)}},
      "uncertain_points": len(self.uncertain_points),
      "timings_s": {k: round(float(v), 4) for k, v in self.timings.items()},
      "warnings": list(self.warnings),
      "versions": versions(),
    }

  def save(self, folder: str | os.PathLike, *, preview: bool = True,
           formats=DEFAULT_FORMATS, grasps=None) -> list[pathlib.Path]:
    """Writes the files of the module docstring as the folder `folder`.

    The folder is written as a whole (`atomic.replacing_folder`): a reader
    sees every file of this result, or the folder as it was before, never
    new meshes beside an old `result.json`.

    Args:
      folder: output folder, created or replaced.
      preview: also draw `preview.png` (ray casting, about 0.1 s).
      formats: mesh formats of `FORMATS` ("glb": the scene).
      grasps: `self.grasps(...)` to write as grasps.json and draw, or None.

    Returns:
      The paths written (`file_names(formats, preview, grasps)`).
    """
    folder = pathlib.Path(folder)
    names = file_names(formats, preview, grasps is not None)
    formats = check_formats(formats)
    hands = [] if grasps is None else grasps.meshes()
    with atomic.replacing_folder(folder) as tmp, \
        concurrent.futures.ThreadPoolExecutor(1) as pool:
      # The picture is ray-cast (Embree, outside the GIL) while the other
      # files are compressed and written (zlib, also outside it).
      drawn = pool.submit(self._write_preview, tmp / "preview.png",
                          hands) if preview else None
      for fmt in formats:
        if fmt == "glb":
          export.write_scene(tmp / "scene.glb", self.occupied_surface,
                             self.uncertain_surface, self.points,
                             grasps=hands)
        else:
          export.write_mesh(tmp / f"mesh.{fmt}", self.occupied_surface)
          export.write_mesh(tmp / f"uncertain.{fmt}", self.uncertain_surface)
      lookup.write_labels(tmp / lookup.LABELS_FILE, lookup.LabelGrids(
        self.labels, lookup.probabilities(self.occupied_field),
        lookup.probabilities(self.uncertain_field), self.index_to_output))
      lookup.write_uncertain_points(tmp / lookup.POINTS_FILE,
                                    self.uncertain_points,
                                    self.uncertain_probabilities)
      summary = self.summary()
      if grasps is not None:
        from jaxsc.completion import grasps as grasps_lib

        grasps_lib.write_grasps(tmp / grasps_lib.GRASPS_FILE, grasps)
        summary["grasps"] = grasps.summary()
      summary["files"] = list(names)
      if drawn is not None:
        drawn.result()
      atomic.write_bytes(tmp / "result.json",
                         json.dumps(summary, indent=1).encode())
    return [folder / name for name in names]


  def _write_preview(self, path: pathlib.Path, hands) -> None:
    from jaxsc.completion import preview as preview_lib

    preview_lib.write_preview(path, self, grasps=hands)


def check_formats(formats) -> tuple[str, ...]:
  """The distinct formats of a sequence, in order.

  Raises:
    ValueError: for an unknown format or none.
  """
  formats = tuple(dict.fromkeys(str(f).strip().lower() for f in formats))
  unknown = [f for f in formats if f not in FORMATS]
  if unknown or not formats:
    raise ValueError(f"unknown mesh format(s) {unknown}; choose from "
                     f"{','.join(FORMATS)}" if unknown else
                     f"name at least one mesh format of {','.join(FORMATS)}")
  return formats


def file_names(formats=DEFAULT_FORMATS, preview: bool = True,
               grasps: bool = False) -> tuple[str, ...]:
  """The files `save` writes with these options, result.json last."""
  formats = check_formats(formats)
  meshes = [f"{part}.{fmt}" for fmt in formats if fmt != "glb"
            for part in ("mesh", "uncertain")]
  return (*meshes, *(["scene.glb"] if "glb" in formats else []),
          lookup.LABELS_FILE, lookup.POINTS_FILE,
          *(["grasps.json"] if grasps else []),
          *(["preview.png"] if preview else []), "result.json")


# A folder of the default formats, preview included.
FILES = file_names()


def is_complete(folder: str | os.PathLike, formats=DEFAULT_FORMATS,
                preview: bool = True, grasps: bool = False) -> bool:
  """Whether `folder` holds every file `save` writes with these options.

  A folder is written whole, so `result.json` means it is complete; the
  other names tell whether it was written with these formats, preview and
  grasps (a folder of other formats, without grasps.json, or of an older
  jaxsc, is not).
  """
  folder = pathlib.Path(folder)
  return all((folder / name).is_file()
             for name in file_names(formats, preview, grasps))


def versions() -> dict[str, str]:
  """Versions of the packages a result depends on."""
  return dict(_versions())


@functools.cache
def _versions() -> dict[str, str]:
  # Read once per process: each lookup parses a package's metadata, a
  # tenth of a saved result's time otherwise.
  out = {}
  for name in _VERSIONED:
    try:
      out[name] = importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
      pass
  return out


def grid_bounds(padding: float) -> np.ndarray:
  """`(2, 3)` net-frame corners of the cube of a model's padding."""
  half = (1.0 + padding) / 2.0
  return np.array([[-half] * 3, [half] * 3])


def voxel_centres(labels: np.ndarray, value: int, padding: float
                  ) -> np.ndarray:
  """`(k, 3)` net-frame centres of the voxels with a label."""
  grid = VoxelGrid(labels.shape[0], padding)
  return grid.points(np.flatnonzero(labels.ravel() == value)).astype(
    np.float64)
