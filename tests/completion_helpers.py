"""Inputs shared by the completion tests and the benchmarks.

Models are written with random weights drawn in numpy over the shapes of
`factory.abstract_model`: building a model eagerly initialises every
layer op by op, which costs tens of seconds on a busy CPU, while the
abstract shapes cost none. Tests take these through the fixtures of
`tests/conftest.py` (`random_model`, `trinary_model_path`, `mug_view`,
`table_view`), which imports this module by path; the benchmarks import it
with the folder on `sys.path`, as they import `common`.
"""

from __future__ import annotations

import contextlib
import json
import pathlib

import numpy as np

TINY_SIZES = dict(hidden_dim=8, feature_dim=8, num_blocks=1,
                  unet_channels=(8, 16), unet_groups=4)


def tiny_config(num_classes: int = 3) -> dict:
  """A ConvONet grid config small enough to compile in seconds."""
  return dict(arch="conv_onet_grid", num_classes=num_classes, padding=1.5,
              grid_resolution=8, decoder="mugs", sizes=dict(TINY_SIZES))


def _leaf(path: tuple, shape, dtype, rng: np.random.Generator) -> np.ndarray:
  """A plausible initial value for a parameter, judged by its name."""
  name = str(path[-1])
  if np.issubdtype(dtype, np.integer):
    return np.zeros(shape, dtype)
  if name in ("var", "variance"):
    return np.ones(shape, dtype)
  if name == "mean":
    return np.zeros(shape, dtype)
  if name == "scale":
    return (1.0 + 0.1 * rng.normal(size=shape)).astype(dtype)
  if name == "bias" or len(shape) < 2:
    return (0.1 * rng.normal(size=shape)).astype(dtype)
  fan_in = int(np.prod(shape[:-1]))
  return (rng.normal(size=shape) / np.sqrt(fan_in)).astype(dtype)


def write_random_model(path, config: dict, *, seed: int = 0,
                       metadata: dict | None = None) -> pathlib.Path:
  """Writes a params_io model file with random weights (and its JSON).

  Args:
    path: the `.npz` to write.
    config: a model config for `factory.make_model`.
    seed: seeds the weights.
    metadata: written to `<stem>.json` beside it if given.

  Returns:
    The path.
  """
  import jax
  from flax import nnx

  from jaxsc.models import factory, params_io

  path = pathlib.Path(path)
  abstract = factory.abstract_model(config)
  state = nnx.state(abstract)
  rng = np.random.default_rng(seed)
  pure = jax.tree_util.tree_map_with_path(
    lambda p, s: _leaf(tuple(getattr(k, "key", getattr(k, "idx", k))
                             for k in p), s.shape, s.dtype, rng),
    nnx.to_pure_dict(state))
  nnx.replace_by_pure_dict(state, pure)
  params_io.save_params(path, config, state)
  if metadata is not None:
    path.with_suffix(".json").write_text(json.dumps(metadata))
  return path


def mug_view(handle_azimuth: float = np.pi, *, elevation: float = 0.6,
             distance: float = 0.6, roll: float = 0.0, seed: int = 1,
             with_table: bool = False):
  """A rendered view of a procedural mug (default: handle hidden)."""
  from jaxsc.data import views
  from jaxsc.shapes import mugs

  shape = mugs.make_mug(seed)
  return shape, views.synthesize_view_at(
    shape, handle_azimuth, elevation, distance, roll=roll,
    with_table=with_table)


def run_command(run, program: str, *args) -> int:
  """Runs a command's `run(argv)` in-process; returns its exit status.

  Args:
    run: e.g. `jaxsc.cli.complete.run`, which always exits.
    program: argv[0], e.g. "jaxsc complete".
    *args: its arguments (str() of each).
  """
  try:
    run([program, *map(str, args)])
  except SystemExit as exit_:
    return exit_.code
  raise AssertionError(f"{program} did not exit")


def experiment_module(name: str):
  """The script `experiments/<name>.py` imported as a module `name`.

  Registered in `sys.modules` first, as a dataclass looks its module up
  while it is defined.
  """
  import importlib.util
  import pathlib
  import sys

  script = (pathlib.Path(__file__).resolve().parents[1] / "experiments"
            / f"{name}.py")
  spec = importlib.util.spec_from_file_location(name, script)
  module = importlib.util.module_from_spec(spec)
  sys.modules.setdefault(name, module)
  spec.loader.exec_module(module)
  return sys.modules[name]


def start_processes(commands: list[list[str]]) -> list:
  """Starts `commands` at once (a job's processes, and any reference run
  beside them) on CPU; returns their `Popen`s for `wait_processes`. The
  first command's `{port}` becomes a free localhost port in all of them."""
  import os
  import socket
  import subprocess

  with socket.socket() as s:
    s.bind(("localhost", 0))
    port = s.getsockname()[1]
  # One thread each: the processes share the machine's cores; a few
  # steps of small programs compile faster than they run.
  env = dict(os.environ, JAX_PLATFORMS="cpu", JAXSC_COMPILATION_CACHE="off",
             JAX_DISABLE_MOST_OPTIMIZATIONS="1",
             XLA_FLAGS="--xla_cpu_multi_thread_eigen=false "
                       "intra_op_parallelism_threads=1")
  return [subprocess.Popen([arg.replace("{port}", str(port)) for arg in cmd],
                           env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
          for cmd in commands]


def wait_processes(procs: list, timeout: float = 480) -> list:
  """The `CompletedProcess`es of `start_processes`' `procs`; kills any
  still running after `timeout` s (or on an error)."""
  import subprocess

  done = []
  try:
    for proc in procs:
      out, err = proc.communicate(timeout=timeout)
      done.append(subprocess.CompletedProcess(proc.args, proc.returncode,
                                              out, err))
  finally:
    for proc in procs:
      proc.kill()
  return done


def run_processes(commands: list[list[str]], timeout: float = 480
                  ) -> list:
  """`start_processes` then `wait_processes`: the runs' `CompletedProcess`es.
  """
  return wait_processes(start_processes(commands), timeout)


def terminal_command(*args: str) -> list[str]:
  """`python -m jaxsc.cli.main ARGS` with SIGINT handled as in a terminal.

  pytest-xdist's workers ignore SIGINT, and so does a shell for its
  background jobs; a child inherits that, and jaxsc keeps an ignored
  SIGINT ignored, so a test that sends Ctrl-C must restore it first.
  """
  import sys

  start = ("import runpy, signal; "
           "signal.signal(signal.SIGINT, signal.default_int_handler); "
           "runpy.run_module('jaxsc.cli.main', run_name='__main__')")
  return [sys.executable, "-c", start, *args]


@contextlib.contextmanager
def sigint_handled_by(handler):
  """SIGINT's handler is `handler` while the block runs, then the one
  before: `signal.default_int_handler` as in a terminal (xdist's workers
  ignore SIGINT, and jaxsc keeps an ignored SIGINT ignored), or
  `signal.SIG_IGN` as in a background job."""
  import signal

  before = signal.signal(signal.SIGINT, handler)
  try:
    yield
  finally:
    signal.signal(signal.SIGINT, before)
