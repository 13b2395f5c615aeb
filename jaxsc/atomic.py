"""Atomic file writes: a reader never sees half a file under its name.

Every file jaxsc writes (meshes, checkpoints' configs, datasets, figures,
tables) goes to a temporary name in the destination's folder and is renamed
over the destination only when it is complete, so an interrupted run leaves
the previous file, or none, but never a partial one. Temporary names are
`.<name>.<random><suffix>` (suffix `.tmp` by default), which the dataset
writer's clean-up of `*.tmp` files recognises.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile
from collections.abc import Iterator


@contextlib.contextmanager
def replacing(path: str | os.PathLike, suffix: str = ".tmp"
              ) -> Iterator[str]:
  """A temporary name to write, renamed over `path` if the block succeeds.

  Args:
    path: the destination; its folder is created if missing.
    suffix: ending of the temporary name, for writers that append their
      own extension otherwise (`np.savez` wants ".npz", `np.save` ".npy").

  Yields:
    The temporary file's name (the file exists and is empty).

  On any exception inside the block the temporary file is removed, the
  destination is left as it was, and the exception propagates.
  """
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix,
                             dir=path.parent)
  os.close(fd)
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
