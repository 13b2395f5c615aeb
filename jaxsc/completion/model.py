"""The Python API: load a model, complete your own captures.

  import jaxsc
  model = jaxsc.load_model("trinary")          # or a path to a .npz
  result = model.complete(points=cloud, gravity=(0, 1, 0))
  result.occupied_mesh, result.uncertain_mesh   # trimesh, your frame
  result.save("out/view_007")
  results = model.complete_many([{"points": a}, {"depth": d, "intrinsics":
                                                 (fx, fy, cx, cy)}])

The pipeline of one view: `prepare` (cleanup, gravity-aligned frame,
resampling, net frame, as in training) -> `grids` (encode, the occupied
and uncertain fields of the method on a dense or multiresolution grid) ->
marching cubes and components -> `CompletionResult` in the caller's frame
and units. Over many views it runs in two stages: a batch's marching cubes
run in a worker thread while the next batch is prepared and its fields
computed (`iter_complete`).

Model files are `jaxsc.models.params_io` `.npz` files (never unpickled).
Beside `model.npz`, an optional `model.json` holds what training does not
store in it: `num_points` (the input size), `threshold` and
`uncertain_threshold` (tau and tau_u tuned on validation views), and
optionally `gradient_of` ("logit" or "prob") and `num_samples`. Without
it, a training run's `config.json` beside the file gives `num_points`.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import hashlib
import json
import pathlib
import time
from collections.abc import (
  Callable,
  Iterable,
  Iterator,
  Mapping,
  Sequence,
  Sized,
)

import numpy as np

from jaxsc.completion import carving, grids, methods, preprocess, sidecar
from jaxsc.completion import settings as settings_lib
from jaxsc.completion.prepare import PreparedView, prepare_view, to_capture
from jaxsc.completion.result import CompletionResult, grid_bounds, voxel_centres
from jaxsc.completion.settings import Settings
from jaxsc.geometry import cameras
from jaxsc.io.errors import InputError
from jaxsc.types import PointCloud

ASSET_DIR = pathlib.Path(__file__).parents[1] / "assets" / "models"
MODEL_NAMES = ("trinary", "binary", "dropout", "vae")
DEFAULT_NUM_POINTS = 3000

def model_path(name_or_path: str | pathlib.Path) -> pathlib.Path:
  """The file of a committed model name, or the path itself."""
  if isinstance(name_or_path, str) and name_or_path in MODEL_NAMES:
    path = ASSET_DIR / f"{name_or_path}.npz"
    if not path.is_file():
      raise InputError(name_or_path, f"the default model is not installed "
                       f"({path} is missing); pass a trained model file, "
                       f"e.g. --model runs/x/model_best.npz")
    return path
  path = pathlib.Path(name_or_path)
  if not path.is_file():
    raise InputError(path, "no such model file" + (
      "" if path.suffix else f"; known model names: {MODEL_NAMES}"))
  return path


def read_metadata(path: pathlib.Path) -> dict:
  """The model's `<stem>.json`, or what its training run's config says."""
  side = path.with_suffix(".json")
  if side.is_file():
    try:
      data = json.loads(side.read_text())
    # ValueError: also a number of over 4300 digits; RecursionError: deep
    # nesting ("[[[[...").
    except (ValueError, RecursionError) as err:
      raise InputError(side, f"corrupt model metadata ({err})") from None
    if not isinstance(data, dict):
      raise InputError(side, "model metadata must be a JSON object")
    return data
  run_config = path.parent / "config.json"
  if run_config.is_file():
    # A run's config is the only record of the input size: a corrupt one
    # must not silently fall back to a default size.
    try:
      data = json.loads(run_config.read_text())
      num_points = int(data["data"]["num_points"])
      if num_points < 1:  # checked here, where the file is known
        raise ValueError(f"num_points {num_points} < 1")
      return {"num_points": num_points}
    except (ValueError, KeyError, TypeError, OverflowError,
            RecursionError) as err:
      raise InputError(run_config, f"corrupt training-run config: no "
                       f"data.num_points ({type(err).__name__}: {err})"
                       ) from None
  return {}


def load_model(name_or_path: str | pathlib.Path) -> Model:
  """Loads a committed model by name or a model file by path.

  Loaded models are cached per file (and its metadata's modification
  time), so loading one again reuses its compiled functions.

  Args:
    name_or_path: "trinary", "binary", "dropout", "vae" (the models in
      `jaxsc/assets/models/`), or a `.npz` written by
      `jaxsc.models.params_io.save_params` (e.g. a run's `model_best.npz`).

  Returns:
    The `Model`.

  Raises:
    InputError: naming the file, if it is missing, corrupt or incompatible.
  """
  path = model_path(name_or_path).resolve()
  name = (name_or_path if isinstance(name_or_path, str)
          and name_or_path in MODEL_NAMES else path.stem)
  stamps = tuple(_stamp(p) for p in (path, path.with_suffix(".json"),
                                     path.parent / "config.json"))
  return _load_model(str(path), name, stamps)


def _stamp(path: pathlib.Path) -> tuple[int, int] | None:
  try:
    stat = path.stat()
  except OSError:
    return None
  return (stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=8)
def _load_model(path: str, name: str, stamps: tuple) -> Model:
  """`load_model` of a resolved path; `stamps` key the cache.

  Where a program store is on (`jaxsc.cli`) and has met this file before,
  the model is not built: its stored programs only need the weights, read
  straight from the file (`Model` builds it on the first trace)."""
  del stamps
  from jaxsc.completion import programs

  path = pathlib.Path(path)
  try:
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
  except OSError as err:
    raise InputError(path, f"cannot read the model file "
                     f"({err.strerror or err})") from None
  metadata = read_metadata(path)
  store = programs.current()
  layout = None if store is None else store.layout(digest)
  if layout is not None:
    model = Model.from_layout(layout, path=path, name=name,
                              metadata=metadata, digest=digest)
    if model is not None:
      return model
  module, config = _read_model(path)
  model = Model(module, config, path=path, name=name, metadata=metadata,
                digest=digest)
  if store is not None:
    store.store_layout(digest, model.layout())
  return model


def _read_model(path: pathlib.Path):
  """`params_io.load_model(path)`, its errors as `InputError`s."""
  from jaxsc.models import params_io

  try:
    return params_io.load_model(path)
  except ValueError as err:
    raise _file_error(path, err) from None


def _file_error(path: pathlib.Path, err: ValueError) -> InputError:
  """The `InputError` of a model file's reader error, which names the file
  itself ("<path>: problem")."""
  return InputError(path, str(err).removeprefix(f"{path}: "))


def default_batch_size(backend: str | None = None,
                       views: int | None = None) -> int:
  """Views per compiled call that serve `backend` best ("cpu", "gpu",
  "tpu"; None: JAX's default backend), for `views` views (None: unknown),
  never more: a short batch is padded to the batch size, so a lone view
  at batch 16 would cost sixteen.

  1 on a CPU: batches of 4 and 16 timed in turns with batch 1 made 1.00x
  and 0.95x its views per second with the trinary method, 1.02x and 0.83x
  with the gradient rule (`benchmarks/bm_complete.py`,
  `batch_speedup_*`, 2026-12-25; docs/benchmarks.md). 16 on an
  accelerator, whose device a single view leaves mostly idle (not
  measured here: no GPU was lent to this project).
  """
  import jax

  size = 1 if (backend or jax.default_backend()) == "cpu" else 16
  return size if views is None else max(1, min(size, views))


class Model:
  """A loaded occupancy model with its completion methods.

  Attributes:
    name: the model's name (asset name or file stem).
    path: its file.
    config: the model config (`jaxsc.models.factory`).
    metadata: its `<stem>.json` (see the module docstring).
    num_points: input points per view.
    padding: the net cube's padding.
    default_method: the method `complete` uses unless told otherwise.
    functions, params: the model's pure queries and their first argument
      (`jaxsc.models.occupancy`), for gradients and custom queries; a
      model loaded through a program store (`from_layout`) is built when
      a query first traces or `params` is first read.
  """

  def __init__(self, module, config: Mapping, *, path: pathlib.Path,
               name: str, metadata: Mapping | None = None,
               digest: str | None = None):
    import jax

    from jaxsc.models import kernels, occupancy

    # The backend's kernels (on CPU the layers as built).
    self._kernels = kernels.for_backend()
    kernels.apply(module, self._kernels)
    built = occupancy.occupancy_functions(module)
    self._setup(config, path=path, name=name, metadata=metadata,
                digest=digest, build=lambda: built,
                leaves=tuple(jax.tree.leaves(built[1])),
                num_classes=built[0].num_classes, padding=built[0].padding)

  @classmethod
  def from_layout(cls, layout: Mapping, *, path: pathlib.Path, name: str,
                  metadata: Mapping | None, digest: str) -> Model | None:
    """The model of a file whose layout (`Model.layout`) a program store
    kept, its weights read from the file and the module not built until a
    query traces; None if the file's arrays no longer match the layout.

    Raises:
      InputError: naming the file, if it does not read.
    """
    import jax

    from jaxsc.models import archive, kernels, occupancy

    try:
      arrays, config = archive.read(path)
    except ValueError as err:
      raise _file_error(path, err) from None
    try:
      names = [str(n) for n in layout["names"]]
      specs = [(tuple(shape), str(dtype)) for shape, dtype
               in zip(layout["shapes"], layout["dtypes"], strict=True)]
      head = int(layout["num_classes"]), float(layout["padding"])
    except (KeyError, TypeError, ValueError):
      return None
    found = {name: (value.shape, str(value.dtype))
             for name, value in arrays.items()}
    if sorted(names) != sorted(found) or len(specs) != len(names) or any(
        found[n] != spec for n, spec in zip(names, specs, strict=True)):
      return None
    model = cls.__new__(cls)
    model._kernels = kernels.for_backend()

    def build():
      module, _ = _read_model(path)
      kernels.apply(module, model._kernels)
      built = occupancy.occupancy_functions(module)
      if model._layout_names(built[1]) != names:
        raise RuntimeError(f"{path}: the stored parameter order does not "
                           f"match the model's; clear the jaxsc cache")
      return built

    # device_put: see params_io.load_model.
    model._setup(config, path=path, name=name, metadata=metadata,
                 digest=digest, build=build,
                 leaves=tuple(jax.device_put(arrays[n]) for n in names),
                 num_classes=head[0], padding=head[1])
    return model

  def _setup(self, config: Mapping, *, path, name, metadata, digest, build,
             leaves: tuple, num_classes: int, padding: float) -> None:
    """What both constructors set; `build` returns `(functions, params)`
    (`occupancy.occupancy_functions`) and runs at most once."""
    import jax

    from jaxsc.models import occupancy

    def eagerly():
      # The first query may come inside a trace (a jit, an export): the
      # model is then built and its weights placed as concrete arrays,
      # never as that trace's values.
      with jax.ensure_compile_time_eval():
        return build()

    self._built = functools.cache(eagerly)
    # The weights as the fields take them: the leaves of `params`.
    self._leaves = leaves
    self._queries = occupancy.with_flat_params(self._built, num_classes,
                                               padding)
    self.config = dict(config)
    self.path = pathlib.Path(path)
    self.name = name
    self.metadata = dict(metadata or {})
    self.arch = str(self.config.get("arch"))
    self.num_classes = int(num_classes)
    self.padding = float(padding)
    self._sidecar = self.path.with_suffix(".json")
    self.num_points = sidecar.integer(self.metadata, "num_points",
                                      DEFAULT_NUM_POINTS, 1, self._sidecar)
    self.num_samples = sidecar.integer(self.metadata, "num_samples", 20, 2,
                                       self._sidecar)
    self.gradient_of = self.metadata.get("gradient_of", "logit")
    if self.gradient_of not in methods.GRADIENT_OF:
      raise InputError(self.path.with_suffix(".json"), (
        f"gradient_of must be one of {methods.GRADIENT_OF}, got "
        f"{self.gradient_of!r}"))
    self.default_method = methods.default_method(self.arch, self.num_classes)
    self._digest = (digest if digest is not None
                    else hashlib.sha256(self.path.read_bytes()).hexdigest())
    self._fields = {}

  @property
  def functions(self):
    """The model's `occupancy.OccupancyFunctions`; their first argument is
    `params` or the tuple of its leaves (`occupancy.with_flat_params`)."""
    return self._queries

  @property
  def params(self):
    """The model's `nnx.State`, the first argument of `functions`."""
    return self._built()[1]

  @staticmethod
  def _layout_names(params) -> list[str]:
    from jaxsc.models import params_io

    return params_io.leaf_names(params)

  def layout(self) -> dict:
    """The file's parameter names, shapes and dtypes in the leaf order of
    `params`, and the head (`num_classes`, `padding`): what
    `from_layout` needs to run stored programs without building the
    model."""
    return {"names": self._layout_names(self.params),
            "shapes": [list(leaf.shape) for leaf in self._leaves],
            "dtypes": [str(leaf.dtype) for leaf in self._leaves],
            "num_classes": self.num_classes, "padding": self.padding}

  @property
  def id(self) -> str:
    """`name:sha256-prefix`, naming these exact weights."""
    return f"{self.name}:{self._digest[:12]}"

  def describe(self) -> dict:
    """The model's record in `result.json`."""
    return {"id": self.id, "path": str(self.path), "arch": self.arch,
            "num_classes": self.num_classes, "num_points": self.num_points,
            "padding": self.padding, "sha256": self._digest}

  def settings(self, *, method: str | None = None,
               threshold: float | None = None,
               uncertain_threshold: float | None = None,
               resolution: int = 128, multires: bool = True,
               frame: str = "input",
               cleanup: preprocess.Cleanup | None = None,
               seed: int = 0,
               operating_point: str | None = None,
               carve: bool = False) -> Settings:
    """Resolves defaults (the model's tuned thresholds) and validates.

    `carve` leaves the space the camera saw as free out of the uncertain
    region (`completion.carving`; off by default: the committed models
    predict no uncertainty there, docs/carving_ablation.md).

    The thresholds come from the model's named operating point
    (`operating_point`: "safe", the pair tuned to cover hidden handles, is
    the default where the model stores one; else "iou", the paper's
    pair of maximum IoU), and `threshold` / `uncertain_threshold` override
    either (the settings then say "custom").

    Raises:
      InputError: if the model cannot run the method, lacks the named
        operating point, or stores a bad one.
      ValueError: for a bad option value.
    """
    method = method or self.default_method
    try:
      description = methods.get(method)
    except ValueError as err:
      raise InputError(self.path, str(err)) from None
    reason = description.incompatibility(self.arch, self.num_classes)
    if reason is not None:
      raise InputError(self.path, reason)
    point, (tau, tau_u) = sidecar.operating_point(
      self.metadata, operating_point, description, self.path)
    if threshold is not None or uncertain_threshold is not None:
      point = "custom"
    tau = float(tau if threshold is None else threshold)
    tau_u = float(tau_u if uncertain_threshold is None
                  else uncertain_threshold)
    description.check_thresholds(tau, tau_u)
    settings_lib.base_resolution(resolution, multires)
    if frame not in settings_lib.FRAMES:
      raise ValueError(f"frame must be one of {settings_lib.FRAMES}, got "
                       f"{frame!r}")
    return Settings(method, tau, tau_u, int(resolution), bool(multires),
                    frame, cleanup or preprocess.Cleanup(), int(seed),
                    point, carve=bool(carve))

  def operating_points(self) -> dict[str, tuple[float, float]]:
    """The model's named `(tau, tau_u)` pairs ("iou", and "safe" where
    `jaxsc sweep` stored one)."""
    return sidecar.operating_points(self.metadata, self._sidecar)

  def fields(self, settings: Settings) -> methods.RegionFields:
    """The jitted fields of a method, built once per thresholds (and
    stored traced where `programs.enable` set a store)."""
    key = (settings.method, settings.threshold, settings.uncertain_threshold)
    if key not in self._fields:
      fields = methods.region_fields(
        self.functions, *key,
        num_samples=self.num_samples, gradient_of=self.gradient_of)
      from jaxsc.completion import programs

      store = programs.current()
      if store is not None:
        fields = self._stored(store, fields, key)
      self._fields[key] = fields
    return self._fields[key]

  def _stored(self, store,
              fields: methods.RegionFields, key: tuple
              ) -> methods.RegionFields:
    """`fields` with each function called through `store` (a
    `programs.ProgramStore`)."""
    # Everything that fixes the traced functions: the model (its digest; the
    # weights themselves are arguments), the metadata that sets the sampling
    # and the gradient, the method and its thresholds, the kernels.
    context = json.dumps({
      "model": self._digest, "config": self.config,
      "metadata": self.metadata, "num_samples": self.num_samples,
      "gradient_of": self.gradient_of, "fields": [repr(v) for v in key],
      "kernels": repr(self._kernels)}, sort_keys=True)
    names = ("prepare", "occupied", "uncertain", "statistic", "outputs",
             "both", "select")
    return dataclasses.replace(fields, **{
      name: store.wrap(getattr(fields, name), name, context)
      for name in names if getattr(fields, name) is not None})

  def complete(self, points=None, *, depth=None, intrinsics=None, mask=None,
               camera_to_world=None, gravity=None, units: str = "m",
               source: str | None = None, **options) -> CompletionResult:
    """Completes one view.

    Args:
      points: `(n, 3)` camera-frame cloud (OpenCV axes) in `units`, also
        an Open3D or trimesh `PointCloud` (duck-typed); or
      depth: `(h, w)` z-depth, float in `units` or uint16 millimetres,
        with `intrinsics` (`Intrinsics`, `(fx, fy, cx, cy)` or a 3x3 K)
        and an optional `(h, w)` bool `mask`.
      camera_to_world: `(4, 4)` camera pose in a z-up world (translation
        in `units`); or
      gravity: `(3,)` gravity in camera coordinates. Without either the
        camera is assumed upright (and the result's warnings say so).
      units: "m", "cm" or "mm": the inputs' and the outputs' unit.
      source: a name for the view in errors and results.
      **options: `Model.settings` keyword arguments (method, threshold,
        uncertain_threshold, resolution, multires, frame, cleanup, seed).

    Returns:
      The `CompletionResult`.
    """
    item = dict(points=points, depth=depth, intrinsics=intrinsics,
                mask=mask, camera_to_world=camera_to_world, gravity=gravity,
                source=source)
    return self.complete_many([item], units=units, batch_size=1,
                              **options)[0]

  def complete_many(self, inputs: Sequence, *, units: str = "m",
                    batch_size: int | None = None,
                    return_errors: bool = False,
                    progress: Callable[[int], None] | None = None,
                    **options) -> list:
    """Completes many views, `batch_size` at a time through one program.

    Every batch has the same shapes (clouds padded to `num_points`, the
    last batch padded with copies), so a call compiles each field once.
    For many views, `iter_complete` streams the results instead of holding
    them all.

    Args:
      inputs: `Capture`s or mappings of `complete`'s keyword arguments.
      units: the unit of mapping inputs (a `Capture` carries its own).
      batch_size: views per compiled call; None: `default_batch_size()`
        for the default backend and `len(inputs)`.
      return_errors: put each failing view's `InputError` in its place
        instead of raising it.
      progress: called with the number of views finished after each batch.
      **options: `Model.settings` keyword arguments.

    Returns:
      One `CompletionResult` (or `InputError`) per input, in order.
    """
    out = [None] * len(inputs)
    for index, result in self.iter_complete(
        inputs, units=units, batch_size=batch_size,
        return_errors=return_errors, **options):
      out[index] = result
      if progress is not None:
        progress(1)
    return out

  def iter_complete(self, inputs: Iterable, *, units: str = "m",
                    batch_size: int | None = None,
                    return_errors: bool = False,
                    **options) -> Iterator[tuple[int, object]]:
    """Completes views as they come, yielding each result when its batch
    is meshed: memory holds two batches (one meshing in a worker thread
    while the next one's fields are computed), however many inputs there
    are.

    Args:
      inputs: an iterable (a generator is fine: it is read at most one
        batch ahead of the results yielded) of `Capture`s or mappings of
        `complete`'s arguments.
      units: the unit of mapping inputs.
      batch_size: views per compiled call; None: `default_batch_size()`
        for the default backend and (a sized `inputs`) its length.
      return_errors: yield a failing view's `InputError` instead of
        raising it.
      **options: `Model.settings` keyword arguments.

    Yields:
      `(index, CompletionResult or InputError)`, `index` the input's
      position; an input that fails to prepare comes out at once, the
      others when their batch is done (so not always in order).
    """
    if batch_size is not None and (not isinstance(batch_size, int)
                                   or batch_size < 1):
      raise ValueError(f"batch_size must be a positive integer, got "
                       f"{batch_size!r}")
    settings = self.settings(**options)
    if batch_size is None:
      batch_size = default_batch_size(
        views=len(inputs) if isinstance(inputs, Sized) else None)
    batch, meshing = [], None
    # One meshing thread: a batch's marching cubes (host) overlap the next
    # batch's preparation and fields (device), so the device waits less.
    with concurrent.futures.ThreadPoolExecutor(
        1, thread_name_prefix="jaxsc-meshing") as pool:
      for index, item in enumerate(inputs):
        # A generator per view: a view's subsample and RANSAC do not
        # depend on its place in the batch.
        rng = np.random.default_rng(settings.seed)
        try:
          batch.append((index, prepare_view(to_capture(item, units),
                                            settings, self.num_points, rng)))
        except InputError as err:
          if not return_errors:
            raise
          yield index, err
        if len(batch) == batch_size:
          meshing = yield from self._advance(pool, batch, settings,
                                             batch_size, meshing)
          batch = []
      if batch:
        meshing = yield from self._advance(pool, batch, settings, batch_size,
                                           meshing)
      if meshing is not None:
        yield from meshing.result()

  def _advance(self, pool: concurrent.futures.Executor, batch: list,
               settings: Settings, batch_size: int,
               previous: concurrent.futures.Future | None
               ) -> Iterator[tuple[int, CompletionResult]]:
    """Computes a batch's fields while the previous batch meshes in `pool`,
    hands this batch's meshing to `pool`, then yields the previous batch's
    `(index, result)`s; returns this batch's meshing future."""
    views = [view for _, view in batch]
    fields = self._batch_fields(views, settings, batch_size)
    future = pool.submit(self._mesh, batch, fields, settings)
    if previous is not None:
      yield from previous.result()
    return future

  def _batch_fields(self, views: list[PreparedView], settings: Settings,
                    batch_size: int) -> grids.RegionGrids:
    """Both fields of one batch of prepared views, padded to `batch_size`
    by repeating the last (one compiled shape for every batch)."""
    padded = views + [views[-1]] * (batch_size - len(views))
    cloud = PointCloud(points=np.stack([v.cloud for v in padded]),
                       mask=np.stack([v.mask for v in padded]))
    return self.region_grids(cloud, settings)

  def _mesh(self, batch: list, fields: grids.RegionGrids,
            settings: Settings) -> list[tuple[int, CompletionResult]]:
    """`(index, result)` of each view of a batch, meshed from its fields."""
    timings = dict(fields.timings, batch_size=len(batch))
    return [(index, self._result(view, fields.occupied[i],
                                 fields.uncertain[i], fields.fields,
                                 settings, timings))
            for i, (index, view) in enumerate(batch)]

  def encode_views(self, cloud: PointCloud, settings: Settings, *,
                   fields: methods.RegionFields | None = None
                   ) -> grids.EncodedViews:
    """Encodes net-frame clouds and means the rule's statistic per view.

    Args:
      cloud: `(b, n, 3)` net-frame points with their `(b, n)` mask.
      settings: from `Model.settings`.
      fields: the method's fields, default `Model.fields(settings)` (pass
        others, e.g. built with another `gradient_of`).

    Returns:
      The `grids.EncodedViews` of the `b` clouds.
    """
    fields = self.fields(settings) if fields is None else fields
    return grids.encode_views(self._leaves, fields, cloud, settings,
                              self.padding)

  def region_grids(self, cloud: PointCloud, settings: Settings
                   ) -> grids.RegionGrids:
    """Encodes net-frame clouds and evaluates both fields on the grid.

    The path of `complete_many` after its preparation, for callers that
    hold net-frame clouds already (evaluation on a dataset, benchmarks).

    Args:
      cloud: `(b, n, 3)` net-frame points with their `(b, n)` mask.
      settings: from `Model.settings`.

    Returns:
      The `grids.RegionGrids` of the `b` clouds.
    """
    return grids.region_grids(self._leaves, self.fields(settings), cloud,
                              settings, self.padding)

  def _result(self, view: PreparedView, occupied: np.ndarray,
              uncertain: np.ndarray, fields, settings: Settings,
              timings: dict) -> CompletionResult:
    """Labels, meshes and points of one view, in its output frame."""
    clock = time.perf_counter()
    if settings.carve:
      uncertain, _ = carving.carve_field(
        uncertain, fields.uncertain_level,
        carving.camera_view(view.cloud, view.mask, view.center, view.scale),
        self.padding)
      timings = dict(timings, carving=time.perf_counter() - clock)
    # uint8 from the start: half the time of np.where's int64 grids.
    labels = (uncertain >= fields.uncertain_level).view(np.uint8) * np.uint8(2)
    labels[occupied >= fields.occupied_level] = 1
    affine = view.net_to_output
    occupied_mesh, uncertain_mesh = grids.region_surfaces(
      occupied, uncertain, fields, settings, padding=self.padding,
      affine=affine)
    centres = voxel_centres(labels, 2, self.padding)
    timings = dict(timings, prepare=view.seconds,
                   meshing=time.perf_counter() - clock)
    return CompletionResult(
      source=view.capture.source, occupied_surface=occupied_mesh,
      uncertain_surface=uncertain_mesh,
      uncertain_points=cameras.apply_transform(affine, centres),
      points=cameras.apply_transform(view.out_from_camera, view.points),
      labels=labels, occupied_field=occupied.astype(np.float32),
      uncertain_field=uncertain.astype(np.float32),
      grid_bounds=grid_bounds(self.padding), net_to_output=affine,
      center=view.center, scale=view.scale,
      camera_to_gravity=view.capture.camera_to_gravity,
      method=settings.method, threshold=settings.threshold,
      uncertain_threshold=settings.uncertain_threshold,
      operating_point=settings.operating_point,
      model=self.describe(), frame=view.frame,
      frame_source=view.capture.frame_source, units=view.capture.units,
      counts=view.counts, timings=timings, warnings=list(view.warnings))
