"""The Python API: load a model, complete your own captures.

  import jaxsc
  model = jaxsc.load_model("trinary")          # or a path to a .npz
  result = model.complete(points=cloud, gravity=(0, 1, 0))
  result.occupied_mesh, result.uncertain_mesh   # trimesh, your frame
  result.save("out/view_007")
  results = model.complete_many([{"points": a}, {"depth": d, "intrinsics":
                                                 (fx, fy, cx, cy)}])

The pipeline of one view: camera frame -> cleanup (`preprocess`) ->
gravity-aligned frame (`geometry.frames`) -> resampled or padded to the
model's input size -> net frame (bbox centre, max extent of the kept
points, as in training) -> encode ->
occupied and uncertain fields on a (multiresolution) grid (`methods`) ->
marching cubes -> components -> the caller's frame and units.

Model files are `jaxsc.models.params_io` `.npz` files (never unpickled).
Beside `model.npz`, an optional `model.json` holds what training does not
store in it: `num_points` (the input size), `threshold` and
`uncertain_threshold` (tau and tau_u tuned on validation views), and
optionally `gradient_of` ("logit" or "prob") and `num_samples`. Without
it, a training run's `config.json` beside the file gives `num_points`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import pathlib
import time
from collections.abc import Callable, Mapping, Sequence

import jax
import numpy as np

from jaxsc import methods, preprocess
from jaxsc.geometry import cameras, frames
from jaxsc.io import capture as capture_lib
from jaxsc.io.errors import InputError
from jaxsc.meshing import components, grid, marching, multiresolution
from jaxsc.result import CompletionResult, grid_bounds, voxel_centres
from jaxsc.types import PointCloud

ASSET_DIR = pathlib.Path(__file__).parent / "assets" / "models"
MODEL_NAMES = ("trinary", "binary", "dropout", "vae")
FRAMES = ("input", "world")
DEFAULT_NUM_POINTS = 3000
# One chunk size for every grid call, so each field compiles once.
CHUNK_SIZE = 16384
BASE_RESOLUTION = 32
REFERENCE_RESOLUTION = 32
# Multiresolution also refines coarse cells whose occupancy logits come
# within this much of the level: a handle thinner than a 32^3 cell shows
# only as corners just below it. With 1 logit the committed trinary model's
# multiresolution grids equal its dense ones on test views, for 0.4 % more
# points (the uncertain fields are masked, flat outside: no margin).
OCCUPIED_MARGIN = 1.0
# The official uncertain-mesh filter drops components under 1000 faces at
# 128^3; face counts scale with the square of the resolution.
_MIN_FACES_AT_128 = 1000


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
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
      raise InputError(side, f"corrupt model metadata ({err})") from None
    if not isinstance(data, dict):
      raise InputError(side, "model metadata must be a JSON object")
    return data
  run_config = path.parent / "config.json"
  if run_config.is_file():
    try:
      data = json.loads(run_config.read_text())
      return {"num_points": int(data["data"]["num_points"])}
    except (ValueError, KeyError, TypeError):
      pass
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
  """`load_model` of a resolved path; `stamps` key the cache."""
  del stamps
  from jaxsc.models import params_io

  path = pathlib.Path(path)
  try:
    module, config = params_io.load_model(path)
  except ValueError as err:
    text = str(err)
    prefix = f"{path}: "
    raise InputError(path, text[len(prefix):] if text.startswith(prefix)
                     else text) from None
  return Model(module, config, path=path, name=name,
               metadata=read_metadata(path))


@dataclasses.dataclass(frozen=True)
class Settings:
  """How a call completes its views (resolved defaults, validated).

  Attributes:
    method: one of `methods.METHODS`.
    threshold: tau.
    uncertain_threshold: tau_u.
    resolution: voxels per axis of the output grid.
    multires: refine near the surfaces only (else a dense grid).
    frame: "input" (the capture's camera frame) or "world" (its
      camera_to_world frame, else the gravity-aligned frame).
    cleanup: the `preprocess.Cleanup` steps; its crop box is in the
      output frame and units, its other lengths in metres.
    seed: seeds resampling, RANSAC and the stochastic passes.
  """

  method: str
  threshold: float
  uncertain_threshold: float
  resolution: int = 128
  multires: bool = True
  frame: str = "input"
  cleanup: preprocess.Cleanup = preprocess.Cleanup()
  seed: int = 0


def base_resolution(resolution: int, multires: bool) -> int:
  """The first level of multiresolution evaluation; checks `resolution`."""
  if not isinstance(resolution, int | np.integer) or resolution < 8:
    raise ValueError(f"resolution must be an integer >= 8, got "
                     f"{resolution!r}")
  base = min(BASE_RESOLUTION, int(resolution))
  ratio = resolution // base
  if multires and (ratio * base != resolution or ratio & (ratio - 1)):
    raise ValueError(f"resolution {resolution} cannot be refined from "
                     f"{base}^3 by doubling (use 32, 64, 128, 256, ...), or "
                     f"evaluate densely (--nomultires)")
  return base


@dataclasses.dataclass(frozen=True)
class EncodedViews:
  """A batch of views encoded for one method.

  Attributes:
    fields: the method's `methods.RegionFields`.
    state: what `fields.prepare` returned (feature fields or samples).
    reference: `(b, 1)` per-view mean of the rule's statistic over the
      reference grid (zeros when the rule needs none).
    timings: seconds of each stage.
  """

  fields: methods.RegionFields
  state: object
  reference: np.ndarray
  timings: dict


@dataclasses.dataclass(frozen=True)
class RegionGrids:
  """Both fields of a batch of views on the output grid.

  Attributes:
    fields: the method's `methods.RegionFields`.
    state: what `fields.prepare` returned (feature fields or samples).
    reference: `(b, 1)` per-view mean of the rule's statistic over the
      reference grid (zeros when the rule needs none).
    occupied: `(b, r, r, r)` float32 occupied field (net-frame grid).
    uncertain: `(b, r, r, r)` float32 uncertain field.
    timings: seconds of each stage.
  """

  fields: methods.RegionFields
  state: object
  reference: np.ndarray
  occupied: np.ndarray
  uncertain: np.ndarray
  timings: dict


def region_meshes(occupied: np.ndarray, uncertain: np.ndarray,
                  fields: methods.RegionFields, settings: Settings, *,
                  padding: float, affine=None):
  """The occupied and the uncertain mesh of one view's grids.

  Marching cubes at the fields' levels; the uncertain mesh of the binary,
  dropout and VAE methods drops small components as the official code.

  Args:
    occupied: `(r, r, r)` occupied field of one view.
    uncertain: `(r, r, r)` uncertain field.
    fields: the method's fields (their levels).
    settings: the method and the resolution.
    padding: the grid's cube side is `1 + padding`.
    affine: optional `(4, 4)` net frame -> output frame.

  Returns:
    `(occupied_mesh, uncertain_mesh)` trimeshes.
  """
  occupied_mesh = marching.extract_mesh(
    occupied, fields.occupied_level, padding=padding, affine=affine)
  uncertain_mesh = marching.extract_mesh(
    uncertain, fields.uncertain_level, padding=padding, affine=affine)
  if settings.method in methods.FILTERED_METHODS:
    min_faces = round(_MIN_FACES_AT_128 * (settings.resolution / 128) ** 2)
    uncertain_mesh = components.filter_components(
      uncertain_mesh, min_faces=min_faces, min_fraction=0.5)
  return occupied_mesh, uncertain_mesh


@dataclasses.dataclass(frozen=True)
class _View:
  """One capture made ready for the network."""

  capture: capture_lib.Capture
  points: np.ndarray        # (k, 3) cleaned camera-frame points, metres
  cloud: np.ndarray         # (n, 3) float32 net frame, padded
  mask: np.ndarray          # (n,) bool
  center: np.ndarray
  scale: float
  net_to_output: np.ndarray
  out_from_camera: np.ndarray
  frame: str
  counts: dict
  warnings: tuple[str, ...]
  seconds: float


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
  """

  def __init__(self, module, config: Mapping, *, path: pathlib.Path,
               name: str, metadata: Mapping | None = None):
    from jaxsc.models import occupancy

    self.functions, self.params = occupancy.occupancy_functions(module)
    self.config = dict(config)
    self.path = pathlib.Path(path)
    self.name = name
    self.metadata = dict(metadata or {})
    self.arch = str(self.config.get("arch"))
    self.num_classes = self.functions.num_classes
    self.padding = self.functions.padding
    self.num_points = int(self.metadata.get("num_points", DEFAULT_NUM_POINTS))
    if self.num_points < 1:
      raise InputError(self.path, f"num_points must be >= 1, got "
                       f"{self.num_points}")
    self.default_method = methods.default_method(self.arch, self.num_classes)
    self._digest = hashlib.sha256(self.path.read_bytes()).hexdigest()
    self._fields = {}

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
               seed: int = 0) -> Settings:
    """Resolves defaults (the model's tuned thresholds) and validates.

    Raises:
      InputError: if the model cannot run the method.
      ValueError: for a bad option value.
    """
    method = method or self.default_method
    reason = methods.compatible(method, self.arch, self.num_classes)
    if reason is not None:
      raise InputError(self.path, reason)
    tau, tau_u = methods.DEFAULT_THRESHOLDS[method]
    tau = float(self.metadata.get("threshold", tau) if threshold is None
                else threshold)
    tau_u = float(self.metadata.get("uncertain_threshold", tau_u)
                  if uncertain_threshold is None else uncertain_threshold)
    methods.check_thresholds(method, tau, tau_u)
    base_resolution(resolution, multires)
    if frame not in FRAMES:
      raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    return Settings(method, tau, tau_u, int(resolution), bool(multires),
                    frame, cleanup or preprocess.Cleanup(), int(seed))

  def fields(self, settings: Settings) -> methods.RegionFields:
    """The jitted fields of a method, built once per thresholds."""
    key = (settings.method, settings.threshold, settings.uncertain_threshold)
    if key not in self._fields:
      self._fields[key] = methods.region_fields(
        self.functions, *key,
        num_samples=int(self.metadata.get("num_samples", 20)),
        gradient_of=str(self.metadata.get("gradient_of", "logit")))
    return self._fields[key]

  def complete(self, points=None, *, depth=None, intrinsics=None, mask=None,
               camera_to_world=None, gravity=None, units: str = "m",
               source: str | None = None, **options) -> CompletionResult:
    """Completes one view.

    Args:
      points: `(n, 3)` camera-frame cloud (OpenCV axes) in `units`; or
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
                    batch_size: int = 8, return_errors: bool = False,
                    progress: Callable[[int], None] | None = None,
                    **options) -> list:
    """Completes many views, `batch_size` at a time through one program.

    Every batch has the same shapes (clouds padded to `num_points`, the
    last batch padded with copies), so a call compiles each field once.

    Args:
      inputs: `Capture`s or mappings of `complete`'s keyword arguments.
      units: the unit of mapping inputs (a `Capture` carries its own).
      batch_size: views per compiled call.
      return_errors: put each failing view's `InputError` in its place
        instead of raising it.
      progress: called with the number of views finished after each batch.
      **options: `Model.settings` keyword arguments.

    Returns:
      One `CompletionResult` (or `InputError`) per input, in order.
    """
    if not isinstance(batch_size, int) or batch_size < 1:
      raise ValueError(f"batch_size must be a positive integer, got "
                       f"{batch_size!r}")
    settings = self.settings(**options)
    out, ready = [None] * len(inputs), []
    for index, item in enumerate(inputs):
      # A generator per view: a view's subsample and RANSAC do not depend
      # on its place in the batch.
      rng = np.random.default_rng(settings.seed)
      try:
        ready.append((index, self._prepare(_to_capture(item, units),
                                           settings, rng)))
      except InputError as err:
        if not return_errors:
          raise
        out[index] = err
        if progress is not None:
          progress(1)
    for start in range(0, len(ready), batch_size):
      batch = ready[start:start + batch_size]
      results = self._run([view for _, view in batch], settings, batch_size)
      for (index, _), result in zip(batch, results, strict=True):
        out[index] = result
      if progress is not None:
        progress(len(batch))
    return out

  def _prepare(self, capture: capture_lib.Capture, settings: Settings,
               rng: np.random.Generator) -> _View:
    """Cleanup, frames, normalisation and resampling of one capture."""
    start = time.perf_counter()
    out_from_camera, frame = _output_transform(capture, settings.frame)
    to_gravity = capture.camera_to_gravity
    cleaned = preprocess.clean(
      capture.points, settings.cleanup, source=capture.source,
      units=capture.units, kind=capture.kind, camera_to_gravity=to_gravity,
      gravity_known=capture.frame_source != "assumed upright",
      crop_transform=out_from_camera, rng=rng)
    gravity_points = cameras.apply_transform(to_gravity, cleaned.points)
    # Resample first, then normalise the kept points, as training does
    # (`data.pipeline`: ResampleCloud before ToNetFrame).
    cloud, mask = _fit_size(gravity_points, self.num_points, rng)
    center, scale = frames.net_normalisation(cloud.astype(np.float64), mask)
    cloud = np.where(mask[:, None], frames.to_net(cloud, center, scale),
                     0.0).astype(np.float32)
    counts = dict(cleaned.counts, used=int(mask.sum()))
    net_to_gravity = np.diag([scale, scale, scale, 1.0])
    net_to_gravity[:3, 3] = center
    net_to_output = out_from_camera @ to_gravity.T @ net_to_gravity
    return _View(capture, cleaned.points, cloud, mask, center, float(scale),
                 net_to_output, out_from_camera, frame, counts,
                 capture.warnings + cleaned.warnings,
                 time.perf_counter() - start)

  def _run(self, views: list[_View], settings: Settings,
           batch_size: int) -> list[CompletionResult]:
    """Encodes, evaluates and meshes one batch of prepared views."""
    padded = views + [views[-1]] * (batch_size - len(views))
    cloud = PointCloud(points=np.stack([v.cloud for v in padded]),
                       mask=np.stack([v.mask for v in padded]))
    grids = self.region_grids(cloud, settings)
    return [self._result(view, grids.occupied[i], grids.uncertain[i],
                         grids.fields, settings,
                         dict(grids.timings, batch_size=len(views)))
            for i, view in enumerate(views)]

  def encode_views(self, cloud: PointCloud, settings: Settings, *,
                   fields: methods.RegionFields | None = None
                   ) -> EncodedViews:
    """Encodes net-frame clouds and means the rule's statistic per view.

    Args:
      cloud: `(b, n, 3)` net-frame points with their `(b, n)` mask.
      settings: from `Model.settings`.
      fields: the method's fields, default `Model.fields(settings)` (pass
        others, e.g. built with another `gradient_of`).

    Returns:
      The `EncodedViews` of the `b` clouds.
    """
    fields = self.fields(settings) if fields is None else fields
    batch_size = int(cloud.points.shape[0])
    timings = {}
    clock = time.perf_counter()
    state = fields.prepare(self.params, cloud, jax.random.key(settings.seed))
    jax.block_until_ready(state)
    timings["encode"] = time.perf_counter() - clock
    clock = time.perf_counter()
    reference = self._reference(fields, state, batch_size)
    timings["reference"] = time.perf_counter() - clock
    return EncodedViews(fields, state, reference, timings)

  def region_grids(self, cloud: PointCloud, settings: Settings
                   ) -> RegionGrids:
    """Encodes net-frame clouds and evaluates both fields on the grid.

    The path of `complete_many` after its preprocessing, for callers that
    hold net-frame clouds already (evaluation on a dataset, benchmarks).

    Args:
      cloud: `(b, n, 3)` net-frame points with their `(b, n)` mask.
      settings: from `Model.settings`.

    Returns:
      The `RegionGrids` of the `b` clouds.
    """
    encoded = self.encode_views(cloud, settings)
    fields, state, reference = encoded.fields, encoded.state, encoded.reference
    batch_size = int(cloud.points.shape[0])
    timings = dict(encoded.timings)
    clock = time.perf_counter()
    if not settings.multires:
      # Dense grids want both fields at every point: one network pass, on
      # lattice slabs (features sampled once per axis).
      occupied, uncertain = grid.evaluate_grid(
        lambda lat: fields.both(self.params, state, lat, reference),
        resolution=settings.resolution, padding=self.padding,
        chunk_size=CHUNK_SIZE, batch_size=batch_size, lattice=True)
      timings["grids"] = time.perf_counter() - clock
      return RegionGrids(fields, state, reference,
                         occupied.astype(np.float32),
                         uncertain.astype(np.float32), timings)
    # Both fields start from the same coarse lattice: one network pass.
    lattice = multiresolution.base_lattice(
      settings.resolution, base_resolution(settings.resolution, True),
      self.padding)
    base = fields.both(self.params, state, lattice, reference)
    base = [np.asarray(v).reshape(batch_size, *lattice.shape) for v in base]
    timings["base_grid"] = time.perf_counter() - clock
    clock = time.perf_counter()
    occupied = self._evaluate(
      lambda p: fields.occupied(self.params, state, p),
      fields.occupied_level, settings, batch_size, base[0],
      margin=OCCUPIED_MARGIN)
    timings["occupied_grid"] = time.perf_counter() - clock
    clock = time.perf_counter()
    uncertain = self._evaluate(
      lambda p: fields.uncertain(self.params, state, p, reference),
      fields.uncertain_level, settings, batch_size, base[1])
    timings["uncertain_grid"] = time.perf_counter() - clock
    return RegionGrids(fields, state, reference, occupied, uncertain,
                       timings)

  def _reference(self, fields, state, batch_size: int):
    """`(b, 1)` per-view mean of the rule's statistic on a dense grid."""
    if fields.statistic is None:
      return np.zeros((batch_size, 1), np.float32)
    values = grid.evaluate_grid(
      lambda lat: fields.statistic(self.params, state, lat),
      resolution=REFERENCE_RESOLUTION, padding=self.padding,
      chunk_size=CHUNK_SIZE, batch_size=batch_size, lattice=True)
    return values.reshape(batch_size, -1).mean(axis=1, keepdims=True)

  def _evaluate(self, fn, level: float, settings: Settings,
                batch_size: int, base_values: np.ndarray, *,
                margin: float = 0.0) -> np.ndarray:
    """`(b, r, r, r)` float32 field values, refined near `level` only,
    from the field's values on the base lattice."""
    return multiresolution.evaluate_multires(
      fn, level, resolution=settings.resolution,
      base_resolution=base_resolution(settings.resolution, True),
      padding=self.padding, chunk_size=CHUNK_SIZE, batch_size=batch_size,
      margin=margin, base_values=base_values).values

  def _result(self, view: _View, occupied: np.ndarray,
              uncertain: np.ndarray, fields, settings: Settings,
              timings: dict) -> CompletionResult:
    """Labels, meshes and points of one view, in its output frame."""
    clock = time.perf_counter()
    is_occupied = occupied >= fields.occupied_level
    labels = np.where(is_occupied, 1, np.where(
      uncertain >= fields.uncertain_level, 2, 0)).astype(np.uint8)
    affine = view.net_to_output
    occupied_mesh, uncertain_mesh = region_meshes(
      occupied, uncertain, fields, settings, padding=self.padding,
      affine=affine)
    centres = voxel_centres(labels, 2, self.padding)
    timings = dict(timings, prepare=view.seconds,
                   meshing=time.perf_counter() - clock)
    return CompletionResult(
      source=view.capture.source, occupied_mesh=occupied_mesh,
      uncertain_mesh=uncertain_mesh,
      uncertain_points=cameras.apply_transform(affine, centres),
      points=cameras.apply_transform(view.out_from_camera, view.points),
      labels=labels, occupied_field=occupied.astype(np.float32),
      uncertain_field=uncertain.astype(np.float32),
      grid_bounds=grid_bounds(self.padding), net_to_output=affine,
      center=view.center, scale=view.scale,
      camera_to_gravity=view.capture.camera_to_gravity,
      method=settings.method, threshold=settings.threshold,
      uncertain_threshold=settings.uncertain_threshold,
      model=self.describe(), frame=view.frame,
      frame_source=view.capture.frame_source, units=view.capture.units,
      counts=view.counts, timings=timings, warnings=list(view.warnings))


def _to_capture(item, units: str) -> capture_lib.Capture:
  """A `Capture` from a capture or a mapping of `complete` arguments."""
  if isinstance(item, capture_lib.Capture):
    return item
  if not isinstance(item, Mapping):
    raise TypeError(f"inputs must be Captures or mappings, got "
                    f"{type(item).__name__}")
  item = dict(item)
  unknown = set(item) - {"points", "depth", "intrinsics", "mask",
                         "camera_to_world", "gravity", "source"}
  if unknown:
    raise TypeError(f"unknown input keys {sorted(unknown)}")
  points, depth = item.pop("points", None), item.pop("depth", None)
  if (points is None) == (depth is None):
    raise ValueError("give exactly one of points= and depth=")
  source = item.pop("source", None) or ("points" if depth is None
                                        else "depth")
  if depth is not None:
    from jaxsc.io import depth as depth_lib

    depth = depth_lib.depth_from_array(depth, capture_lib.check_units(units),
                                       source)
  return capture_lib.make_capture(source, points=points, depth_m=depth,
                                  units=units, **item)


def _output_transform(capture: capture_lib.Capture, frame: str
                      ) -> tuple[np.ndarray, str]:
  """`(4, 4)` camera frame (metres) -> output frame (units), its name."""
  to_units = np.diag([1.0 / capture.unit_scale] * 3 + [1.0])
  if frame == "input":
    return to_units, "camera"
  if capture.camera_to_world is not None:
    return to_units @ capture.camera_to_world, "world"
  return to_units @ capture.camera_to_gravity, "gravity-aligned"


def _fit_size(points: np.ndarray, size: int, rng: np.random.Generator
              ) -> tuple[np.ndarray, np.ndarray]:
  """Random subset of `size` points, or all of them padded with a mask."""
  n = len(points)
  cloud = np.zeros((size, 3), np.float32)
  if n > size:
    cloud[:] = points[np.sort(rng.choice(n, size, replace=False))]
    return cloud, np.ones(size, bool)
  cloud[:n] = points
  return cloud, np.arange(size) < n
