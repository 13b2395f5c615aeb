"""OUT/summary.json of `jaxsc complete`: what became of every input.

One process writes it directly. In a run of several processes each writes
its part (`.summary.<process>.json`, hidden), and process 0 merges them
once all are written, so that the summary is the one a single process
would write, whichever process completed which input.

  {"inputs": 3, "done": 2, "failed": 1, "skipped": 0, "processes": 2,
   "views": [{"name": "a", "input": "in/a.ply", "status": "done"}, ...,
             {"name": "c", "input": "in/c.png", "status": "failed",
              "error": "in/c.png: ..."}]}
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

from jaxsc import atomic

STATUSES = ("done", "failed", "skipped")


@dataclasses.dataclass
class Tally:
  """What became of inputs, by output folder name: one process's part of
  a run, or the whole run."""

  status: dict[str, str] = dataclasses.field(default_factory=dict)
  errors: dict[str, str] = dataclasses.field(default_factory=dict)

  def add(self, name: str, status: str, error: str | None = None) -> None:
    """Records `status` (one of `STATUSES`) of input `name`."""
    self.status[name] = status
    if error is not None:
      self.errors[name] = error

  def count(self, status: str) -> int:
    """How many inputs ended as `status`."""
    return sum(value == status for value in self.status.values())


def _part_path(out: pathlib.Path, index: int) -> pathlib.Path:
  return out / f".summary.{index}.json"


def write_part(out: pathlib.Path, index: int, part: Tally) -> None:
  """Writes process `index`'s part into the output folder `out`."""
  atomic.write_text(_part_path(out, index), json.dumps(
    {"status": part.status, "errors": part.errors}))


def read_parts(out: pathlib.Path, count: int) -> Tally:
  """The parts of processes `0 .. count - 1`, merged.

  Raises:
    OSError: if a part is missing (its process did not finish).
  """
  status, errors = {}, {}
  for index in range(count):
    with open(_part_path(out, index), encoding="utf-8") as f:
      part = json.load(f)
    status.update(part["status"])
    errors.update(part["errors"])
  return Tally(status=status, errors=errors)


def remove_parts(out: pathlib.Path, count: int) -> None:
  """Deletes the merged parts."""
  for index in range(count):
    _part_path(out, index).unlink(missing_ok=True)


def _source(path) -> str:
  """An input's description: a file's path, a bag message's source."""
  return str(getattr(path, "source", path))


def write(path: pathlib.Path, inputs, names: list[str], part: Tally, *,
          processes: int = 1) -> dict:
  """Writes the summary of a run over `inputs` (paths or bag views, with
  their output folder `names`) atomically; returns it."""
  views = []
  for source, name in zip(inputs, names, strict=True):
    view = {"name": name, "input": _source(source),
            "status": part.status.get(name, "failed")}
    if name not in part.status:
      view["error"] = "not reached (its process stopped early)"
    elif name in part.errors:
      view["error"] = part.errors[name]
    views.append(view)
  summary = {"inputs": len(views),
             **{status: sum(v["status"] == status for v in views)
                for status in STATUSES},
             "processes": processes, "views": views}
  atomic.write_text(path, json.dumps(summary, indent=1) + "\n")
  return summary
