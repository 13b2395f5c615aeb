"""Writes a dataset: shapes -> views -> query labels -> shards, resumably.

One shard per object (`dataset.py` documents the layout). The work of an
object (its queries, occupancy, pose orbits and all its views) stays in one
process, so per-object precomputation is paid once per object; objects run
in parallel worker processes.

Resumable and safe to kill: every shard depends only on the config and its
object index (seeds derive from both, never from worker order), appears
atomically under its final name (`shard.write_shard`), and is validated and
kept on restart. The manifest says `complete: false` until the last shard is
in, so readers refuse a dataset whose generation has not finished. A resume
refuses meshes whose bytes differ from those the first run hashed, and one
run at a time writes a folder (`exclusive`).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import glob
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator

import numpy as np
import tqdm

from jaxsc import atomic
from jaxsc.data import dataset as dataset_lib
from jaxsc.data import objects, queries, shard, uncertain, views
from jaxsc.data.dataset import DatasetConfig, DatasetError
from jaxsc.render import raycast
from jaxsc.shapes import meshes
from jaxsc.shapes.occupancy import OccupancyOracle

# Mixed into the per-object seed sequence so its streams differ from the
# ones that pick procedural mug seeds.
_OBJECT_STREAM = 0x6F626A


def build_object(config: DatasetConfig, index: int,
                 source: dict) -> tuple[dict[str, np.ndarray], dict]:
  """The arrays and header of one object's shard.

  Args:
    config: the dataset config.
    index: the object's index.
    source: its source (`objects.object_sources`).

  Returns:
    arrays: shard members (see `dataset.py`); empty for a refused mesh.
    meta: the shard header; `refused` holds the reason for a mesh that
      cannot be made watertight.
  """
  meta = {"format_version": dataset_lib.FORMAT_VERSION,
          "config_hash": dataset_lib.config_hash(config), "object": index,
          "source": source, "num_views": 0, "num_queries": 0}
  try:
    shape = objects.make_shape(source)
  except meshes.MeshError as e:
    return {}, {**meta, "refused": str(e)}
  query_seed, view_seeds = object_seeds(config, index)
  points, kinds = queries.sample_queries(
    shape.mesh, np.random.default_rng(query_seed), config.queries)
  oracle = OccupancyOracle(shape.mesh)
  renderer = raycast.Renderer(shape.mesh)
  labeller = uncertain.RegionLabeller(
    shape, points, kinds == queries.QueryKind.UNIFORM, oracle, renderer,
    config.uncertain)
  inside = oracle.contains(points)
  arrays = {"queries": points, "kinds": kinds,
            "occupancy": np.packbits(inside)}
  if shape.handle_mesh is not None:
    # Exact handle-coverage metrics need the handle's share of the solid.
    arrays["handle"] = np.packbits(
      inside & OccupancyOracle(shape.handle_mesh).contains(points))
  rendered = [random_view(config, shape, np.random.default_rng(s), renderer)
              for s in view_seeds]
  regions = [labeller.region(v) for v in rendered]
  arrays.update(_view_arrays(rendered, regions))
  meta.update(
    name=shape.name, params=shape.params,
    axis_point=np.asarray(shape.axis_point).tolist(),
    axis_dir=np.asarray(shape.axis_dir).tolist(),
    handle_angle=shape.handle_angle, num_views=len(rendered),
    num_queries=len(points),
    view_status={s: sum(r.status == s for r in regions)
                 for s in dataset_lib.VIEW_STATUS})
  return arrays, meta


def object_seeds(config: DatasetConfig, index: int
                 ) -> tuple[np.random.SeedSequence,
                            list[np.random.SeedSequence]]:
  """`(query seed, [seed of each view])` of object `index`: what rebuilds
  its views exactly (`jaxsc.evaluation.uncertain_truth`)."""
  seeds = np.random.SeedSequence([config.seed, index, _OBJECT_STREAM])
  query_seed, *view_seeds = seeds.spawn(1 + config.views_per_object)
  return query_seed, view_seeds


def drawn_hidden(config: DatasetConfig, view: int) -> bool:
  """Whether stored view `view` was drawn from `config.hidden_view`.

  `random_view` decides with the first number of the view's generator, so
  the view's seed tells without rendering anything.

  Args:
    config: the dataset's config.
    view: the view's global index (`object * views_per_object + j`).
  """
  obj, j = divmod(int(view), config.views_per_object)
  seed = object_seeds(config, obj)[1][j]
  return bool(np.random.default_rng(seed).random() < config.hidden_fraction)


def random_view(config: DatasetConfig, shape, rng: np.random.Generator,
                renderer: raycast.Renderer) -> views.View:
  """One view drawn from the config's mix of uniform and handle-hidden
  view distributions (`DatasetConfig.hidden_fraction`)."""
  hidden = rng.random() < config.hidden_fraction
  view_config = config.hidden_view if hidden else config.view
  size = shape.params.get("size_m")
  if size is not None:
    # A family with metric sizes (vessels) is seen at its own size, +-10 %.
    view_config = dataclasses.replace(
      view_config, size=(0.9 * float(size), 1.1 * float(size)))
  return views.synthesize_view(shape, rng, view_config, renderer)


def _view_arrays(rendered: list, regions: list) -> dict[str, np.ndarray]:
  """Shard members of an object's views."""
  out = {
    "views/world_to_camera": np.stack([v.world_to_camera for v in rendered]),
    "views/object_to_world": np.stack([v.object_to_world for v in rendered]),
    "views/camera_to_gravity": np.stack([v.camera_to_gravity
                                         for v in rendered]),
    "views/intrinsics": np.array([
      [v.intrinsics.fx, v.intrinsics.fy, v.intrinsics.cx, v.intrinsics.cy,
       v.intrinsics.width, v.intrinsics.height] for v in rendered]),
    "views/status": np.array([dataset_lib.VIEW_STATUS.index(r.status)
                              for r in regions], np.uint8),
    "views/num_consistent": np.array([r.consistent.sum() for r in regions],
                                     np.int16),
    "views/handle_azimuth": np.array([v.handle_azimuth for v in rendered],
                                     np.float32),
    "views/elevation": np.array([v.elevation for v in rendered],
                                np.float32),
  }
  for j, (v, r) in enumerate(zip(rendered, regions, strict=True)):
    out[f"view{j:03d}/points"] = v.points_cam.astype(np.float32)
    out[f"view{j:03d}/normals"] = v.normals_cam.astype(np.float16)
    out[f"view{j:03d}/uncertain"] = (np.packbits(r.uncertain)
                                     if r.uncertain.any()
                                     else np.zeros(0, np.uint8))
  return out


def _shard_entry(root: str, index: int, meta: dict) -> dict:
  """The manifest's record of a written shard."""
  path = os.path.join(root, dataset_lib.shard_name(index))
  entry = {"file": dataset_lib.shard_name(index),
           "size": os.path.getsize(path), "sha256": shard.file_sha256(path),
           "name": meta.get("name"), "source": meta["source"],
           "num_views": meta["num_views"],
           "view_status": meta.get("view_status", {})}
  if "refused" in meta:
    entry["refused"] = meta["refused"]
  return entry


def write_object(root: str, config: DatasetConfig, index: int,
                 source: dict) -> dict:
  """Builds and atomically writes one object's shard (a worker's task).

  Returns:
    The manifest entry of the shard, plus `seconds` spent.
  """
  start = time.perf_counter()
  arrays, meta = build_object(config, index, source)
  shard.write_shard(os.path.join(root, dataset_lib.shard_name(index)),
                    arrays, meta)
  return {**_shard_entry(root, index, meta),
          "seconds": time.perf_counter() - start}


def _existing_entry(root: str, config: DatasetConfig, index: int,
                    source: dict) -> dict | None:
  """The entry of a shard a previous run finished, or None to redo it."""
  path = os.path.join(root, dataset_lib.shard_name(index))
  if not os.path.exists(path):
    return None
  try:
    with shard.ShardReader(path) as reader:
      reader.check_all()
      meta = reader.meta
  except DatasetError:
    os.remove(path)
    return None
  if (meta.get("config_hash") != dataset_lib.config_hash(config)
      or meta.get("object") != index or meta.get("source") != source):
    os.remove(path)
    return None
  return _shard_entry(root, index, meta)


def _start_manifest(root: str, config: DatasetConfig,
                    sources: list[dict]) -> dict:
  """Writes (or checks) the manifest of an unfinished generation."""
  path = os.path.join(root, dataset_lib.MANIFEST)
  digest = dataset_lib.config_hash(config)
  if os.path.exists(path):
    manifest = dataset_lib.read_manifest(root, require_complete=False)
    if manifest.get("config_hash") != digest:
      raise DatasetError(
        f"{path}: this directory holds a dataset of another config; pass "
        "the same flags to resume it, or a new --output")
    _check_sources(path, manifest.get("sources", []), sources)
    return manifest
  manifest = {"format": dataset_lib.FORMAT,
              "format_version": dataset_lib.FORMAT_VERSION,
              "generator_version": dataset_lib.GENERATOR_VERSION,
              "config": config.to_json(), "config_hash": digest,
              "complete": False, "sources": sources}
  dataset_lib.write_json(path, manifest)
  return manifest


def _check_sources(path: str, recorded: list[dict],
                   sources: list[dict]) -> None:
  """Refuses to resume when the objects are not those the run started with.

  The config (hence its hash) names the mesh directory, not its content:
  a file edited, added or removed since the first run would pair kept
  shards with other meshes. Refusing, rather than regenerating what
  changed, keeps a resumed dataset what an uninterrupted run over one set
  of meshes gives, and leaves the choice of meshes to the user.

  Raises:
    DatasetError: naming the first object whose source differs.
  """
  if recorded == sources:
    return
  for index in range(max(len(recorded), len(sources))):
    old = recorded[index] if index < len(recorded) else None
    new = sources[index] if index < len(sources) else None
    if old == new:
      continue
    if old and new and old.get("path") == new.get("path") and (
        "sha256" in old):
      what = (f"mesh file {new['path']} changed since this generation "
              f"started (SHA-256 {old['sha256'][:12]}... then, "
              f"{new['sha256'][:12]}... now)")
    elif old and new and old.get("path") == new.get("path"):
      what = (f"it was started by a jaxsc that records no mesh hashes, so "
              f"{new['path']} cannot be checked")
    else:
      what = (f"the mesh directory changed: object {index} was "
              f"{objects.describe(old)}, now {objects.describe(new)}")
    raise DatasetError(
      f"{path}: {what}; kept shards would not match their meshes. Restore "
      "the meshes the run started with, or write to a new --output")


def _split_counts(total: int, fractions) -> list[int]:
  """Train/val/test counts; val and test get >= 1 when total >= 3."""
  val = round(total * fractions[1])
  test = round(total * fractions[2])
  if total >= 3:
    val = max(val, 1) if fractions[1] > 0 else 0
    test = max(test, 1) if fractions[2] > 0 else 0
  return [total - val - test, val, test]


def make_splits(config: DatasetConfig, valid: list[int]) -> dict:
  """Novel-view and novel-instance splits over the valid objects.

  Returns:
    `{protocol: {split: {"objects": [...], "views": [start, stop]}}}`.
  """
  counts = _split_counts(config.views_per_object, config.view_split)
  bounds = np.cumsum([0] + counts)
  novel_view = {name: {"objects": list(valid),
                       "views": [int(bounds[i]), int(bounds[i + 1])]}
                for i, name in enumerate(dataset_lib.SPLITS)}
  order = np.random.default_rng([config.seed, 0x73706C]).permutation(
    np.asarray(valid, np.int64))
  counts = _split_counts(len(valid), config.instance_split)
  bounds = np.cumsum([0] + counts)
  novel_instance = {
    name: {"objects": sorted(int(o) for o in order[bounds[i]:bounds[i + 1]]),
           "views": [0, config.views_per_object]}
    for i, name in enumerate(dataset_lib.SPLITS)}
  return {"novel_view": novel_view, "novel_instance": novel_instance}


def write_dataset(root: str, config: DatasetConfig, workers: int = 2,
                  progress: bool = True,
                  on_shard: Callable[[int], None] | None = None) -> dict:
  """Generates (or resumes) a dataset directory.

  Args:
    root: the output directory (created if needed).
    config: what to generate.
    workers: worker processes; 1 runs everything in this process.
    progress: show a tqdm bar with the ETA.
    on_shard: called with the object index after each shard is written.

  Returns:
    The final manifest.

  Raises:
    DatasetError: if `root` holds a dataset of another config or of other
      meshes, or another run is writing it.
  """
  os.makedirs(os.path.join(root, dataset_lib.OBJECTS_DIR), exist_ok=True)
  with exclusive(root):
    return _write_locked(root, config, workers, progress, on_shard)


@contextlib.contextmanager
def exclusive(root: str) -> Iterator[None]:
  """Holds `root`'s lock (`atomic.exclusive`): one `jaxsc data` run at a
  time writes a folder, or they delete each other's temporary files.

  Raises:
    DatasetError: if another run holds it.
  """
  try:
    with atomic.exclusive(root):
      yield
  except atomic.FolderBusy as err:
    raise DatasetError(
      f"{root}: another `jaxsc data` run is writing this folder ({err}); "
      f"wait for it to end or use another --output") from None


def _write_locked(root: str, config: DatasetConfig, workers: int,
                  progress: bool,
                  on_shard: Callable[[int], None] | None) -> dict:
  """`write_dataset`'s work, with `root`'s lock held."""
  sources = objects.object_sources(config.num_objects, config.seed,
                                   config.mesh_dir, config.up,
                                   config.require_handle, config.family,
                                   config.family_split)
  manifest = _start_manifest(root, config, sources)
  if manifest.get("complete"):
    return manifest
  # A killed writer leaves its temporary file (`jaxsc.atomic` names them
  # `.<shard>.<random>.tmp`); nothing else in the folder ends that way.
  for stale in glob.glob(os.path.join(root, dataset_lib.OBJECTS_DIR,
                                      f"*{shard.TMP_SUFFIX}"),
                         include_hidden=True):
    os.remove(stale)
  entries = {i: e for i, s in enumerate(sources)
             if (e := _existing_entry(root, config, i, s)) is not None}
  todo = [i for i in range(len(sources)) if i not in entries]
  start = time.perf_counter()
  bar = tqdm.tqdm(total=len(sources), initial=len(entries), unit="obj",
                  desc="jaxsc data", disable=not progress, smoothing=0.05)
  with bar:
    for index, entry in _run(root, config, sources, todo, workers):
      entries[index] = entry
      bar.update(1)
      if on_shard is not None:
        on_shard(index)
  return _finish_manifest(root, config, manifest, entries,
                          time.perf_counter() - start)


def _run(root: str, config: DatasetConfig, sources: list[dict],
         todo: list[int], workers: int):
  """Yields `(index, entry)` as shards get written."""
  if workers <= 1 or len(todo) <= 1:
    for i in todo:
      yield i, write_object(root, config, i, sources[i])
    return
  # Spawned workers start clean: no inherited Embree or BLAS threads.
  context = multiprocessing.get_context("spawn")
  with concurrent.futures.ProcessPoolExecutor(
      max_workers=workers, mp_context=context) as pool:
    futures = {pool.submit(write_object, root, config, i, sources[i]): i
               for i in todo}
    try:
      for future in concurrent.futures.as_completed(futures):
        yield futures[future], future.result()
    except BaseException:
      for future in futures:
        future.cancel()
      raise


def _finish_manifest(root: str, config: DatasetConfig, manifest: dict,
                     entries: dict[int, dict], seconds: float) -> dict:
  """Writes the complete manifest: shards, splits and statistics."""
  ordered = [entries[i] for i in range(len(entries))]
  timing = [e.pop("seconds", None) for e in ordered]
  valid = [i for i, e in enumerate(ordered) if "refused" not in e]
  manifest = dict(manifest)
  manifest.update(
    complete=True, shards=ordered, splits=make_splits(config, valid),
    counts={"objects": len(ordered), "valid_objects": len(valid),
            "views": sum(e["num_views"] for e in ordered),
            "view_status": {s: sum(e["view_status"].get(s, 0)
                                   for e in ordered)
                            for s in dataset_lib.VIEW_STATUS}},
    timing={"last_run_seconds": seconds,
            "seconds_per_object": float(np.mean(
              [t for t in timing if t is not None])) if any(
                t is not None for t in timing) else None})
  dataset_lib.write_json(os.path.join(root, dataset_lib.MANIFEST), manifest)
  return manifest
