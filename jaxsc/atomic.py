"""Atomic file writes: a reader never sees half a file under its name.

Every file jaxsc writes (meshes, checkpoints' configs, datasets, figures,
tables) goes to a temporary name in the destination's folder and is renamed
over the destination only when it is complete, so an interrupted run leaves
the previous file, or none, but never a partial one. Temporary names are
`.<name>.<random><suffix>` (suffix `.tmp` by default), which the dataset
writer's clean-up of `*.tmp` files recognises.

Files get the mode any new file gets (0666 less the umask), as `open` would
give them, not the owner-only 0600 of `tempfile.mkstemp`: the rename keeps
the temporary's mode, and datasets or checkpoints are often shared.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pathlib
import secrets
from collections.abc import Iterator, Sequence

# Held by the one process that writes a folder (`exclusive`).
LOCK_FILE = ".lock"
# Random bytes (hex) in a temporary name; a collision is retried.
_RANDOM_BYTES = 6
_ATTEMPTS = 100


def _create_temporary(folder: pathlib.Path, prefix: str, suffix: str) -> str:
  """Creates a new empty file in `folder` and returns its name.

  `os.open` with mode 0o666 lets the kernel apply the umask (and a default
  ACL), so no code reads the umask: `os.umask` can only be read by setting
  it, which races with files other threads create meanwhile. O_EXCL makes
  the name ours, as `tempfile.mkstemp` does.
  """
  flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
  for _ in range(_ATTEMPTS):
    name = folder / f"{prefix}{secrets.token_hex(_RANDOM_BYTES)}{suffix}"
    try:
      os.close(os.open(name, flags, 0o666))
    except FileExistsError:
      continue
    return str(name)
  raise FileExistsError(f"no free temporary name in {folder} after "
                        f"{_ATTEMPTS} attempts")


@contextlib.contextmanager
def replacing(path: str | os.PathLike, suffix: str = ".tmp"
              ) -> Iterator[str]:
  """A temporary name to write, renamed over `path` if the block succeeds.

  Args:
    path: the destination; its folder is created if missing (mode 0777
      less the umask, like `mkdir`).
    suffix: ending of the temporary name, for writers that append their
      own extension otherwise (`np.savez` wants ".npz", `np.save` ".npy").

  Yields:
    The temporary file's name (the file exists and is empty, with mode
    0666 less the umask, which the rename keeps).

  On any exception inside the block the temporary file is removed, the
  destination is left as it was, and the exception propagates.
  """
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = _create_temporary(path.parent, f".{path.name}.", suffix)
  try:
    yield tmp
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.unlink(tmp)
    raise


def write_bytes(path: str | os.PathLike, data: bytes, *,
                sync: bool = False) -> None:
  """Writes `data` to `path` atomically.

  Args:
    path: the destination.
    data: the file's bytes.
    sync: also flush the bytes to disk before the rename (manifests and
      shards, which a resumed run trusts after a crash).
  """
  with replacing(path) as tmp, open(tmp, "wb") as f:
    f.write(data)
    if sync:
      f.flush()
      os.fsync(f.fileno())


def write_text(path: str | os.PathLike, text: str, *,
               sync: bool = False) -> None:
  """Writes UTF-8 `text` to `path` atomically (see `write_bytes`)."""
  write_bytes(path, text.encode(), sync=sync)


@contextlib.contextmanager
def replacing_folder(path: str | os.PathLike) -> Iterator[pathlib.Path]:
  """Yields a new empty folder that becomes `path` when the block ends.

  The files go into `.<name>.<random>.tmpdir` beside `path`; on success the
  folder is renamed onto `path` (an existing `path` is first renamed aside,
  then deleted), so a reader sees the old folder, the new one, or none,
  never some files of each. On an exception the temporary folder is
  deleted and `path` is left as it was.

  Args:
    path: the folder to create or replace.
  """
  import shutil

  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  for _ in range(_ATTEMPTS):
    token = secrets.token_hex(_RANDOM_BYTES)
    tmp = path.parent / f".{path.name}.{token}.tmpdir"
    try:
      tmp.mkdir()  # mode 0o777 less the umask, as any new folder
      break
    except FileExistsError:
      continue
  else:
    raise FileExistsError(f"no free temporary folder name beside {path}")
  try:
    yield tmp
  except BaseException:
    shutil.rmtree(tmp, ignore_errors=True)
    raise
  old = None
  if path.exists():
    old = path.parent / f".{path.name}.{secrets.token_hex(_RANDOM_BYTES)}.old"
    os.rename(path, old)
  os.rename(tmp, path)
  if old is not None:
    shutil.rmtree(old, ignore_errors=True)


def remove_stale_folders(parent: str | os.PathLike,
                         names: Sequence[str] | None = None) -> None:
  """Deletes the temporary folders `replacing_folder` left in `parent`
  when its process was killed (`.<name>.<random>.tmpdir` / `.old`).

  Only for a folder one process writes at a time: a concurrent writer's
  temporary folder looks the same. Where several processes share `parent`,
  each passes the `names` it alone writes, and only their folders go.
  """
  import re
  import shutil

  parent = pathlib.Path(parent)
  if not parent.is_dir():
    return
  pattern = re.compile(
    rf"\..+\.[0-9a-f]{{{2 * _RANDOM_BYTES}}}\.(tmpdir|old)")
  mine = None if names is None else set(names)
  for path in parent.iterdir():
    match = pattern.fullmatch(path.name)
    if not (path.is_dir() and match):
      continue
    if mine is None or path.name[1:].rsplit(".", 2)[0] in mine:
      shutil.rmtree(path, ignore_errors=True)


class FolderBusy(RuntimeError):
  """Another process holds the folder's lock (`exclusive`)."""


@contextlib.contextmanager
def exclusive(folder: str | os.PathLike, member: int | None = None
              ) -> Iterator[None]:
  """Holds `folder/.lock` so that one writer at a time works in `folder`.

  The members of one multi-process run (`member`: the process index) share
  `.lock` and each holds its own `.lock.<member>`: they exclude any other
  run, and a second process started with the same index.

  Two writers on one folder would delete each other's temporary files
  (`remove_stale_folders`, the dataset's `*.tmp` clean-up) and write the
  same outputs. `flock` belongs to the open file, so the kernel drops it
  when its holder dies, even by SIGKILL: no stale lock to clear. The file
  itself stays (removing it would race with the next taker). `folder` must
  exist.

  Raises:
    FolderBusy: if another open file (another process) holds the lock; its
      message names the lock file.
  """
  with contextlib.ExitStack() as stack:
    if member is None:
      stack.enter_context(_flocked(os.path.join(folder, LOCK_FILE),
                                   fcntl.LOCK_EX))
    else:
      stack.enter_context(_flocked(os.path.join(folder, LOCK_FILE),
                                   fcntl.LOCK_SH))
      stack.enter_context(_flocked(
        os.path.join(folder, f"{LOCK_FILE}.{member}"), fcntl.LOCK_EX))
    yield


@contextlib.contextmanager
def _flocked(path: str, kind: int) -> Iterator[None]:
  """Holds an `flock` of `kind` on `path` (created if missing)."""
  fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
  try:
    try:
      fcntl.flock(fd, kind | fcntl.LOCK_NB)
    except BlockingIOError:
      raise FolderBusy(f"another process holds {path}") from None
    yield
  finally:
    os.close(fd)  # Closing releases the lock.
