"""Which objects a dataset holds, and how to rebuild each one's shape.

An object's *source* is a small JSON dict: `{"kind": "procedural_mug",
"seed": s}`, `{"kind": "procedural_vessel", "seed": s, "split": "train"}`
or `{"kind": "mesh_file", "path": p, "up": a, "sha256": h}`.
Sources are fixed before any shard is written, stored in the shard headers
and the manifest, and are all an evaluator needs to rebuild the ground-truth
mesh. A path alone does not identify a mesh (files get edited or replaced
between a killed run and its resume), hence the SHA-256 of its bytes.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from jaxsc.data.shard import DatasetError, file_sha256
from jaxsc.shapes import meshes, mugs, vessels
from jaxsc.shapes.shape import Shape

# Mixed into every procedural seed so dataset seeds and mug seeds differ.
_MUG_STREAM = 0x6D7567


def procedural_seed(root_seed: int, index: int,
                    require_handle: bool) -> int:
  """The mug seed of object `index`, the same for any worker count.

  Args:
    root_seed: the dataset seed.
    index: the object's index.
    require_handle: skip seeds whose mug has no handle.

  Returns:
    A non-negative int for `mugs.make_mug`.
  """
  for attempt in range(1000):
    state = np.random.SeedSequence([root_seed, index, _MUG_STREAM, attempt])
    seed = int(state.generate_state(1)[0] & 0x7FFFFFFF)
    if not require_handle or mugs.sample_mug_params(seed).handle != "none":
      return seed
  raise RuntimeError("no mug with a handle in 1000 seeds (a bug)")


def mesh_files(directory: str) -> list[str]:
  """Mesh files under `directory`, recursively, in sorted order.

  Raises:
    ValueError: if `directory` is not a directory or holds no mesh file.
  """
  root = pathlib.Path(directory)
  if not root.is_dir():
    raise ValueError(f"--mesh_dir {directory}: not a directory")
  files = sorted(str(p) for p in root.rglob("*")
                 if p.is_file() and p.suffix.lower() in meshes.FORMATS)
  if not files:
    raise ValueError(f"--mesh_dir {directory}: no mesh file "
                     f"({', '.join(meshes.FORMATS)})")
  return files


def object_sources(num_objects: int, seed: int, mesh_dir: str | None,
                   up: str, require_handle: bool, family: str = "mugs",
                   family_split: str = "train") -> list[dict]:
  """The sources of a dataset's objects.

  Args:
    num_objects: how many objects (mesh directories: at most this many of
      its files, in sorted order).
    seed: the dataset seed.
    mesh_dir: directory of mesh files, or None for procedural mugs.
    up: the mesh files' up axis.
    require_handle: procedural mugs only, see `procedural_seed` (the
      vessel family keeps its handle-less kinds).
    family: "mugs" or "vessels" (procedural only).
    family_split: the vessels' "train" or "stress" split.

  Returns:
    One source dict per object; a mesh file's holds the SHA-256 of its
    bytes now.
  """
  if mesh_dir is None and family == "vessels":
    return [{"kind": "procedural_vessel", "split": family_split,
             "seed": procedural_seed(seed, i, False)}
            for i in range(num_objects)]
  if mesh_dir is None:
    return [{"kind": "procedural_mug",
             "seed": procedural_seed(seed, i, require_handle)}
            for i in range(num_objects)]
  return [{"kind": "mesh_file", "path": os.path.abspath(p), "up": up,
           "sha256": file_sha256(p)}
          for p in mesh_files(mesh_dir)[:num_objects]]


def describe(source: dict | None) -> str:
  """A source in words, for error messages."""
  if source is None:
    return "no object"
  if source.get("kind") == "mesh_file":
    return f"mesh file {source.get('path')}"
  if source.get("kind") == "procedural_mug":
    return f"procedural mug seed {source.get('seed')}"
  if source.get("kind") == "procedural_vessel":
    return (f"procedural vessel seed {source.get('seed')} "
            f"({source.get('split')})")
  return f"source {source}"


def make_shape(source: dict) -> Shape:
  """Builds the canonical `Shape` of a source.

  Raises:
    ValueError: for an unknown kind; `meshes.MeshError` for a mesh file
      that cannot be read or repaired; `DatasetError` for a mesh file whose
      bytes differ from the source's SHA-256 (ground truth built from it
      would not be the dataset's).
  """
  kind = source.get("kind")
  if kind == "procedural_mug":
    return mugs.make_mug(int(source["seed"]))
  if kind == "procedural_vessel":
    return vessels.make_vessel(int(source["seed"]),
                               str(source.get("split", "train")))
  if kind == "mesh_file":
    path, expected = source["path"], source.get("sha256")
    # A missing file stays load_mesh's MeshError (a refused object).
    if expected is not None and os.path.isfile(path) and (
        file_sha256(path) != expected):
      raise DatasetError(f"{path}: mesh file changed since its dataset "
                         "recorded it (SHA-256 differs)")
    return meshes.load_mesh(path, up=source["up"])
  raise ValueError(f"unknown object source kind {kind!r}")
