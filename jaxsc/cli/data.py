"""`jaxsc data`: write a labelled training dataset to disk.

  jaxsc data -o data/mugs                  # the default: 200 mugs x 50 views
  jaxsc data -o data/shapenet --mesh_dir=ShapeNet/03797390 --up=y
  jaxsc data -o data/mugs --verify

The default recipe (~1.4 GB; ~6 min on 2 idle cores with --workers=2)
feeds a ~1-1.5 h CPU training run: 8,000 novel-view training views, 7,000
novel-instance ones. Procedural mugs by default; `--mesh_dir` takes a
directory of mesh files instead (ShapeNet: `--up=y`). A killed run resumes
where it stopped when started again with the same flags; `--verify` checks
a finished dataset's shards against their SHA-256 in the manifest.

Exit status: 0 on success, 1 if the dataset cannot be written or fails
--verify, 2 for a usage error.
"""

from __future__ import annotations

import dataclasses
import json
import sys

from absl import app

from jaxsc.cli import command
from jaxsc.data import dataset, generation, queries

COMMAND = command.Command("data", __doc__)
_define = COMMAND.define
_OUTPUT = COMMAND.output(text="dataset directory to write", required=True)
_NUM_OBJECTS = _define(
  "integer", "num_objects", 200,
  "objects (mesh dir: at most this many files)", lower_bound=1)
_VIEWS = _define("integer", "views_per_object", 50,
                 "rendered views of each object", lower_bound=1)
_MESH_DIR = _define(
  "string", "mesh_dir", None, "directory of OBJ/OFF/PLY/STL meshes; "
  "default: the procedural --family")
_FAMILY = _define(
  "enum", "family", "mugs", "procedural family: mugs (the committed "
  "models' data) or vessels (mugs, jugs, cups, tumblers, bowls at their "
  "own metric sizes)", enum_values=["mugs", "vessels"])
_FAMILY_SPLIT = _define(
  "enum", "family_split", "train", "vessels: the train ranges, or the "
  "stress split drawn from outside them", enum_values=["train", "stress"])
_UP = _define("enum", "up", "z", "up axis of the mesh files (ShapeNet: y)",
              enum_values=["x", "y", "z"])
_SEED = COMMAND.seed("root seed of the dataset")
_WORKERS = _define("integer", "workers", 2, "worker processes",
                   lower_bound=1)
_NUM_QUERIES = _define(
  "integer", "num_queries", 100_000, "uniform query points per object",
  lower_bound=1)
_NUM_SURFACE = _define(
  "integer", "num_surface_queries", 25_000,
  "near-surface query points per object", lower_bound=0)
_REQUIRE_HANDLE = _define(
  "bool", "require_handle", True, "procedural: only mugs with a handle")
_VERIFY = _define(
  "bool", "verify", False, "only check an existing dataset's shards")
_VIEW_SPLIT = _define(
  "list", "view_split", ["0.8", "0.1", "0.1"],
  "train,val,test fractions of each object's views in the novel-view "
  "protocol (e.g. 0.8,0,0.2 with --views_per_object=10 keeps views 0-7 "
  "for training and makes views 8-9 the test views)")
_INSTANCE_SPLIT = _define(
  "list", "instance_split", ["0.7", "0.1", "0.2"],
  "train,val,test fractions of the objects in the novel-instance protocol "
  "(e.g. 1,0,0 for a dataset of training objects only, added to a run by "
  "config.data.extra_directories)")
_PROGRESS = _define("bool", "progress", True,
                    "show a progress bar (not with --quiet)")


def _split(flag) -> tuple[float, float, float]:
  """The train, val and test fractions of a `--*_split` flag."""
  try:
    fractions = tuple(float(v) for v in flag.value)
  except ValueError:
    raise ValueError(f"--{flag.name}: expected three numbers, got "
                     f"{','.join(flag.value)!r}") from None
  if len(fractions) != 3:
    raise ValueError(f"--{flag.name}: expected three fractions (train, "
                     f"val, test), got {len(fractions)}")
  return fractions


def _config() -> dataset.DatasetConfig:
  return dataset.DatasetConfig(
    num_objects=_NUM_OBJECTS.value, views_per_object=_VIEWS.value,
    view_split=_split(_VIEW_SPLIT), instance_split=_split(_INSTANCE_SPLIT),
    seed=_SEED.value, mesh_dir=_MESH_DIR.value, up=_UP.value,
    family=_FAMILY.value, family_split=_FAMILY_SPLIT.value,
    require_handle=_REQUIRE_HANDLE.value,
    queries=dataclasses.replace(queries.QueryConfig(),
                                num_uniform=_NUM_QUERIES.value,
                                num_surface=_NUM_SURFACE.value))


def main(argv: list[str]) -> int:
  """Writes or verifies the dataset (absl main); returns the exit status."""
  del argv  # no positional arguments (the builder checks)
  try:
    config = _config()
  except ValueError as e:  # DatasetConfig's checks of the flags' values
    raise app.UsageError(str(e)) from None
  quiet = COMMAND.quiet.value
  try:
    if _VERIFY.value:
      dataset.Dataset(_OUTPUT.value).verify()
      if not quiet:
        print(f"{_OUTPUT.value}: every shard matches the manifest")
      return 0
    manifest = generation.write_dataset(
      _OUTPUT.value, config, workers=_WORKERS.value,
      progress=_PROGRESS.value and not quiet)
  except (dataset.DatasetError, ValueError, OSError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  if not quiet:
    print(json.dumps({"output": _OUTPUT.value, **manifest["counts"],
                      **manifest["timing"]}, indent=1))
  return 0


def run(argv: list[str]) -> None:
  """Entry point used by `jaxsc.cli.main`."""
  COMMAND.run(main, argv)


if __name__ == "__main__":
  run([COMMAND.program] + sys.argv[1:])
