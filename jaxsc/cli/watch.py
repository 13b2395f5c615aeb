"""`jaxsc complete --watch DIR`: each capture completed as it lands in DIR.

A long-lived `jaxsc complete`: the model is loaded and compiled once, then
DIR is polled with `os.scandir` every `--watch_interval` seconds and each
new input goes through the batch command's own path
(`complete.complete_paths`) into OUT/<stem>/.

Inputs are what a batch takes from a folder (`capture.folder_inputs`):
point clouds and depth images, and ROS bags (`.bag`, `.db3`, `.mcap`, or a
ROS 2 bag folder holding `metadata.yaml`, which a ROS 2 recorder writes
when it closes the bag), each message of --topic completed into
OUT/<bag stem>_<index>/; sidecars (`<stem>.json`), masks
(`<stem>_mask.*`), colour images and hidden files (`.name`, where writers
keep their temporary files) are not. An input is read once it is whole:
its size, modification time and inode, and those of its sidecar and mask
(of every file in a bag folder), are the same at two polls in a row, and
a depth image that takes its intrinsics from a sidecar (no --intrinsics)
waits for the sidecar, up to `SIDECAR_WAIT_S`. Inputs present at the
start are completed too. An input whose OUT/<stem>/ is complete (a bag:
the folders of all its selected messages) is not redone, nor one
completed earlier in the watch, and a bag seen again completes only its
messages whose output is missing; one that failed is tried again when it
(or its sidecar or mask) changes. Nothing in DIR is written, moved or
deleted, and a symlink whose target lies outside DIR is not followed:
such an input, or one whose sidecar or mask is such a link, is ignored
with a warning.

SIGINT (Ctrl-C) or SIGTERM ends the watch after the current view; a second
one abandons that view (a result folder is written whole, so none is left
half-written). Then a summary, and exit status 0.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import signal
import stat
import time
from collections.abc import Callable

from jaxsc.cli import command
from jaxsc.io import camera, capture, depth, rosbag

# How long a depth image waits for the sidecar holding its intrinsics
# before it is read anyway (and fails, saying why; it is retried when the
# sidecar comes).
SIDECAR_WAIT_S = 10.0

# An input and the name of its output folder.
Item = tuple[pathlib.Path, str]


@dataclasses.dataclass
class _Entry:
  """What the watch knows of one input file.

  Attributes:
    signature: `(name, size, mtime_ns, inode)` of the input, its sidecar
      and its masks, at the last poll (or the name of a symlink out).
    since: when it was first seen (monotonic seconds).
    state: "settling" (may still be written), "running" (handed out),
      "done", "failed" (retried when the signature changes) or "ignored".
    output: its output folder's name, None while another input has it.
  """

  signature: tuple | str
  since: float
  state: str = "settling"
  output: str | None = None


class Folder:
  """The inputs of a watched folder, each handed out once it is whole.

  Attributes:
    folder: the watched folder.
    skipped: inputs whose output was complete when they were first seen.
  """

  def __init__(self, folder: str | os.PathLike, *,
               is_done: Callable[[pathlib.Path, str], bool],
               needs_sidecar: bool,
               warn: Callable[[str, str], None],
               error: Callable[[str], None],
               sidecar_wait: float = SIDECAR_WAIT_S,
               clock: Callable[[], float] = time.monotonic):
    """Starts knowing nothing: the first poll sees every file as new.

    Args:
      folder: the folder to watch.
      is_done: `is_done(input path, output name)`: whether the input's
        output is complete (a bag's: the folders of all its messages).
      needs_sidecar: whether depth images take their intrinsics from a
        sidecar (no --intrinsics), so wait for it.
      warn: `warn(source, text)`, for files that are ignored.
      error: `error(text)`, for inputs that cannot be completed.
      sidecar_wait: seconds a depth image waits for its sidecar.
      clock: monotonic seconds (tests pass their own).
    """
    self.folder = pathlib.Path(folder)
    self.skipped = 0
    self._root = os.path.realpath(self.folder)
    self._is_done, self._needs_sidecar = is_done, needs_sidecar
    self._warn, self._error = warn, error
    self._sidecar_wait, self._clock = sidecar_wait, clock
    self._entries: dict[str, _Entry] = {}  # by file name
    self._others: set[str] = set()  # files that are no inputs
    self._claims: dict[str, str] = {}  # output name -> file name

  def poll(self) -> list[Item]:
    """Looks at the folder once.

    Returns:
      The inputs that became whole since the last poll (or changed since
      they failed), first seen first; each is "running" until `settle`.

    Raises:
      OSError: if the folder cannot be listed (it was removed).
    """
    with os.scandir(self.folder) as listing:
      present, folders = set(), set()
      for entry in listing:
        present.add(entry.name)
        if entry.is_dir(follow_symlinks=False):
          folders.add(entry.name)
    for name in set(self._entries) - present:
      self._forget(name)
    now = self._clock()
    ready = []
    # Names of files that are no inputs are remembered (the test is on the
    # name alone): a poll of a folder of done captures then costs a set
    # lookup per file. A folder may become a bag once it holds its
    # metadata, so folders are looked at again.
    self._others &= present - folders
    for name in sorted(present):
      entry = self._entries.get(name)
      if entry is not None and entry.state in ("running", "done"):
        continue
      if name in self._others:
        continue
      if name in folders:
        if not is_bag_folder(self.folder / name):
          continue
      elif not is_input_name(name):
        self._others.add(name)
        continue
      signature = self._signature(name, present)
      if signature is None:  # gone, or no regular file
        self._forget(name)
      elif entry is None or (entry.state == "ignored"
                             and signature != entry.signature):
        self._first_seen(name, signature, now)
      elif entry.state == "ignored":
        continue
      elif signature != entry.signature:
        entry.signature, entry.state = signature, "settling"
      elif entry.state == "settling" and not self._waiting(name, entry,
                                                           present, now):
        if self._ready(name, entry):
          entry.state = "running"
          ready.append((entry.since, name, entry.output))
    return [(self.folder / name, output)
            for _, name, output in sorted(ready)]

  def settle(self, path: pathlib.Path, done: bool) -> None:
    """Records how a handed-out input went: a failed one is tried again
    once it changes."""
    entry = self._entries.get(path.name)
    if entry is not None:
      entry.state = "done" if done else "failed"

  def _first_seen(self, name: str, signature, now: float) -> None:
    entry = self._entries[name] = _Entry(signature, now)
    if isinstance(signature, str):
      entry.state = "ignored"
      link = "a" if signature == name else f"its {signature} is a"
      self._warn(os.fspath(self.folder / name), f"{link} symlink out of "
                 f"the watched folder: ignored")
      return
    entry.output = self._claim(name)
    if entry.output is not None and self._is_done(self.folder / name,
                                                  entry.output):
      entry.state = "done"
      self.skipped += 1

  def _ready(self, name: str, entry: _Entry) -> bool:
    """Whether a whole input is to be completed (else it is set aside)."""
    path = self.folder / name
    if depth.is_colour_image(path):
      entry.state = "ignored"
      self._warn(os.fspath(path), "a colour image, skipped: depth images "
                 "are 16-bit")
      return False
    entry.output = entry.output or self._claim(name)
    if entry.output is None:
      other = self._claims[pathlib.Path(name).stem]
      self._error(f"{path}: {other} has the same stem, so both would "
                  f"write one output folder: rename one")
      entry.state = "failed"
      return False
    return True

  def _waiting(self, name: str, entry: _Entry, present: set[str],
               now: float) -> bool:
    """Whether a depth image still waits for the sidecar with its
    intrinsics."""
    path = pathlib.Path(name)
    return (self._needs_sidecar
            and path.suffix.lower() in depth.IMAGE_SUFFIXES
            and camera.sidecar_path(path).name not in present
            and now - entry.since < self._sidecar_wait)

  def _claim(self, name: str) -> str | None:
    """The output name of an input (its stem; a bag folder's name), None
    if another has it."""
    path = self.folder / name
    stem = path.name if path.is_dir() else path.stem
    if self._claims.setdefault(stem, name) != name:
      return None
    return stem

  def _forget(self, name: str) -> None:
    self._entries.pop(name, None)
    stem = pathlib.Path(name).stem
    if self._claims.get(stem) == name:
      del self._claims[stem]

  def _signature(self, name: str, present: set[str]) -> tuple | str | None:
    """`(name, size, mtime_ns, inode)` of the input and of its sidecar and
    masks (of each file of a bag folder); the name of one that is a
    symlink out of the folder; None if the input is gone or no regular
    file."""
    if (self.folder / name).is_dir():
      return self._folder_signature(name)
    path = pathlib.Path(name)
    parts = [name, camera.sidecar_path(path).name] + [
      path.stem + depth.MASK_SUFFIX + suffix
      for suffix in depth.MASK_SUFFIXES]
    out = []
    for part in parts:
      if part != name and part not in present:
        continue
      full = self.folder / part
      try:
        if full.is_symlink() and not self._inside(full):
          return part
        info = full.stat()
      except OSError:
        if part == name:
          return None
        continue
      if part == name and not stat.S_ISREG(info.st_mode):
        return None
      out.append((part, info.st_size, info.st_mtime_ns, info.st_ino))
    return tuple(out)

  def _folder_signature(self, name: str) -> tuple | str | None:
    """`_signature` of a ROS 2 bag folder: its files, one level deep."""
    full = self.folder / name
    if full.is_symlink() and not self._inside(full):
      return name
    try:
      with os.scandir(full) as listing:
        files = sorted((entry.name, entry.stat(follow_symlinks=False))
                       for entry in listing if entry.is_file())
    except OSError:
      return None
    return tuple((f"{name}/{part}", info.st_size, info.st_mtime_ns,
                  info.st_ino) for part, info in files)

  def _inside(self, path: pathlib.Path) -> bool:
    """Whether a path resolves to somewhere inside the folder."""
    real = os.path.realpath(path)
    return os.path.commonpath([real, self._root]) == self._root


def is_input_name(name: str) -> bool:
  """Whether a file name in a watched folder names an input: an input or
  bag suffix, no mask's name, not hidden."""
  suffix = pathlib.Path(name).suffix.lower()
  return (not name.startswith(".")
          and (suffix in capture.INPUT_SUFFIXES + rosbag.BAG_SUFFIXES)
          and not depth.is_mask_name(name))


def is_bag_folder(path: pathlib.Path) -> bool:
  """Whether a folder in a watched folder is an input: a ROS 2 bag whose
  recorder has closed it (`metadata.yaml` written), not hidden."""
  return not path.name.startswith(".") and rosbag.is_bag(path)


class _Stopper:
  """SIGINT and SIGTERM while it is entered: the first asks the watch to
  stop between views, a second abandons the view (KeyboardInterrupt). An
  ignored SIGINT is left ignored."""

  def __init__(self, quiet: bool):
    self.signal: str | None = None
    self.busy = False
    self._quiet = quiet

  def __enter__(self) -> _Stopper:
    # SIGTERM stops the watch even where SIGINT is ignored.
    self._handling = command.handling(
      (*command.sigint_unless_ignored(), signal.SIGTERM), self._handle)
    self._handling.__enter__()
    return self

  def __exit__(self, *exc) -> None:
    self._handling.__exit__(*exc)

  def _handle(self, number, frame) -> None:
    del frame
    if self.signal is not None:
      raise KeyboardInterrupt
    self.signal = signal.Signals(number).name
    if self.busy and not self._quiet:
      # os.write, not print: a handler may run inside another print.
      os.write(2, f"{self.signal}: stopping after the current view (again "
               f"to abandon it)\n".encode())


def watch(folder: str | os.PathLike,
          complete: Callable[[list[Item]], None], *,
          is_done: Callable[[str], bool], needs_sidecar: bool,
          interval: float, batch_size: int, log) -> int:
  """Completes each input of `folder` once it is whole, until a signal.

  Args:
    folder: the watched folder.
    complete: completes and saves a list of at most `batch_size` inputs
      (each `(path, output name)`), reporting failures itself.
    is_done: `is_done(input path, output name)`, whether an input's
      output is complete.
    needs_sidecar: whether depth images wait for their sidecar.
    interval: seconds between polls.
    batch_size: inputs per `complete` call.
    log: `complete`'s log (`error`, `warning`, `info`, `quiet`).

  Returns:
    The exit status: 0 when stopped by SIGINT or SIGTERM, 1 if the folder
    went away.
  """
  watched = Folder(folder, is_done=is_done, needs_sidecar=needs_sidecar,
                   warn=log.warning, error=log.error)
  counts = {"completed": 0, "failed": 0}
  status, abandoned = 0, False
  with _Stopper(log.quiet) as stopper:
    try:
      while stopper.signal is None:
        try:
          ready = watched.poll()
        except OSError as err:
          log.error(f"--watch {folder}: cannot list it any more ({err})")
          status = 1
          break
        for start in range(0, len(ready), batch_size):
          if stopper.signal is not None:
            break
          batch = ready[start:start + batch_size]
          stopper.busy = True
          complete(batch)
          stopper.busy = False
          for path, name in batch:
            done = is_done(path, name)
            watched.settle(path, done)
            counts["completed" if done else "failed"] += 1
        time.sleep(interval)
    except KeyboardInterrupt:  # a second signal
      abandoned = stopper.busy
  end = f"stopped by {stopper.signal}" if stopper.signal else "stopped"
  skipped = (f", {watched.skipped} skipped (complete output there)"
             if watched.skipped else "")
  log.info(f"watch {end}: {counts['completed']} completed, "
           f"{counts['failed']} failed{skipped}"
           f"{', the view in progress abandoned' if abandoned else ''}")
  return status
