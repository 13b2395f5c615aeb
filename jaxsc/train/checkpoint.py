"""Checkpoints of a run: orbax `CheckpointManager`s under the workdir.

  workdir/config.json        the run's config, for people and for checks
  workdir/checkpoints/<step> the latest states, for resuming
  workdir/best/<step>        the state of the best validation score

Each step directory holds three items: `state` (the `TrainState` arrays,
`StandardSave`), `progress` (JSON: the data iterator's state, the best
score so far, a SHA-256 of the state's bytes) and `config` (JSON). Orbax
writes a step to a temporary directory and renames it when complete, so a
crash never leaves a partial checkpoint where a complete one is expected.

A checkpoint is restored only if its config matches the run's in every key
that shapes the state or the data stream (`compatibility_keys`), and only if
the restored bytes hash to the stored digest; otherwise `CheckpointError`
says what is wrong and nothing is overwritten.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import orbax.checkpoint as ocp
from absl import logging

from jaxsc import atomic

CHECKPOINT_DIR = "checkpoints"
BEST_DIR = "best"
CONFIG_FILE = "config.json"
# Keys that must agree between a checkpoint and the run that resumes it:
# they fix the state's shapes and the data stream the iterator state indexes.
# Steps, logging, validation and learning-rate settings may change, and so
# may `train.ema_decay`: a run that starts an average starts it at the
# restored weights, one that stops it drops it (`restore`).
COMPATIBILITY_KEYS = ("seed", "model", "data.source", "data.protocol",
                      "data.num_points", "data.num_queries",
                      "data.query_kinds", "data.augment",
                      "data.synthetic_shapes", "train.batch_size")


class CheckpointError(RuntimeError):
  """A checkpoint that cannot be used: corrupt, or from another run."""


def _lookup(tree: dict, dotted: str) -> Any:
  for part in dotted.split("."):
    tree = tree.get(part) if isinstance(tree, dict) else None
  return tree


def compatibility_keys(config: dict) -> dict[str, Any]:
  """The values of `COMPATIBILITY_KEYS` in a config dict."""
  return {key: _lookup(config, key) for key in COMPATIBILITY_KEYS}


def config_dict(config: ml_collections.ConfigDict | dict) -> dict:
  """A JSON round trip of a config: plain types, tuples as lists."""
  if isinstance(config, ml_collections.ConfigDict):
    return json.loads(config.to_json())
  return json.loads(json.dumps(config))


def _host_array(x) -> np.ndarray:
  """One replica's bytes: params and optimizer state are replicated."""
  if isinstance(x, jax.Array):
    return np.asarray(x.addressable_data(0))
  return np.asarray(x)


def fingerprint(tree) -> str:
  """SHA-256 over the dtype, shape and bytes of every leaf, in tree order."""
  digest = hashlib.sha256()
  for leaf in jax.tree.leaves(tree):
    array = np.ascontiguousarray(_host_array(leaf))
    digest.update(f"{array.dtype}{array.shape}".encode())
    digest.update(array.tobytes())
  return digest.hexdigest()


def write_config(workdir: str, config) -> None:
  """Writes `workdir/config.json` atomically (primary process only)."""
  if jax.process_index() != 0:
    return
  atomic.write_text(os.path.join(workdir, CONFIG_FILE),
                    json.dumps(config_dict(config), indent=1, sort_keys=True))


def _manager(directory: str, keep: int, best: bool) -> ocp.CheckpointManager:
  options = ocp.CheckpointManagerOptions(
    max_to_keep=keep, cleanup_tmp_directories=True,
    best_fn=(lambda m: m["selection"]) if best else None,
    best_mode="max")
  return ocp.CheckpointManager(os.path.abspath(directory), options=options)


def _await_tmp_cleanup(manager: ocp.CheckpointManager) -> None:
  """Waits for the cleanup of unfinished saves the manager started on open.

  `CheckpointManager.close` (orbax 0.12) does not wait for it, and a cleanup
  thread still listing the directory after the caller removed it fails loudly
  (seen as a flaky test); a later `save` waits for it, a bare close did not.
  """
  wait = getattr(manager, "_maybe_await_cleanup_tmp_directory", None)
  if wait is not None:
    wait()


def _saved_average(manager, step: int) -> str | None:
  """How a step's state holds the weights' average, from orbax's tree
  metadata (`state/_METADATA`): "kept", "none" (the field, empty), "absent"
  (checkpoints from before `TrainState` had it), or None if unreadable."""
  path = os.path.join(str(manager.directory), str(step), "state",
                      "_METADATA")
  try:
    with open(path) as f:
      keys = json.load(f)["tree_metadata"]
  except (OSError, ValueError, KeyError, TypeError):
    return None
  fields = [k for k in keys if k.startswith("('ema_params',")]
  if not fields:
    return "absent"
  return "none" if fields == ["('ema_params',)"] else "kept"


def _restore_items(manager, step: int, abstract_state) -> tuple[Any, dict]:
  """The state of one step as it was saved, and its progress.

  orbax refuses a target whose tree differs from the files', so the
  target is the run's state with the saved step's kind of weights'
  average: kept, none (a run that starts or stops one), or no field at all
  (checkpoints written before `TrainState` had it). Where the metadata
  does not say, each is tried in turn. `Checkpoints.restore` adapts the
  average afterwards.
  """
  def restore(target):
    restored = manager.restore(step, args=ocp.args.Composite(
      state=ocp.args.StandardRestore(target),
      progress=ocp.args.JsonRestore()))
    state, progress = restored["state"], dict(restored["progress"])
    if isinstance(state, dict):
      state = type(abstract_state)(**state)
    return state, progress

  targets = {
    "kept": abstract_state.replace(ema_params=abstract_state.params),
    "none": abstract_state.replace(ema_params=None),
    "absent": {f.name: getattr(abstract_state, f.name)
               for f in dataclasses.fields(abstract_state)
               if f.name != "ema_params"}}
  saved = _saved_average(manager, step)
  if saved is not None:
    return restore(targets[saved])
  first = None
  for target in targets.values():
    try:
      return restore(target)
    except Exception as e:  # noqa: BLE001 - orbax raises many kinds
      first = first or e
  raise first


def _fit_average(state, abstract_state, where: str):
  """`state` with the weights' average the run keeps: started at the
  restored weights where the checkpoint has none, dropped where the run
  keeps none."""
  wants = abstract_state.ema_params is not None
  if wants and state.ema_params is None:
    logging.warning("%s has no weights' average: it starts at the restored "
                    "weights", where)
    return state.replace(ema_params=jax.tree.map(jnp.copy, state.params))
  if not wants and state.ema_params is not None:
    logging.warning("%s keeps a weights' average; this run (ema_decay 0) "
                    "drops it", where)
    return state.replace(ema_params=None)
  return state


class Checkpoints:
  """The latest and the best checkpoints of one workdir."""

  def __init__(self, workdir: str, *, keep: int):
    """Opens (and creates) `workdir/checkpoints` and `workdir/best`.

    Args:
      workdir: the run's directory.
      keep: how many latest checkpoints to keep, >= 1.
    """
    self.workdir = workdir
    self.latest = _manager(os.path.join(workdir, CHECKPOINT_DIR), keep,
                           best=False)
    self.best = _manager(os.path.join(workdir, BEST_DIR), 1, best=True)

  def latest_step(self) -> int | None:
    """The step of the newest complete checkpoint, None if there is none."""
    return self.latest.latest_step()

  def _save(self, manager, step: int, state, progress: dict, config,
            metrics: dict | None = None) -> None:
    progress = {**progress, "fingerprint": fingerprint(state)}
    manager.save(step, args=ocp.args.Composite(
      state=ocp.args.StandardSave(state),
      progress=ocp.args.JsonSave(progress),
      config=ocp.args.JsonSave(config_dict(config))),
      metrics=metrics, force=True)

  def save(self, step: int, state, progress: dict, config) -> None:
    """Saves a resumable checkpoint (asynchronously; `close` waits).

    Args:
      step: the state's step.
      state: a `TrainState` of finite values.
      progress: JSON-able loop state (iterator state, best score).
      config: the run's config.
    """
    self._save(self.latest, step, state, progress, config)

  def save_best(self, step: int, state, progress: dict, config,
                score: float) -> None:
    """Saves the state with the best validation score so far.

    Args:
      score: the selection score (occupied F1, or -NLL); higher is better.
    """
    self._save(self.best, step, state, progress, config,
               metrics={"selection": float(score)})

  def _describe(self, manager, step: int) -> str:
    return os.path.join(str(manager.directory), str(step))

  def restore(self, abstract_state, config, *, best: bool = False
              ) -> tuple[Any, dict]:
    """Restores the newest (or the best) checkpoint into the run's shapes.

    Args:
      abstract_state: `jax.ShapeDtypeStruct` tree of the `TrainState`,
        with the shardings the arrays should get.
      config: the run's config; the checkpoint must be compatible.
      best: restore the best-F1 checkpoint instead of the newest.

    Returns:
      `(state, progress)`.

    Raises:
      CheckpointError: no checkpoint, another run's checkpoint, or one
        whose files are damaged.
    """
    manager = self.best if best else self.latest
    step = manager.best_step() if best else manager.latest_step()
    if step is None:
      raise CheckpointError(f"no checkpoint in {manager.directory}")
    where = self._describe(manager, step)
    stored = self._read_json(manager, step, "config", where)
    self._check_compatible(stored, config_dict(config), where)
    try:
      state, progress = _restore_items(manager, step, abstract_state)
    except Exception as e:  # noqa: BLE001 - orbax raises many kinds
      raise CheckpointError(
        f"checkpoint {where} is corrupt or does not fit this model "
        f"({type(e).__name__}: {str(e)[:300]}); move it away or use another "
        "--workdir") from e
    if fingerprint(state) != progress.pop("fingerprint", None):
      raise CheckpointError(
        f"checkpoint {where} is corrupt: its arrays do not match the digest "
        "saved with them; move it away or use another --workdir")
    return _fit_average(state, abstract_state, where), progress

  def _read_json(self, manager, step: int, item: str, where: str) -> dict:
    try:
      return manager.restore(step, args=ocp.args.Composite(
        **{item: ocp.args.JsonRestore()}))[item]
    except Exception as e:  # noqa: BLE001 - orbax raises many kinds
      raise CheckpointError(f"checkpoint {where} is corrupt: its {item} "
                            f"cannot be read ({type(e).__name__}: {e})") from e

  @staticmethod
  def _check_compatible(stored: dict, current: dict, where: str) -> None:
    old, new = compatibility_keys(stored), compatibility_keys(current)
    differ = [k for k in COMPATIBILITY_KEYS if old[k] != new[k]]
    if differ:
      detail = "; ".join(f"{k}: checkpoint {old[k]!r}, config {new[k]!r}"
                         for k in differ)
      raise CheckpointError(
        f"checkpoint {where} comes from an incompatible config ({detail}). "
        "Resume with the config it was written with, or train in another "
        "--workdir.")

  def wait(self) -> None:
    """Blocks until every pending save is on disk."""
    self.latest.wait_until_finished()
    self.best.wait_until_finished()

  def close(self) -> None:
    """Waits for pending saves and tmp-directory cleanups; releases both."""
    for manager in (self.latest, self.best):
      _await_tmp_cleanup(manager)
      manager.close()
