r"""`jaxsc complete`: complete your own depth data.

  jaxsc complete scan.ply -o out/
  jaxsc complete depth.png --intrinsics 582.7 582.7 320.8 245.3 \
      --mask mask.png --extrinsic pose.json -o out/
  jaxsc complete captures/ --remove_plane --cluster --units mm -o out/
  jaxsc complete depth.png --intrinsics camera_info.yaml --depth_scale 1000 \
      --pose 0.5 0 0.4 0.6272 0.6272 -0.3265 -0.3265 -o out/
  jaxsc complete capture.bag --topic /camera/depth/points --every 10 -o out/

INPUT is a point cloud in the camera frame (OpenCV axes: x right, y down,
z forward; .ply, .pcd, .xyz, .npy/.npz (n, 3)) or a depth image (16-bit
.png in millimetres, or .npy (h, w) float in --units; --depth_scale for
other depth units) with --intrinsics: numbers, or a JSON/YAML file (ROS
camera_info, Open3D, pyrealsense2), whose lens distortion is undone.
The camera's orientation: --extrinsic (4x4), --pose (TF: x y z qx qy qz
qw), --gravity (pointing down) or --accelerometer (reads +g up).
Several inputs or a directory run as one batch; a `<stem>.json` sidecar
beside an input may hold its `intrinsics`, `camera_to_world` and `mask`;
in a directory `<stem>_mask.png` is the mask of `<stem>.png`, and colour
images are skipped with a note.
Each input writes OUT/<stem>/: mesh.ply, uncertain.ply, scene.glb (the
meshes of --formats), labels.npz (label and probability grids with their
grid-to-output transform), uncertain_points.ply, preview.png and
result.json, in the input's frame and units (world frame with --frame
world). Every length you give is in --units. --grasps N also plans N
parallel-jaw grasps (a Franka Hand-like gripper) on each completion and
writes grasps.json (4x4 poses in the output frame, widths, scores, and
whether each enters the uncertain region); the best are drawn in
scene.glb and preview.png.

--watch DIR instead of INPUTs keeps running: each capture already in DIR
and each one that arrives later is completed once it is whole (a depth
image's sidecar there, sizes still between two polls), with the model
loaded and compiled once; outputs already complete are not redone, nothing
in DIR is changed, symlinks out of DIR are ignored; Ctrl-C or SIGTERM
stops it (exit 0). It completes one view at a time unless --batch_size is
given.

A batch run also writes OUT/summary.json: each input, its folder name and
what became of it (done, failed with why, skipped). --manifest FILE reads
the inputs from a text file, one path per line (relative to the file;
blank lines and # comments skipped). Several processes share one run:
start each with the same INPUTs, --num_processes and --coordinator_address
and its own --process_id (or --scheduler under SLURM or Open MPI); each
completes every --num_processes-th input into OUT, and process 0 writes
the merged summary.json, the same as one process would
(docs/distributed.md).

Exit status: 0 if every input completed, 1 if any failed (the others still
run), 2 for a usage error.
"""

from __future__ import annotations

import contextlib
import pathlib
import sys
import time

from absl import app

from jaxsc import atomic
from jaxsc.cli import command, complete_inputs, processes, summary
from jaxsc.completion import methods

# Flags that take several numbers: `--intrinsics 1 2 3 4`.
VECTOR_FLAGS = ("intrinsics", "extrinsic", "pose", "gravity",
                "accelerometer", "crop")
COMMAND = command.Command("complete", __doc__, args=True,
                          vector_flags=VECTOR_FLAGS)
_define = COMMAND.define
_OUTPUT = COMMAND.output(required=True)
_MODEL = _define("string", "model", None,
                 "model name (trinary, binary, dropout, vae) or .npz file; "
                 "default: the method's committed model")
_METHOD = _define("enum", "method", None,
                  "uncertain-region method; default trinary (or the "
                  "--model's own)",
                  enum_values=list(methods.METHODS))
_POINT = _define("enum", "operating_point", None,
                 "the model's tuned (tau, tau_u): safe (hidden handles "
                 "covered at the least uncertain volume) or iou (the "
                 "paper's maximum IoU); default safe where the model "
                 "stores it, else iou",
                 enum_values=["safe", "iou"])
_THRESHOLD = _define("float", "threshold", None,
                     "occupancy threshold tau; overrides the operating "
                     "point's")
_UNCERTAIN = _define("float", "uncertain_threshold", None,
                     "uncertainty threshold tau_u; overrides the operating "
                     "point's")
_RESOLUTION = _define("integer", "resolution", 128, "grid voxels per axis")
_MULTIRES = _define("bool", "multires", True,
                    "evaluate densely only near surfaces (--nomultires: a "
                    "dense grid)")
_FRAME = _define("enum", "frame", "input",
                 "output frame: the input's camera frame, or the world "
                 "(camera_to_world; else gravity-aligned) frame",
                 enum_values=["input", "world"])
# --units, the capture flags (intrinsics, depth scale, mask, orientation,
# ROS bags) and the cleanup flags (crop, plane, cluster, outliers).
INPUTS = complete_inputs.define_flags(_define)
_BATCH_SIZE = _define(
  "integer", "batch_size", None,
  "views per compiled call (a last, shorter batch is padded to it); "
  "default: 1 on a CPU, 16 on a GPU or TPU, never more than the inputs "
  "(--watch: 1)", lower_bound=1)
_SEED = COMMAND.seed("seed of resampling and sampling")
_PREVIEW = _define("bool", "preview", True, "draw preview.png")
_FORMATS = _define("list", "formats", ["ply", "glb"],
                   "mesh formats, comma-separated: ply, obj, off, stl "
                   "(mesh.<fmt> and uncertain.<fmt>) and glb (scene.glb)")
_SKIP = _define("bool", "skip_existing", False,
                "skip inputs whose OUT/<name>/ holds result.json and the "
                "files of these --formats (a result folder is written "
                "whole, so that means it is complete): rerun a killed "
                "batch to finish the rest")
_GRASPS = _define("integer", "grasps", 0,
                  "plan this many grasps per view and write grasps.json "
                  "(0: none)", lower_bound=0)
_AVOID = _define("enum", "avoid", "uncertain",
                 "what the grasps stay out of besides the occupied region, "
                 "the points and (z-up frames) the table: the uncertain "
                 "region, or none (each grasp still says if it enters it)",
                 enum_values=["uncertain", "none"])
_CARVE = _define("bool", "carve", False,
                 "leave the space the camera saw as free out of the "
                 "uncertain region (the committed models put none there; "
                 "for other models)")
_VIEW = _define("bool", "view", False,
                "then serve the first completed result in the browser, "
                "as `jaxsc view` does (127.0.0.1, port 8080 or the next "
                "free one; needs jaxsc[view]); Ctrl-C stops")
_WATCH = _define("string", "watch", None,
                 "complete every capture in this folder and each one that "
                 "arrives later, until Ctrl-C or SIGTERM (instead of "
                 "INPUTs)")
_MANIFEST = _define("string", "manifest", None,
                    "a text file listing inputs, one path per line "
                    "(relative to the file), after any INPUTs")
PROCESSES = processes.define_flags(COMMAND)
SUMMARY = "summary.json"
# A new file waits two polls (its size must hold still once): 0.05 s keeps
# that wait at 0.1 s at most (0.075 s on average), beside the view's own
# 0.4 s; a poll of a folder of a thousand done captures (depth image,
# mask, sidecar) costs about 3 ms.
_WATCH_INTERVAL = _define("float", "watch_interval", 0.05,
                          "seconds between two looks at the --watch folder",
                          lower_bound=0.01)


def _stderr(line: str) -> None:
  """One line on stderr, on its own line while a progress bar runs."""
  from tqdm import tqdm

  tqdm.write(line, file=sys.stderr)


class _Log:
  """Messages on stderr; progress and summaries unless --quiet."""

  def __init__(self, quiet: bool):
    self.quiet = quiet

  def error(self, text: str) -> None:
    _stderr(f"error: {text}")

  def warning(self, source: str, text: str) -> None:
    if not self.quiet:
      _stderr(f"warning: {source}: {text}")

  def info(self, text: str) -> None:
    if not self.quiet:
      print(text)


def _captures(paths, names, log, tally):
  """Loads the inputs one by one (a batch ahead of the model, no more),
  reporting bad ones and skipping complete outputs; yields
  `(name, load seconds, capture)`."""
  from jaxsc.io import capture, rosbag
  from jaxsc.io.errors import InputError

  load_kwargs = complete_inputs.load_kwargs(INPUTS)
  for path, name in zip(paths, names, strict=True):
    if _SKIP.value and _is_complete(name):
      tally.add(name, "skipped")
      continue
    start = time.perf_counter()
    try:
      loaded = (path.load(**load_kwargs) if isinstance(path, rosbag.View)
                else capture.load_capture(path, **load_kwargs))
    except InputError as err:
      log.error(str(err))
      tally.add(name, "failed", str(err))
      continue
    yield name, time.perf_counter() - start, loaded


def _settings_kwargs(cleanup) -> dict:
  return dict(method=_METHOD.value, threshold=_THRESHOLD.value,
              uncertain_threshold=_UNCERTAIN.value,
              resolution=_RESOLUTION.value, multires=_MULTIRES.value,
              frame=_FRAME.value, cleanup=cleanup, seed=_SEED.value,
              operating_point=_POINT.value, carve=_CARVE.value)


def _load_model(log):
  """The model, or None after printing why it cannot be loaded."""
  from jaxsc import completion
  from jaxsc.io.errors import InputError

  name = _MODEL.value or methods.get(_METHOD.value or methods.METHODS[0]).model
  try:
    return completion.load_model(name)
  except InputError as err:
    log.error(str(err))
    return None


def _formats() -> tuple[str, ...]:
  """The checked --formats."""
  from jaxsc.completion import result as result_lib

  try:
    return result_lib.check_formats(_FORMATS.value)
  except ValueError as err:
    raise app.UsageError(f"--formats: {err}") from None


def _is_complete(name: str) -> bool:
  """Whether OUT/<name>/ holds a complete result of this run's outputs
  (--formats, --preview, --grasps)."""
  from jaxsc.completion import result as result_lib

  return result_lib.is_complete(pathlib.Path(_OUTPUT.value) / name,
                                _formats(), _PREVIEW.value, _GRASPS.value > 0)


def _save(result, name: str, seconds: float, log) -> str | None:
  """Writes one result folder; None, or why it failed (also logged)."""
  from jaxsc.io.errors import InputError

  if isinstance(result, InputError):
    log.error(str(result))
    return str(result)
  result.timings["load"] = seconds
  for text in result.warnings:
    log.warning(result.source, text)
  folder = pathlib.Path(_OUTPUT.value) / name
  start = time.perf_counter()
  grasps, planned = None, ""
  if _GRASPS.value:
    grasps = result.grasps(_GRASPS.value, avoid=_AVOID.value,
                           seed=_SEED.value)
    result.timings["grasps"] = time.perf_counter() - start
    planned = f", {len(grasps)} grasp(s)"
  try:
    result.save(folder, preview=_PREVIEW.value, formats=_formats(),
                grasps=grasps)
  except OSError as err:
    why = f"{result.source}: cannot write {folder} ({err})"
    log.error(why)
    return why
  volumes = result.volumes
  log.info(f"{result.source}: occupied {volumes['occupied']:.4g} "
           f"{result.units}^3, uncertain {volumes['uncertain']:.4g} "
           f"{result.units}^3{planned} -> {folder}/ "
           f"({time.perf_counter() - start:.1f} s to write)")
  return None


def complete_files(args: list[str]) -> int:
  """Runs the command on positional arguments; returns the exit status."""
  watching = _WATCH.value is not None
  if watching and (args or not pathlib.Path(_WATCH.value).is_dir()):
    raise app.UsageError(f"--watch {_WATCH.value}: " + (
      "give INPUTs or --watch, not both" if args else "no such folder"))
  if watching and _MANIFEST.value is not None:
    raise app.UsageError("--manifest lists inputs; --watch waits for them: "
                         "give one")
  args = args + complete_inputs.read_manifest(_MANIFEST.value)
  if not args and not watching:
    raise app.UsageError("give at least one INPUT (file or directory)")
  if watching and _VIEW.value:
    raise app.UsageError("--view shows one finished result; with --watch, "
                         "run `jaxsc view OUT/<name>` beside it")
  several = PROCESSES.num_processes.value > 1 or PROCESSES.scheduler.value
  if several and (watching or _VIEW.value):
    raise app.UsageError("--watch and --view run in one process; leave out "
                         "--num_processes and --scheduler")
  from jaxsc.io import capture
  from jaxsc.io.errors import InputError

  notes = []
  paths = complete_inputs.expand_inputs(args, INPUTS, notes)
  if not paths and not watching:
    raise app.UsageError(f"no input files in {args}")
  if INPUTS.mask.value is not None and (len(paths) > 1 or watching):
    raise app.UsageError("--mask is for a single input; give batches their "
                         "masks in sidecar JSON files (or <stem>_mask.png "
                         "beside each depth image)")
  complete_inputs.load_kwargs(INPUTS)  # usage errors before the model loads
  log = _Log(COMMAND.quiet.value)
  for note in notes if not log.quiet else ():
    _stderr(f"note: {note}")
  unit_scale = capture.UNITS[INPUTS.units.value]
  kwargs = _settings_kwargs(complete_inputs.cleanup(INPUTS, unit_scale))
  _formats()  # a usage error before the model loads
  processes.initialize(PROCESSES)
  model = _load_model(log)
  if model is None:
    return 1
  try:
    model.settings(**kwargs)
  except InputError as err:  # the model cannot run the method
    log.error(str(err))
    return 1
  except ValueError as err:
    raise app.UsageError(str(err)) from None
  try:
    pathlib.Path(_OUTPUT.value).mkdir(parents=True, exist_ok=True)
  except OSError as err:
    log.error(f"--output {_OUTPUT.value}: cannot create it ({err})")
    return 1
  import jax

  member = jax.process_index() if several else None
  try:
    with atomic.exclusive(_OUTPUT.value, member=member):
      if watching:
        return _watch_locked(model, kwargs, log)
      status = _complete_locked(model, paths, kwargs, log)
  except atomic.FolderBusy as err:
    log.error(f"{_OUTPUT.value}: another `jaxsc complete` run is writing "
              f"this folder ({err}); wait for it to end or use another "
              f"--output")
    return 1
  if _VIEW.value:
    return _view(complete_inputs.output_names(paths), status)
  return status


def _view(names: list[str], status: int) -> int:
  """--view: serves the first complete result folder until Ctrl-C; the
  run's status if that ends cleanly."""
  from jaxsc.cli import view

  out = pathlib.Path(_OUTPUT.value)
  done = [name for name in names if _is_complete(name)]
  if not done:
    _stderr("error: --view: no input completed; nothing to show")
    return 1
  if len(done) > 1 and not COMMAND.quiet.value:
    print(f"showing {done[0]}; the others: jaxsc view {out}/<name>")
  served = view.serve(out / done[0], quiet=COMMAND.quiet.value)
  return served or status


def _complete_locked(model, paths, kwargs, log) -> int:
  """`complete_files`' work, with this process's output lock held."""
  import jax

  index, count = jax.process_index(), jax.process_count()
  names = complete_inputs.output_names(paths)
  mine = processes.share(list(zip(paths, names, strict=True)), index, count)
  # A killed run's temporary folders of this process's inputs: no other
  # writer has these names.
  atomic.remove_stale_folders(_OUTPUT.value, names=[n for _, n in mine])
  where = f" (process {index} of {count})" if count > 1 else ""
  log.info(f"completing {len(mine)} input(s){where} with {model.id} "
           f"({kwargs['method'] or model.default_method})")
  tally = summary.Tally()
  from tqdm import tqdm

  with tqdm(total=len(mine), unit="view", file=sys.stderr,
            disable=log.quiet or len(mine) < 2) as bar:
    complete_paths(model, [p for p, _ in mine], [n for _, n in mine],
                   kwargs, log, tally, _BATCH_SIZE.value,
                   lambda: bar.update(1))
  failed = _write_summary(paths, names, tally, index, count)
  skipped = (f", {tally.count('skipped')} skipped (complete output there)"
             if tally.count("skipped") else "")
  log.info(f"done: {tally.count('done')} of {len(mine)} input(s) "
           f"completed{skipped}")
  return 1 if failed else 0


def _write_summary(paths, names, tally: summary.Tally, index: int,
                   count: int) -> bool:
  """Writes OUT/summary.json (process 0, once every process has written
  its part); True if an input of any process failed, so that every
  process of a job exits as one process would."""
  out, merged = pathlib.Path(_OUTPUT.value), tally
  if count > 1:
    summary.write_part(out, index, merged)
    processes.barrier("jaxsc complete: parts written")
    merged = summary.read_parts(out, count)
    processes.barrier("jaxsc complete: parts read")
  if index == 0:
    summary.write(out / SUMMARY, paths, names, merged, processes=count)
    if count > 1:
      summary.remove_parts(out, count)
  return merged.count("failed") > 0


def complete_paths(model, paths, names, kwargs, log, tally: summary.Tally,
                   batch_size, progress=None) -> None:
  """Completes input files into OUT/<name>/ (a batch run, or a --watch
  arrival), recording each view's fate in `tally`; `batch_size` None:
  the backend's, at most one per input."""
  from jaxsc.completion import model as model_lib

  if batch_size is None:
    batch_size = model_lib.default_batch_size(views=len(paths))
  loaded = []  # (name, seconds) of each capture handed to the model

  def inputs():
    for name, seconds, item in _captures(paths, names, log, tally):
      loaded.append((name, seconds))
      yield item

  # Each view is written as soon as its batch is meshed: memory holds two
  # batches, and a crash loses only the views not yet written.
  for index, result in model.iter_complete(
      inputs(), batch_size=batch_size, return_errors=True, **kwargs):
    name, seconds = loaded[index]
    error = _save(result, name, seconds, log)
    tally.add(name, "done" if error is None else "failed", error)
    if progress is not None:
      progress()


def _watch_locked(model, kwargs, log) -> int:
  """`complete_files`' work under --watch, with the output folder's lock
  held."""
  from jaxsc.cli import watch
  from jaxsc.io import rosbag

  atomic.remove_stale_folders(_OUTPUT.value)
  tally = summary.Tally()
  # One view at a time by default: a lone arrival padded to a batch
  # would cost a batch's time.
  batch_size = _BATCH_SIZE.value if _BATCH_SIZE.present else 1

  @contextlib.contextmanager
  def messages(path: pathlib.Path):
    """A bag's selected messages, or None (logged) if it cannot serve
    them; the bag is closed after the block (not left to the collector:
    two open readers of a ROS 2 bag's database can lock each other)."""
    try:
      views = complete_inputs.bag_views(path, INPUTS)
    except app.UsageError as err:
      log.error(str(err))
      yield None
      return
    try:
      yield views
    finally:
      views[0].bag.close()

  def is_done(path: pathlib.Path, name: str) -> bool:
    if not rosbag.is_bag(path):
      return _is_complete(name)
    with messages(path) as views:
      return views is not None and all(_is_complete(v.name) for v in views)

  def complete_items(items: list) -> None:
    # A bag is its messages; after a restart only those not yet complete.
    with contextlib.ExitStack() as bags:
      paths, names = [], []
      for path, name in items:
        if not rosbag.is_bag(path):
          paths.append(path)
          names.append(name)
          continue
        for view in bags.enter_context(messages(path)) or ():
          if not _is_complete(view.name):
            paths.append(view)
            names.append(view.name)
      complete_paths(model, paths, names, kwargs, log, tally, batch_size)

  log.info(f"watching {_WATCH.value} with {model.id} "
           f"({kwargs['method'] or model.default_method}); Ctrl-C stops")
  return watch.watch(
    _WATCH.value, complete_items, is_done=is_done,
    needs_sidecar=INPUTS.intrinsics.value is None,
    interval=_WATCH_INTERVAL.value, batch_size=batch_size, log=log)


def main(argv: list[str]) -> int:
  """Runs the command (absl main); returns the exit status."""
  return complete_files(argv[1:])


def run(argv: list[str]) -> None:
  """Entry point used by `jaxsc.cli.main`."""
  COMMAND.run(main, argv)


if __name__ == "__main__":
  run([COMMAND.program] + sys.argv[1:])
