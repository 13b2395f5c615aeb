"""Grasps planned on a completion, in its output frame and units.

`CompletionResult.grasps(n, avoid=...)` calls `plan`: antipodal candidates
on the occupied mesh, each open hand checked against the result's
occupied and uncertain regions (its label grid), its input points and,
in a z-up output frame, the table (`jaxsc.grasping.plan_grasps`). `avoid`
names what the kept grasps stay out of:

  "uncertain"  the occupied and the uncertain region, the points and the
               table: no grasp closes on a part the camera could not see;
  "none"       the same but the uncertain region: a planner that trusts
               the completed shape alone.

Either way each grasp says whether it enters the uncertain region.

Units: the gripper's sizes are metres (`grasping.Gripper`); the result's
geometry is converted from its `units` to metres for planning and the
grasps back, so poses, widths and contacts are in the output frame and
units, and the grasp frame's lengths too (gripper.py). The table: the
lowest point of the occupied mesh in a z-up output frame ("world",
"gravity-aligned") unless given; none in the camera frame, whose y axis
points down.

`grasps.json` (`write_grasps`): the frame, units, what was avoided, the
table, the gripper (metres), and per grasp its `(4, 4)` grasp-to-output
pose (rows first), width, score in [0, 1], two contacts and
`enters_uncertain`, best first.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib

import numpy as np
import trimesh

from jaxsc import atomic, grasping
from jaxsc.completion import lookup
from jaxsc.io import capture
from jaxsc.io.errors import InputError

GRASPS_FILE = "grasps.json"
AVOID = {"uncertain": ("occupied", "uncertain", grasping.planner.POINTS,
                       grasping.planner.TABLE),
         "none": ("occupied", grasping.planner.POINTS,
                  grasping.planner.TABLE)}
# Output frames whose z axis points up, against gravity.
Z_UP_FRAMES = ("world", "gravity-aligned")
# The best grasps drawn in scene.glb and preview.png.
SHOWN = 5
GRASP_FRAME = ("x: closing axis, z: approach (fingers point +z), y = z x x, "
               "origin: between the fingertips; the contacts lie "
               "contact_depth behind them")


# eq=False: the numpy fields make field-wise equality ambiguous.
@dataclasses.dataclass(frozen=True, eq=False)
class ResultGrasps:
  """The grasps of one completion, best first.

  Attributes:
    grasps: `grasping.Grasps` in the output frame and units.
    enters_uncertain: `(g,)` bool, the open hand enters the uncertain
      region (all False when it was avoided).
    avoid: "uncertain" or "none" (module docstring).
    frame: the output frame's name.
    units: the output unit.
    gripper: the hand, sizes in metres.
    table_height: the table's z in output units, or None.
    requested: how many grasps were asked for.
    num_candidates: candidates sampled before any check.
  """

  grasps: grasping.Grasps
  enters_uncertain: np.ndarray
  avoid: str
  frame: str
  units: str
  gripper: grasping.Gripper
  table_height: float | None
  requested: int
  num_candidates: int

  def __len__(self) -> int:
    return len(self.grasps)

  @property
  def unit_scale(self) -> float:
    """Metres per output unit."""
    return capture.UNITS[self.units]

  def meshes(self, count: int = SHOWN) -> list[trimesh.Trimesh]:
    """The open hands of the `count` best grasps, output frame and units."""
    s = self.unit_scale
    to_metres = np.diag([s, s, s, 1.0])
    out = []
    for pose, width in zip(self.grasps.poses[:count],
                           self.grasps.widths[:count], strict=True):
      hand = self.gripper.mesh(to_metres @ pose @ np.linalg.inv(to_metres),
                               width * s)
      out.append(hand.apply_scale(1.0 / s))
    return out

  def summary(self) -> dict:
    """The `grasps` entry of result.json."""
    return {"file": GRASPS_FILE, "count": len(self), "requested":
            self.requested, "avoid": self.avoid,
            "entering_uncertain": int(self.enters_uncertain.sum()),
            "num_candidates": self.num_candidates}

  def to_json(self) -> dict:
    """The record of `grasps.json` (module docstring)."""
    records = self.grasps.records()
    for record, enters in zip(records, self.enters_uncertain, strict=True):
      record["enters_uncertain"] = bool(enters)
    return {"frame": self.frame, "units": self.units, "avoid": self.avoid,
            "avoided": list(AVOID[self.avoid]),
            "table_height": self.table_height,
            "gripper_m": dataclasses.asdict(self.gripper),
            "grasp_frame": GRASP_FRAME, "requested": self.requested,
            "num_candidates": self.num_candidates, "grasps": records}


def plan(result, count: int, *, avoid: str = "uncertain",
         gripper: grasping.Gripper | None = None,
         table_height: float | str | None = "auto", seed: int = 0,
         num_samples: int = 1000, num_approaches: int = 8,
         friction: float = 0.5) -> ResultGrasps:
  """Plans grasps on a `CompletionResult` (module docstring).

  Args:
    result: the completion.
    count: grasps to keep at most, `>= 0`.
    avoid: "uncertain" or "none".
    gripper: the hand, metres; default `grasping.Gripper()`.
    table_height: the table's z in output units; "auto" (default): the
      occupied mesh's lowest z in a z-up frame, no table in the camera
      frame; None: no table.
    seed: seeds the sampler.
    num_samples: surface samples of the sampler.
    num_approaches: approaches per contact pair.
    friction: Coulomb mu of the friction cones.

  Returns:
    The `ResultGrasps`.

  Raises:
    ValueError: for an unknown `avoid`, a negative `count`, an unknown
      unit, or a table height in a frame that is not z up.
  """
  if avoid not in AVOID:
    raise ValueError(f"avoid must be one of {sorted(AVOID)}, got {avoid!r}")
  if not isinstance(count, (int, np.integer)) or count < 0:
    raise ValueError(f"count must be an integer >= 0, got {count!r}")
  if result.units not in capture.UNITS:
    raise ValueError(f"unknown units {result.units!r}; expected one of "
                     f"{sorted(capture.UNITS)}")
  gripper = grasping.Gripper() if gripper is None else gripper
  table = _table_height(result, table_height)
  s = capture.UNITS[result.units]
  empty = ResultGrasps(grasping.Grasps.empty(), np.zeros(0, bool), avoid,
                       result.frame, result.units, gripper, table,
                       int(count), 0)
  mesh = result.occupied_mesh
  if count == 0 or mesh is None or len(mesh.faces) == 0:
    return empty
  to_metres = np.diag([s, s, s, 1.0])
  mesh_m = trimesh.Trimesh(np.asarray(mesh.vertices) * s, mesh.faces,
                           process=False)
  grid = grasping.RegionGrid.from_labels(result.labels,
                                         to_metres @ result.index_to_output)
  planned = grasping.plan_grasps(
    mesh_m, gripper, int(count), rng=np.random.default_rng(seed), grid=grid,
    points=np.asarray(result.points, np.float64) * s,
    table_height=None if table is None else table * s,
    avoid=AVOID[avoid], num_samples=num_samples, friction=friction,
    num_approaches=num_approaches)
  g = planned.grasps
  poses = g.poses.copy()
  poses[:, :3, 3] /= s
  grasps = grasping.Grasps(poses, g.widths / s, g.scores, g.contacts / s)
  return dataclasses.replace(
    empty, grasps=grasps, enters_uncertain=planned.hits["uncertain"].copy(),
    num_candidates=planned.num_candidates)


def _table_height(result, table_height) -> float | None:
  """The table's z in output units, or None (module docstring)."""
  if table_height is None:
    return None
  z_up = result.frame in Z_UP_FRAMES
  if isinstance(table_height, str):
    if table_height != "auto":
      raise ValueError(f"table_height must be a number, 'auto' or None, "
                       f"got {table_height!r}")
    mesh = result.occupied_mesh
    if not z_up or mesh is None or len(mesh.vertices) == 0:
      return None
    return float(np.asarray(mesh.vertices)[:, 2].min())
  if not z_up:
    raise ValueError(f"a table height needs a z-up output frame "
                     f"({', '.join(Z_UP_FRAMES)}); this result's frame is "
                     f"{result.frame!r} (jaxsc complete --frame world)")
  return float(table_height)


def write_grasps(path: str | os.PathLike, planned: ResultGrasps) -> None:
  """Writes `grasps.json` atomically."""
  atomic.write_bytes(path, json.dumps(planned.to_json(), indent=1).encode())


def read_grasps(path: str | os.PathLike) -> ResultGrasps:
  """Reads a `grasps.json` back (what `write_grasps` wrote).

  Args:
    path: the file.

  Returns:
    The `ResultGrasps`, `g` grasps best first: poses `(g, 4, 4)`, widths and
    scores `(g,)`, contacts `(g, 2, 3)`, in the file's frame and units.

  Raises:
    InputError: naming the file, for a missing, corrupt or foreign file.
  """
  data = lookup.read_json_object(pathlib.Path(path))
  try:
    records = data["grasps"]
    if not isinstance(records, list):
      raise TypeError("grasps must be a list")
    column = lambda key, shape: lookup.finite_array(  # noqa: E731
      [r[key] for r in records], shape)
    grasps = grasping.Grasps(
      poses=column("pose", (-1, 4, 4)), widths=column("width", (-1,)),
      scores=column("score", (-1,)), contacts=column("contacts", (-1, 2, 3)))
    gripper = data["gripper_m"]
    gripper = grasping.Gripper(**{
      key: tuple(map(float, value)) if isinstance(value, list)
      else float(value) for key, value in gripper.items()})
    avoid = str(data["avoid"])
    if avoid not in AVOID:
      raise ValueError(f"avoid must be one of {sorted(AVOID)}, got {avoid!r}")
    table = data["table_height"]
    return ResultGrasps(
      grasps=grasps,
      enters_uncertain=np.array([bool(r["enters_uncertain"])
                                 for r in records], bool),
      avoid=avoid, frame=str(data["frame"]), units=str(data["units"]),
      gripper=gripper, table_height=None if table is None else float(table),
      requested=int(data["requested"]),
      num_candidates=int(data["num_candidates"]))
  except (KeyError, TypeError, ValueError, OverflowError) as err:
    raise InputError(path, f"not a jaxsc grasps.json "
                     f"({type(err).__name__}: {err})") from None

