"""A labelled dataset on disk: its config, manifest, splits and reader.

Layout of a dataset directory (written by `jaxsc.data.generation`):

  manifest.json          format and generator versions, the full config,
                         seeds, counts, per-shard size and SHA-256, splits
  objects/obj_00042.npz  one shard per object (`shard.py`): its canonical
                         query points, their occupancy and every view

A shard holds, for object o with m query points and V views:

  queries (m, 3) f32       canonical query points (`queries.py`)
  kinds (m,) u8            `QueryKind` of each
  occupancy (ceil(m/8),)   bit-packed occupancy (np.packbits)
  handle (ceil(m/8),)      bit-packed: inside the handle part (objects with
                           a known handle only)
  views/world_to_camera, views/object_to_world, views/camera_to_gravity
                           (V, 4, 4) f64 transforms of each view
  views/intrinsics (V, 6)  fx, fy, cx, cy, width, height
  views/status (V,) u8     `VIEW_STATUS` index: why a view has no region
  views/num_consistent (V,) poses consistent with the view
  views/handle_azimuth, views/elevation (V,) f32, radians
  view003/points (k, 3) f32   the rendered cloud, camera frame, metres
  view003/normals (k, 3) f16  its normals (for Algorithm 1's noise)
  view003/uncertain           bit-packed uncertain region over the m
                              points, or empty when the view has none

Queries stay in the canonical frame because occupancy belongs to the object;
the pipeline maps them to a view's frame with `object_to_world`,
`world_to_camera` and `camera_to_gravity`.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import hashlib
import json
import os
import threading
from collections.abc import Iterator

import numpy as np

from jaxsc import atomic
from jaxsc.data import queries as queries_lib
from jaxsc.data import shard as shard_lib
from jaxsc.data import uncertain as uncertain_lib
from jaxsc.data import views as views_lib
from jaxsc.data.shard import DatasetError
from jaxsc.geometry import cameras

FORMAT = "jaxsc-dataset"
# Bump when the shard layout changes (readers refuse other versions) ...
FORMAT_VERSION = 1
# ... and when the same config would generate different data.
GENERATOR_VERSION = 1
MANIFEST = "manifest.json"
OBJECTS_DIR = "objects"
VIEW_STATUS = ("ok", "handle_visible", "too_few_poses", "empty")
PROTOCOLS = ("novel_view", "novel_instance")
SPLITS = ("train", "val", "test")


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
  """Everything that determines a dataset's content.

  Attributes:
    num_objects: objects (procedural mugs, or the first mesh files).
    views_per_object: rendered views of each object.
    seed: root seed; every object and view derives its own from it.
    mesh_dir: directory of mesh files, or None for a procedural family.
    up: the mesh files' up axis ("x", "y" or "z").
    family: the procedural family without `mesh_dir`: "mugs"
      (`shapes.mugs`, the committed models' data) or "vessels"
      (`shapes.vessels`: mugs, jugs, cups, tumblers, bowls, each viewed at
      its own metric size).
    family_split: "vessels" only: "train" ranges or the "stress" split
      drawn from outside them.
    require_handle: procedural only: skip mugs drawn without a handle (the
      paper keeps the 201 ShapeNet mugs that have one).
    view_split: train/val/test fractions of each object's views (novel
      view protocol: same objects, new views).
    instance_split: train/val/test fractions of the objects (novel
      instance protocol; the paper's 70/10/20).
    view: view synthesis distributions.
    hidden_view: the distribution of the `hidden_fraction` of views drawn
      from the side opposite the handle at low elevation. Uniform views see
      the handle (so get no uncertain region) about nine times in ten; the
      mix gives the trinary head uncertain regions in ~35 % of views.
    hidden_fraction: share of views drawn from `hidden_view`.
    queries: query point counts and distributions.
    uncertain: uncertain-region constants.
  """

  num_objects: int = 200
  views_per_object: int = 50
  seed: int = 0
  mesh_dir: str | None = None
  up: str = "z"
  family: str = "mugs"
  family_split: str = "train"
  require_handle: bool = True
  view_split: tuple[float, float, float] = (0.8, 0.1, 0.1)
  instance_split: tuple[float, float, float] = (0.7, 0.1, 0.2)
  view: views_lib.ViewConfig = views_lib.ViewConfig()
  hidden_view: views_lib.ViewConfig = views_lib.ViewConfig(
    azimuth_deg=(120.0, 240.0), elevation_deg=(10.0, 45.0))
  hidden_fraction: float = 0.5
  queries: queries_lib.QueryConfig = queries_lib.QueryConfig()
  uncertain: uncertain_lib.UncertainConfig = (
    uncertain_lib.UncertainConfig())

  def __post_init__(self):
    if self.num_objects < 1 or self.views_per_object < 1:
      raise ValueError(f"DatasetConfig: num_objects and views_per_object "
                       f"must be >= 1, got {self.num_objects}, "
                       f"{self.views_per_object}")
    for name in ("view_split", "instance_split"):
      fractions = getattr(self, name)
      if len(fractions) != 3 or min(fractions) < 0 or abs(
          sum(fractions) - 1) > 1e-6:
        raise ValueError(f"DatasetConfig.{name} must be three fractions "
                         f"summing to 1, got {fractions}")
    if self.family not in ("mugs", "vessels"):
      raise ValueError(f"DatasetConfig.family must be 'mugs' or 'vessels', "
                       f"got {self.family!r}")
    if self.family_split not in ("train", "stress"):
      raise ValueError(f"DatasetConfig.family_split must be 'train' or "
                       f"'stress', got {self.family_split!r}")
    if not 0.0 <= self.hidden_fraction <= 1.0:
      raise ValueError(f"DatasetConfig.hidden_fraction must lie in [0, 1], "
                       f"got {self.hidden_fraction}")

  def to_json(self) -> dict:
    """The config as plain JSON types."""
    return json.loads(json.dumps(dataclasses.asdict(self)))

  @classmethod
  def from_json(cls, data: dict) -> DatasetConfig:
    """Rebuilds a config from `to_json` output.

    Raises:
      DatasetError: if a field is unknown or a value is invalid.
    """
    try:
      data = _tuples(data)
      return cls(view=_view_config(data.pop("view")),
                 hidden_view=_view_config(data.pop("hidden_view")),
                 queries=queries_lib.QueryConfig(**data.pop("queries")),
                 uncertain=uncertain_lib.UncertainConfig(
                   **data.pop("uncertain")), **data)
    except (TypeError, KeyError, ValueError) as e:
      raise DatasetError(f"invalid dataset config ({e})") from e


def _view_config(data: dict) -> views_lib.ViewConfig:
  data = dict(data)
  data["intrinsics"] = cameras.Intrinsics(**data["intrinsics"])
  return views_lib.ViewConfig(**data)


def _tuples(value):
  """JSON lists back to tuples (frozen configs hold tuples)."""
  if isinstance(value, list):
    return tuple(_tuples(v) for v in value)
  if isinstance(value, dict):
    return {k: _tuples(v) for k, v in value.items()}
  return value


def config_hash(config: DatasetConfig) -> str:
  """A short digest of everything that determines the data."""
  text = json.dumps({"config": config.to_json(),
                     "generator": GENERATOR_VERSION}, sort_keys=True)
  return hashlib.sha256(text.encode()).hexdigest()[:16]


def shard_name(index: int) -> str:
  """Relative path of object `index`'s shard."""
  return os.path.join(OBJECTS_DIR, f"obj_{index:05d}.npz")


def write_json(path: str, data: dict) -> None:
  """Writes JSON atomically (temporary name, then rename)."""
  atomic.write_text(path, json.dumps(data, indent=1, sort_keys=True),
                    sync=True)


def read_manifest(root: str, require_complete: bool = True) -> dict:
  """Reads and checks a dataset's manifest.

  Args:
    root: the dataset directory.
    require_complete: refuse a dataset whose generation has not finished.

  Returns:
    The manifest dict.

  Raises:
    DatasetError: missing, unreadable, another format or version, or
      incomplete.
  """
  path = os.path.join(root, MANIFEST)
  if not os.path.isfile(path):
    raise DatasetError(f"{path}: no manifest; not a jaxsc dataset (write "
                       "one with `jaxsc data --output=...`)")
  try:
    with open(path) as f:
      manifest = json.load(f)
  except (OSError, json.JSONDecodeError) as e:
    raise DatasetError(f"{path}: unreadable manifest ({e})") from e
  if manifest.get("format") != FORMAT:
    raise DatasetError(f"{path}: not a {FORMAT} manifest")
  if manifest.get("format_version") != FORMAT_VERSION:
    raise DatasetError(
      f"{path}: dataset format version {manifest.get('format_version')}, "
      f"this jaxsc reads version {FORMAT_VERSION}; regenerate it")
  if require_complete and not manifest.get("complete"):
    raise DatasetError(
      f"{path}: generation has not finished; run the same `jaxsc data` "
      "command again to resume it")
  return manifest


@dataclasses.dataclass(frozen=True)
class ViewRecord:
  """One stored view; see the module docstring for the arrays.

  Attributes:
    object_index: the object it shows.
    view_index: its index among the object's views.
    points: `(k, 3)` float32 camera-frame cloud.
    normals: `(k, 3)` float32 normals.
    intrinsics: the camera.
    world_to_camera, object_to_world, camera_to_gravity: `(4, 4)`.
    uncertain: `(m,)` bool uncertain region over the object's queries.
    status: one of `VIEW_STATUS`.
  """

  object_index: int
  view_index: int
  points: np.ndarray
  normals: np.ndarray
  intrinsics: cameras.Intrinsics
  world_to_camera: np.ndarray
  object_to_world: np.ndarray
  camera_to_gravity: np.ndarray
  uncertain: np.ndarray
  status: str

  @property
  def object_to_gravity(self) -> np.ndarray:
    """`(4, 4)` canonical object frame -> gravity-aligned frame."""
    return (self.camera_to_gravity @ self.world_to_camera
            @ self.object_to_world)


@dataclasses.dataclass(frozen=True)
class ObjectRecord:
  """One stored object's query points.

  Attributes:
    queries: `(m, 3)` float32 canonical points.
    kinds: `(m,)` uint8 `QueryKind`.
    occupancy: `(m,)` bool.
    meta: the shard header (name, shape parameters, source, axis).
    handle: `(m,)` bool, queries inside the object's handle part, or None
      where the object has no known handle (mesh files, older datasets).
  """

  queries: np.ndarray
  kinds: np.ndarray
  occupancy: np.ndarray
  meta: dict
  handle: np.ndarray | None = None


class Dataset:
  """Reads a complete dataset; safe to pickle into grain workers.

  Args:
    root: the dataset directory.
    max_open: shards kept open (and objects kept decoded) per process.

  Raises:
    DatasetError: if the manifest is missing, incompatible or incomplete.
  """

  def __init__(self, root: str, max_open: int = 16):
    self.root = root
    self.manifest = read_manifest(root)
    self.config = DatasetConfig.from_json(self.manifest["config"])
    self.views_per_object = self.config.views_per_object
    self._max_open = max_open
    self._reset_caches()

  def _reset_caches(self) -> None:
    # Grain reads with several threads; the LRU caches need one lock.
    self._lock = threading.RLock()
    self._shards: collections.OrderedDict = collections.OrderedDict()
    self._objects: collections.OrderedDict = collections.OrderedDict()
    # Threads reading each open reader outside the lock (`view`): a reader
    # the cache evicts is closed by its last user, not under a reader's
    # feet (a closed zip reads as a corrupt shard).
    self._users: collections.Counter = collections.Counter()

  def __getstate__(self) -> dict:
    state = dict(self.__dict__)
    for name in ("_lock", "_shards", "_objects", "_users"):
      del state[name]
    return state

  def __setstate__(self, state: dict) -> None:
    self.__dict__.update(state)
    self._reset_caches()

  @property
  def num_objects(self) -> int:
    """Objects in the dataset, refused meshes included."""
    return len(self.manifest["shards"])

  def split(self, protocol: str, name: str) -> np.ndarray:
    """Global view indices (`object * views_per_object + view`) of a split.

    Args:
      protocol: "novel_view" or "novel_instance".
      name: "train", "val" or "test".

    Returns:
      `(k,)` int64, ascending.
    """
    if protocol not in PROTOCOLS or name not in SPLITS:
      raise ValueError(f"split: protocol must be one of {PROTOCOLS} and "
                       f"name one of {SPLITS}, got {protocol!r}, {name!r}")
    entry = self.manifest["splits"][protocol][name]
    objects = np.asarray(entry["objects"], np.int64)
    views = np.arange(*entry["views"], dtype=np.int64)
    return (objects[:, None] * self.views_per_object
            + views[None, :]).ravel()

  @contextlib.contextmanager
  def _reader(self, obj: int) -> Iterator[shard_lib.ShardReader]:
    """Object `obj`'s open reader, kept open until the block ends.

    Members are read outside the lock so that threads read in parallel;
    the count of users keeps an evicted reader open until they are done.
    """
    with self._lock:
      reader = self._open(obj)
      self._users[reader] += 1
    try:
      yield reader
    finally:
      with self._lock:
        self._users[reader] -= 1
        if not self._users[reader]:
          del self._users[reader]
          if self._shards.get(obj) is not reader:
            reader.close()

  def _open(self, obj: int) -> shard_lib.ShardReader:
    if obj in self._shards:
      self._shards.move_to_end(obj)
      return self._shards[obj]
    if not 0 <= obj < self.num_objects:
      raise IndexError(f"object {obj} out of range [0, {self.num_objects})")
    entry = self.manifest["shards"][obj]
    path = os.path.join(self.root, entry["file"])
    reader = shard_lib.ShardReader(path, expected_size=entry["size"])
    if reader.meta.get("config_hash") != self.manifest["config_hash"]:
      raise DatasetError(f"{path}: shard belongs to another dataset config")
    self._shards[obj] = reader
    if len(self._shards) > self._max_open:
      evicted = self._shards.popitem(last=False)[1]
      # One in use is closed by its last user (`_reader`).
      if not self._users[evicted]:
        del self._users[evicted]
        evicted.close()
    return reader

  def object_meta(self, obj: int) -> dict:
    """Object `obj`'s shard header (name, shape parameters, source, axis),
    without decoding its query points."""
    with self._lock:
      return self._open(obj).meta

  def object(self, obj: int) -> ObjectRecord:
    """The query points of object `obj` (decoded once per process)."""
    with self._lock:
      return self._decode_object(obj)

  def _decode_object(self, obj: int) -> ObjectRecord:
    if obj in self._objects:
      self._objects.move_to_end(obj)
      return self._objects[obj]
    reader = self._open(obj)
    queries = reader["queries"]
    occupancy = np.unpackbits(reader["occupancy"],
                              count=len(queries)).astype(bool)
    handle = (np.unpackbits(reader["handle"], count=len(queries)).astype(bool)
              if "handle" in reader.names else None)
    record = ObjectRecord(queries=queries, kinds=reader["kinds"],
                          occupancy=occupancy, meta=reader.meta,
                          handle=handle)
    self._objects[obj] = record
    if len(self._objects) > self._max_open:
      self._objects.popitem(last=False)
    return record

  def view(self, index: int) -> ViewRecord:
    """The stored view of global index `index`."""
    obj, j = divmod(int(index), self.views_per_object)
    with self._reader(obj) as reader:
      return self._read_view(reader, obj, j)

  @staticmethod
  def _read_view(reader: shard_lib.ShardReader, obj: int,
                 j: int) -> ViewRecord:
    if j >= reader.meta["num_views"]:
      raise DatasetError(f"{reader.path}: object {obj} has no view {j} "
                         f"({reader.meta.get('refused', 'no views')})")
    m = reader.meta["num_queries"]
    packed = reader[f"view{j:03d}/uncertain"]
    uncertain = (np.unpackbits(packed, count=m).astype(bool) if packed.size
                 else np.zeros(m, bool))
    fx, fy, cx, cy, w, h = reader["views/intrinsics"][j]
    return ViewRecord(
      object_index=obj, view_index=j,
      points=reader[f"view{j:03d}/points"],
      normals=reader[f"view{j:03d}/normals"].astype(np.float32),
      intrinsics=cameras.Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy,
                                    width=int(w), height=int(h)),
      world_to_camera=reader["views/world_to_camera"][j],
      object_to_world=reader["views/object_to_world"][j],
      camera_to_gravity=reader["views/camera_to_gravity"][j],
      uncertain=uncertain,
      status=VIEW_STATUS[reader["views/status"][j]])

  def labels(self, index: int) -> np.ndarray:
    """`(m,)` uint8 labels (0 free, 1 occupied, 2 uncertain) of a view."""
    view = self.view(index)
    return uncertain_lib.labels_of(self.object(view.object_index).occupancy,
                                   view.uncertain)

  def verify(self) -> None:
    """Checks every shard's size and SHA-256 against the manifest.

    Raises:
      DatasetError: naming the first shard that differs.
    """
    for entry in self.manifest["shards"]:
      path = os.path.join(self.root, entry["file"])
      shard_lib.ShardReader(path, expected_size=entry["size"]).close()
      if shard_lib.file_sha256(path) != entry["sha256"]:
        raise DatasetError(f"{path}: corrupt shard (SHA-256 differs from "
                           "the manifest)")
