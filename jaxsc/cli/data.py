"""`jaxsc data`: write a labelled training dataset to disk.

  jaxsc data --output=data/mugs            # the default: 200 mugs x 50 views

The default recipe (~1.4 GB; ~6 min on 2 idle cores with --workers=2)
feeds a ~1-1.5 h CPU training run: 8,000 novel-view training views, 7,000
novel-instance ones. Procedural mugs by default; `--mesh_dir` takes a
directory of mesh files instead (ShapeNet: `--up=y`). A killed run resumes
where it stopped when started again with the same flags; `--verify` checks
a finished dataset's shards against their SHA-256 in the manifest.
"""

from __future__ import annotations

import dataclasses
import json

from absl import app, flags

from jaxsc.data import dataset, generation, queries

_OUTPUT = flags.DEFINE_string("output", None, "dataset directory to write")
_NUM_OBJECTS = flags.DEFINE_integer(
  "num_objects", 200, "objects (mesh dir: at most this many files)")
_VIEWS = flags.DEFINE_integer("views_per_object", 50,
                              "rendered views of each object")
_MESH_DIR = flags.DEFINE_string(
  "mesh_dir", None, "directory of OBJ/OFF/PLY/STL meshes; default: "
  "procedural mugs")
_UP = flags.DEFINE_enum("up", "z", ["x", "y", "z"],
                        "up axis of the mesh files (ShapeNet: y)")
_SEED = flags.DEFINE_integer("seed", 0, "root seed of the dataset")
_WORKERS = flags.DEFINE_integer("workers", 2, "worker processes")
_NUM_QUERIES = flags.DEFINE_integer(
  "num_queries", 100_000, "uniform query points per object")
_NUM_SURFACE = flags.DEFINE_integer(
  "num_surface_queries", 25_000, "near-surface query points per object")
_REQUIRE_HANDLE = flags.DEFINE_boolean(
  "require_handle", True, "procedural: only mugs with a handle")
_VERIFY = flags.DEFINE_boolean(
  "verify", False, "only check an existing dataset's shards")
_PROGRESS = flags.DEFINE_boolean("progress", True, "show a progress bar")


def _config() -> dataset.DatasetConfig:
  return dataset.DatasetConfig(
    num_objects=_NUM_OBJECTS.value, views_per_object=_VIEWS.value,
    seed=_SEED.value, mesh_dir=_MESH_DIR.value, up=_UP.value,
    require_handle=_REQUIRE_HANDLE.value,
    queries=dataclasses.replace(queries.QueryConfig(),
                                num_uniform=_NUM_QUERIES.value,
                                num_surface=_NUM_SURFACE.value))


def main(argv: list[str]) -> None:
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  if not _OUTPUT.value:
    raise app.UsageError("--output is required")
  if _WORKERS.value < 1:
    raise app.UsageError(f"--workers must be >= 1, got {_WORKERS.value}")
  try:
    if _VERIFY.value:
      dataset.Dataset(_OUTPUT.value).verify()
      print(f"{_OUTPUT.value}: every shard matches the manifest")
      return
    manifest = generation.write_dataset(
      _OUTPUT.value, _config(), workers=_WORKERS.value,
      progress=_PROGRESS.value)
  except (dataset.DatasetError, ValueError) as e:
    raise app.UsageError(str(e)) from e
  print(json.dumps({"output": _OUTPUT.value, **manifest["counts"],
                    **manifest["timing"]}, indent=1))


def run(argv: list[str] | None = None) -> None:
  """Entry point used by `jaxsc data`."""
  app.run(main, argv=argv)


if __name__ == "__main__":
  run()
