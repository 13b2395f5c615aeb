"""What a completion returns, and how it is written to a folder.

`CompletionResult.save(folder)` writes

  mesh.ply       the occupied region,
  uncertain.ply  the uncertain region,
  scene.glb      input points + occupied mesh + red translucent uncertain
                 region, each its own node,
  preview.png    the same scene ray-cast from three sides (no OpenGL),
  result.json    frames, normalisation, thresholds, model, versions,
                 timings, volumes and warnings,

each under a temporary name first, then renamed. Meshes and points are in
the output frame (`frame`) and the caller's units; the grids are in the net
frame, `net_to_output` maps it to the output frame.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import os
import pathlib

import numpy as np
import trimesh

from jaxsc import atomic
from jaxsc.meshing import export
from jaxsc.meshing.grid import VoxelGrid

FILES = ("mesh.ply", "uncertain.ply", "scene.glb", "preview.png",
         "result.json")
_VERSIONED = ("jaxsc", "jax", "jaxlib", "flax", "numpy", "trimesh",
              "scikit-image")


@dataclasses.dataclass
class CompletionResult:
  """One completed view.

  Attributes:
    source: the input's name (path, or "points"/"depth").
    occupied_mesh: the occupied region, output frame and units.
    uncertain_mesh: the uncertain region, same frame.
    uncertain_points: `(k, 3)` voxel centres of the uncertain region.
    points: `(n, 3)` the cleaned input points, output frame.
    labels: `(r, r, r)` uint8 grid, 0 free, 1 occupied, 2 uncertain,
      indexed `[x, y, z]` over the net-frame voxel centres.
    occupied_field: `(r, r, r)` float32 occupied field (logits).
    uncertain_field: `(r, r, r)` float32 uncertain field (masked logits).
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
  occupied_mesh: trimesh.Trimesh
  uncertain_mesh: trimesh.Trimesh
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
        "grid_bounds_net": self.grid_bounds.tolist()},
      "points": self.counts,
      "volumes": {**self.volumes, "unit": f"{self.units}^3"},
      "meshes": {
        "occupied": {"vertices": len(self.occupied_mesh.vertices),
                     "faces": len(self.occupied_mesh.faces)},
        "uncertain": {"vertices": len(self.uncertain_mesh.vertices),
                      "faces": len(self.uncertain_mesh.faces)}},
      "uncertain_points": len(self.uncertain_points),
      "timings_s": {k: round(float(v), 4) for k, v in self.timings.items()},
      "warnings": list(self.warnings),
      "versions": versions(),
    }

  def save(self, folder: str | os.PathLike, *, preview: bool = True
           ) -> list[pathlib.Path]:
    """Writes the files of the module docstring as the folder `folder`.

    The folder is written as a whole (`atomic.replacing_folder`): a reader
    sees every file of this result, or the folder as it was before, never
    new meshes beside an old `result.json`.

    Args:
      folder: output folder, created or replaced.
      preview: also draw `preview.png` (about a second).

    Returns:
      The paths written.
    """
    folder = pathlib.Path(folder)
    names = list(FILES[:3]) + (["preview.png"] if preview else [])
    with atomic.replacing_folder(folder) as tmp:
      export.write_mesh(tmp / "mesh.ply", self.occupied_mesh)
      export.write_mesh(tmp / "uncertain.ply", self.uncertain_mesh)
      export.write_scene(tmp / "scene.glb", self.occupied_mesh,
                         self.uncertain_mesh, self.points)
      if preview:
        from jaxsc.completion import preview as preview_lib

        preview_lib.write_preview(tmp / "preview.png", self)
      text = json.dumps(self.summary(), indent=1)
      atomic.write_bytes(tmp / "result.json", text.encode())
    return [folder / name for name in names + ["result.json"]]


def versions() -> dict[str, str]:
  """Versions of the packages a result depends on."""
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
