"""JAX's persistent compilation cache for `jaxsc` commands.

A `jaxsc complete` process used to spend most of its start compiling the
same programs as the last one; with the cache on, a second process loads
them from disk. `jaxsc.cli.main` calls `enable` once, before a command
module is imported (so before any compilation). The library never does:
importing jaxsc must not change a user's JAX config.

The folder: `$JAXSC_COMPILATION_CACHE` (a path; "off" or "0" turns the
cache off), else `$XDG_CACHE_HOME/jaxsc/jax`, else `~/.cache/jaxsc/jax`.
A user who set JAX's own `JAX_COMPILATION_CACHE_DIR` keeps it. The cache is
trusted code (JAX loads executables from it), so it lives in the user's own
folder, created private.

Beside it, in `<folder>-programs`, the traced programs themselves
(`jaxsc.completion.programs`): a warm process loads those instead of
tracing the encoder and the fields again, then their compilations from the
cache. The same switch turns both off; `JAXSC_STORED_PROGRAMS=off` only
the stored programs.

Entries are keyed by the program, the jax and jaxlib versions, the backend
and the XLA flags, so an upgrade only misses. An entry that cannot be read
(a truncated file) is compiled afresh by JAX itself; `enable` turns its
warnings into one line and removes such entries, which JAX would otherwise
never rewrite.
"""

from __future__ import annotations

import os
import pathlib
import sys
import tempfile
import warnings
from collections.abc import Mapping

ENV = "JAXSC_COMPILATION_CACHE"
# "off" keeps the compilation cache but traces every program again.
PROGRAMS_ENV = "JAXSC_STORED_PROGRAMS"
OFF = ("off", "0", "no", "false")
# Cache every program, however quick to compile: JAX's default (1 s) would
# skip the small ones (seeding, preparing the input, the coarse stages)
# whose compiles add up on a loaded machine; a completion has only a few
# dozen programs, so the folder stays small.
MIN_COMPILE_SECONDS = 0.0
_JAX_WARNING = "persistent compilation cache"


def cache_dir(environ: Mapping[str, str] | None = None
              ) -> pathlib.Path | None:
  """The cache folder `environ` asks for, or None where it is off.

  Args:
    environ: the environment (default `os.environ`).
  """
  environ = os.environ if environ is None else environ
  value = environ.get(ENV)
  if value is not None:
    value = value.strip()
    if not value or value.lower() in OFF:
      return None
    return pathlib.Path(value).expanduser()
  base = environ.get("XDG_CACHE_HOME", "")
  # The XDG spec ignores relative paths.
  root = (pathlib.Path(base) if os.path.isabs(base)
          else pathlib.Path.home() / ".cache")
  return root / "jaxsc" / "jax"


def _warn(text: str) -> None:
  print(f"jaxsc: warning: {text}", file=sys.stderr)


def _writable(path: pathlib.Path) -> bool:
  """Creates `path` (private) and writes a file there; False after one
  warning line if it cannot."""
  try:
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    with tempfile.TemporaryFile(dir=path):
      pass
  except OSError as err:
    _warn(f"compilation cache {path} is not writable "
          f"({err.strerror or err}); compiling without it ({ENV}=off "
          f"hides this)")
    return False
  return True


def remove_unreadable(path: pathlib.Path) -> list[pathlib.Path]:
  """Deletes the entries of the cache in `path` that do not decompress.

  JAX never rewrites an entry that exists, so a truncated one would be
  recompiled (and warned about) by every process.

  Returns:
    The removed files.
  """
  try:
    from jax._src import compilation_cache
    decompress = compilation_cache.decompress_executable
  except (ImportError, AttributeError):  # JAX moved it: leave the files
    return []
  removed = []
  for entry in path.glob("*-cache"):
    try:
      decompress(entry.read_bytes())
    except OSError:
      continue
    except Exception:  # noqa: BLE001 - zlib.error, zstd's own errors
      try:
        entry.unlink(missing_ok=True)
      except OSError:  # a warning hook must not raise
        continue
      removed.append(entry)
  return removed


def _quiet_jax_warnings(path: pathlib.Path) -> None:
  """Shows JAX's cache read and write warnings as one line per process,
  and removes the unreadable entries behind them."""
  previous = warnings.showwarning
  shown = []

  def show(message, category, filename, lineno, file=None, line=None):
    text = str(message)
    if _JAX_WARNING not in text:
      previous(message, category, filename, lineno, file, line)
      return
    if not shown:
      shown.append(text)
      removed = remove_unreadable(path) if "reading" in text else []
      cleared = f"; removed {len(removed)} bad entries" if removed else ""
      _warn(f"compilation cache {path}: {text.split(':')[0].lower()}, "
            f"compiled afresh{cleared}")

  warnings.showwarning = show


def enable(environ: Mapping[str, str] | None = None
           ) -> pathlib.Path | None:
  """Turns the persistent compilation cache (and the store of traced
  programs beside it) on for this process.

  Call it before the first compilation (a cache set later still serves the
  programs compiled after).

  Args:
    environ: the environment (default `os.environ`).

  Returns:
    The cache folder, or None where it is off, unwritable (after one
    warning line on stderr) or JAX's own `JAX_COMPILATION_CACHE_DIR` rules.
  """
  environ = os.environ if environ is None else environ
  if ENV not in environ and environ.get("JAX_COMPILATION_CACHE_DIR"):
    return None
  path = cache_dir(environ)
  if path is None or not _writable(path):
    return None
  import jax

  jax.config.update("jax_compilation_cache_dir", str(path))
  jax.config.update("jax_persistent_cache_min_compile_time_secs",
                    MIN_COMPILE_SECONDS)
  # -1: no size floor, and JAX may not raise one for its filesystem.
  jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
  _quiet_jax_warnings(path)
  if environ.get(PROGRAMS_ENV, "").strip().lower() not in OFF:
    from jaxsc.completion import programs

    programs.enable(programs_dir(path))
  return path


def programs_dir(path: pathlib.Path) -> pathlib.Path:
  """The stored programs' folder beside the cache folder `path`."""
  return path.with_name(path.name + "-programs")
