"""Traced programs kept on disk, so that a new process skips tracing.

JAX's persistent compilation cache saves a process the compilation of a
program, not its tracing and lowering: a warm `jaxsc complete` still spent
about 1.3 s tracing the encoder and the fields and lowering them. A
`ProgramStore` keeps each program it has traced as a `jax.export`
artifact (StableHLO in a flatbuffer: data, never unpickled) and, in a
later process, calls the stored program instead of tracing the Python
function again; its compilation still comes from JAX's cache.

A stored program is only valid for the code, model, settings and input
shapes that traced it, and a stale one would silently compute something
else. So its file name is a digest of all of them:
- `context`: what the caller says fixes the function (the model file's
  digest, its metadata, the method and thresholds, the kernels), plus the
  source of every jaxsc module, the jax and jaxlib versions, the backend,
  its device kind, and the JAX settings that change tracing;
- the program's name and the tree structure, shapes and dtypes of the
  arguments of the call.
A call under a JAX transformation (tracer arguments), a call with arrays
placed on other devices than the default one (a sharded batch) and a
program whose outputs cannot be serialized run the function as before.
A file that does not deserialize is removed and the program traced again;
so is one that reads but fails on its first call.

Beside the programs, a store keeps each model file's *layout* (its
parameter names in the order of the state's leaves, their shapes and
dtypes, the head), keyed by the file's digest, the environment and flax's
version. A process that finds the layout of its model reads the weights
straight from the file and never builds the model nor imports flax unless
a program has to be traced (`jaxsc.completion.Model.from_layout`): a third
of a second of flax's import and a quarter of the model's build, of a warm
`jaxsc complete` of about three seconds.

Only `jaxsc.cli` turns a store on (`enable`), beside the compilation
cache; a library user's process never writes one unless asked.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import os
import pathlib
import sys
import tempfile
from collections.abc import Callable

import jax
import numpy as np
from jax import export

from jaxsc import types

SUFFIX = ".jaxexport"
LAYOUT_SUFFIX = ".layout.json"
# JAX settings that change what a function traces to.
_TRACE_SETTINGS = ("jax_enable_x64", "jax_default_prng_impl",
                   "jax_threefry_partitionable", "jax_default_matmul_precision",
                   "jax_numpy_dtype_promotion", "jax_numpy_rank_promotion")
_store: ProgramStore | None = None


def _register_types() -> None:
  """Lets `jax.export` serialize outputs holding jaxsc's typed pytrees
  (dataclasses without static fields: their tree node has no aux data)."""
  for cls in (types.PointCloud, types.FeatureField, types.Lattice):
    try:
      export.register_pytree_node_serialization(
        cls, serialized_name=f"jaxsc.types.{cls.__name__}",
        serialize_auxdata=lambda aux: b"",
        deserialize_auxdata=lambda data: ())
    except ValueError:  # registered already (a reloaded module)
      pass


_register_types()


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
  """sha256 of every jaxsc module's source, path by path."""
  root = pathlib.Path(__file__).parents[1]
  digest = hashlib.sha256()
  for path in sorted(root.rglob("*.py")):
    digest.update(str(path.relative_to(root)).encode() + b"\0")
    digest.update(path.read_bytes() + b"\0")
  return digest.hexdigest()


def _environment() -> str:
  """What besides the code and the caller's context fixes a trace."""
  import jaxlib

  device = jax.devices()[0]
  settings = {name: str(getattr(jax.config, name, None))
              for name in _TRACE_SETTINGS}
  return json.dumps({"jax": jax.__version__, "jaxlib": jaxlib.__version__,
                     "backend": jax.default_backend(),
                     "device": device.device_kind, "settings": settings,
                     "code": code_digest()}, sort_keys=True)


def _plain(leaves) -> bool:
  """Whether a call's arguments suit a stored one-device program: no
  tracer (a call under a transformation) and no array placed anywhere but
  on the default device (sharded batches)."""
  default = jax.devices()[0]
  for leaf in leaves:
    if isinstance(leaf, jax.core.Tracer):
      return False
    if isinstance(leaf, jax.Array) and leaf.sharding.device_set != {default}:
      return False
  return True


def _aval(leaf) -> jax.ShapeDtypeStruct:
  """A leaf's shape, dtype and weak type, hashable."""
  if isinstance(leaf, np.ndarray):
    return jax.ShapeDtypeStruct(leaf.shape, leaf.dtype)
  aval = jax.typeof(leaf)
  return jax.ShapeDtypeStruct(aval.shape, aval.dtype,
                              weak_type=aval.weak_type)


def _signature(tree, avals) -> str:
  return f"{tree}|" + ";".join(
    f"{a.dtype}{list(a.shape)}{'w' if a.weak_type else ''}" for a in avals)


class ProgramStore:
  """A folder of exported programs (module docstring).

  Args:
    folder: where the programs go; created private.
  """

  def __init__(self, folder: str | os.PathLike):
    self.folder = pathlib.Path(folder)
    self.loaded = 0    # programs read from the folder by this process
    self.exported = 0  # programs traced and written by this process

  def wrap(self, fn: Callable, name: str, context: str) -> Callable:
    """`fn` (a pure function of array pytrees, returning arrays and
    jaxsc's typed pytrees) as a callable that traces once per input
    structure and shapes, ever, instead of once per process.

    Args:
      fn: the function, usually already `jax.jit`-ed.
      name: names the program within `context`.
      context: a string fixing everything `fn` closes over.

    Returns:
      A function with `fn`'s signature and results.
    """
    prefix = f"{_environment()}|{context}|{name}|"
    programs: dict[tuple, Callable] = {}

    def call(*args):
      leaves, tree = jax.tree.flatten(args)
      if not _plain(leaves):
        return fn(*args)
      # A cheap key per call (the string signature costs a millisecond on
      # a model's hundred parameters); the string only names the file.
      avals = tuple(map(_aval, leaves))
      program = programs.get((tree, avals))
      if program is not None:
        return program(*leaves)
      path = self.folder / (hashlib.sha256(
        (prefix + _signature(tree, avals)).encode()).hexdigest() + SUFFIX)
      program = self._read(path)
      if program is not None:
        try:
          out = program(*leaves)
        # A file that reads but does not run (damaged inside, or not the
        # program its name says): traced afresh, as an unreadable one.
        except Exception as err:  # noqa: BLE001 - jax's and MLIR's errors
          _warn(f"stored program {path} does not run "
                f"({type(err).__name__}); traced afresh")
          path.unlink(missing_ok=True)
        else:
          self.loaded += 1
          programs[(tree, avals)] = program
          return out
      program = self._export(fn, path, tree, avals)
      programs[(tree, avals)] = program
      return program(*leaves)

    return call

  def _layout_path(self, digest: str) -> pathlib.Path:
    """Where the layout of the model file of sha256 `digest` goes: keyed
    by the environment too (the code, jax), and flax's version, which
    fixes the order of a state's leaves."""
    try:
      flax = importlib.metadata.version("flax")
    except importlib.metadata.PackageNotFoundError:
      flax = ""
    key = hashlib.sha256(
      f"{_environment()}|flax {flax}|{digest}".encode()).hexdigest()
    return self.folder / f"{key}{LAYOUT_SUFFIX}"

  def layout(self, digest: str) -> dict | None:
    """The stored layout (`completion.Model.layout`) of the model file of
    sha256 `digest`, or None (none stored, or unreadable: removed)."""
    path = self._layout_path(digest)
    try:
      text = path.read_text()
    except OSError:
      return None
    try:
      layout = json.loads(text)
    except (ValueError, RecursionError):
      layout = None
    if not isinstance(layout, dict):
      _warn(f"stored model layout {path} does not read; removed")
      path.unlink(missing_ok=True)
      return None
    return layout

  def store_layout(self, digest: str, layout: dict) -> None:
    """Keeps `layout` for the model file of sha256 `digest` (written
    whole, then renamed; a folder that cannot be written only costs the
    next process a model build)."""
    self._write(self._layout_path(digest), json.dumps(layout).encode())

  def _export(self, fn: Callable, path: pathlib.Path, tree, avals
              ) -> Callable:
    """`fn` exported at `avals`, stored at `path`; its callable."""

    def flat(*leaves):
      return fn(*jax.tree.unflatten(tree, leaves))

    exported = export.export(jax.jit(flat))(*avals)
    try:
      data = exported.serialize()
    except (TypeError, ValueError, NotImplementedError):
      data = None
    if data is not None and self._write(path, data):
      self.exported += 1
    return jax.jit(exported.call)

  def _read(self, path: pathlib.Path) -> Callable | None:
    """The stored program at `path` as a callable, or None (no file, or
    one that does not deserialize: removed)."""
    try:
      data = path.read_bytes()
    except OSError:
      return None
    try:
      return jax.jit(export.deserialize(bytearray(data)).call)
    except Exception as err:  # noqa: BLE001 - flatbuffers' own errors
      _warn(f"stored program {path} does not read ({type(err).__name__}); "
            f"traced afresh")
      path.unlink(missing_ok=True)
      return None

  def _write(self, path: pathlib.Path, data: bytes) -> bool:
    """Writes `data` under a temporary name and renames it, so that a
    reader never sees half a file; a folder that cannot be written only
    costs the next process a trace. Returns whether it was written."""
    try:
      self.folder.mkdir(mode=0o700, parents=True, exist_ok=True)
      with tempfile.NamedTemporaryFile(dir=self.folder, suffix=".tmp",
                                       delete=False) as f:
        f.write(data)
      os.replace(f.name, path)
    except OSError as err:
      _warn(f"cannot store a program in {self.folder} "
            f"({err.strerror or err})")
      return False
    return True


def _warn(text: str) -> None:
  print(f"jaxsc: warning: {text}", file=sys.stderr)


def enable(folder: str | os.PathLike | None) -> ProgramStore | None:
  """Makes models loaded from now on in this process use a store in
  `folder` (None turns it off). Returns the store."""
  global _store
  _store = None if folder is None else ProgramStore(folder)
  return _store


def current() -> ProgramStore | None:
  """The store `enable` set, or None."""
  return _store
