"""Where a run's measurements go: JSONL, TensorBoard and the console.

`workdir/metrics.jsonl` holds one JSON object per line,
`{"step", "split", "time", <metric>: value, ...}`, the format to read back
with a few lines of Python. TensorBoard event files (tensorboardX, no
TensorFlow) go to `workdir/tensorboard`. The console gets one progress line
per log step with steps/s and the time left.

A resumed run first drops whatever the interrupted run logged after its last
checkpoint, so every step appears once, and the half line a kill during a
write leaves.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Mapping

import tensorboardX

from jaxsc import atomic

METRICS_FILE = "metrics.jsonl"
TENSORBOARD_DIR = "tensorboard"


def _read_records(path: str) -> tuple[list[tuple[str, dict]], bool]:
  """The complete records of a metrics file, and whether it has a tail.

  A run killed while writing leaves its last line without the newline
  (half a JSON object, or the NUL bytes a crash of the file system leaves):
  that tail is not a record and is ignored, never parsed. A complete line
  that is not JSON is damage nothing here explains, and raises.

  Returns:
    `[(line, record)]` for the newline-terminated lines (newline included),
    and True if bytes follow the last newline.

  Raises:
    ValueError: naming the file and line of a complete line that is not a
      JSON object.
  """
  with open(path, "rb") as f:
    *lines, tail = f.read().split(b"\n")
  out = []
  for number, raw in enumerate(lines, 1):
    if not raw.strip():
      continue
    try:
      record = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
      raise ValueError(f"{path}: line {number} is not a JSON record ({e}); "
                       "move the file away to start a new log") from e
    out.append((raw.decode() + "\n", record))
  return out, bool(tail)


def read_metrics(workdir: str) -> list[dict]:
  """The records of `workdir/metrics.jsonl`, oldest first.

  A partial last line (a killed run's, or one being written now) is left
  out.
  """
  path = os.path.join(workdir, METRICS_FILE)
  if not os.path.exists(path):
    return []
  return [record for _, record in _read_records(path)[0]]


def _truncate_after(path: str, step: int) -> None:
  """Drops records of steps after `step` and a partial last line, atomically.

  The partial line must go before appending: the next record would
  otherwise continue it, and the file would hold a line that is not JSON.
  """
  if not os.path.exists(path):
    return
  records, partial = _read_records(path)
  kept = [line for line, record in records if record["step"] <= step]
  if len(kept) == len(records) and not partial:
    return
  atomic.write_text(path, "".join(kept))


def format_duration(seconds: float) -> str:
  """`3725.0 -> '1h02m05s'`; '?' when unknown."""
  if not math.isfinite(seconds) or seconds < 0:
    return "?"
  s = int(round(seconds))
  h, rest = divmod(s, 3600)
  m, s = divmod(rest, 60)
  return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


class Progress:
  """Steps/s and time left, measured between log steps.

  The rate is unknown until the second update: the steps before the first
  one include the step's compilation.
  """

  def __init__(self, start_step: int, total_steps: int):
    self.total_steps = total_steps
    self._step = start_step
    self._time: float | None = None
    self.steps_per_s = float("nan")

  def update(self, step: int) -> None:
    """Records that `step` steps are done."""
    now = time.perf_counter()
    if self._time is not None and step > self._step:
      self.steps_per_s = (step - self._step) / max(now - self._time, 1e-9)
    self._step, self._time = step, now

  @property
  def eta_s(self) -> float:
    """Seconds left at the current rate."""
    return (self.total_steps - self._step) / self.steps_per_s

  def line(self, step: int, metrics: Mapping[str, float]) -> str:
    """`[####------] 120/1000 12% | 3.2 steps/s | ETA 4m35s | loss 0.31`."""
    frac = step / max(self.total_steps, 1)
    bar = "#" * int(20 * frac) + "-" * (20 - int(20 * frac))
    shown = " ".join(f"{k} {v:.4g}" for k, v in metrics.items())
    rate = (f"{self.steps_per_s:.3g}" if math.isfinite(self.steps_per_s)
            else "?")
    return (f"[{bar}] {step}/{self.total_steps} {100 * frac:3.0f}% | "
            f"{rate} steps/s | ETA {format_duration(self.eta_s)} | {shown}")


class MetricLogs:
  """Writes scalars to JSONL, TensorBoard and the console.

  Only one process of a multi-host run should write: pass `enabled=False`
  on the others.
  """

  def __init__(self, workdir: str, start_step: int, total_steps: int, *,
               enabled: bool = True, stream=sys.stderr):
    self.enabled = enabled
    self.progress = Progress(start_step, total_steps)
    self._stream = stream
    if not enabled:
      return
    os.makedirs(workdir, exist_ok=True)
    self._path = os.path.join(workdir, METRICS_FILE)
    _truncate_after(self._path, start_step)
    self._jsonl = open(self._path, "a")
    # purge_step hides events an interrupted run wrote after its checkpoint.
    self._tb = tensorboardX.SummaryWriter(
      os.path.join(workdir, TENSORBOARD_DIR),
      purge_step=start_step if start_step > 0 else None)

  def write(self, step: int, split: str, metrics: Mapping[str, float]) -> None:
    """Records `metrics` of `split` ("train", "val") at `step`."""
    if not self.enabled:
      return
    values = {k: float(v) for k, v in metrics.items()}
    record = {"step": int(step), "split": split, "time": time.time(), **values}
    self._jsonl.write(json.dumps(record) + "\n")
    self._jsonl.flush()
    for name, value in values.items():
      # NaN marks an undefined score (e.g. no uncertain points); TensorBoard
      # would only warn about it.
      if math.isfinite(value):
        self._tb.add_scalar(f"{split}/{name}", value, step)

  def report(self, step: int, metrics: Mapping[str, float]) -> None:
    """Updates the rate and prints one progress line."""
    self.progress.update(step)
    if self.enabled:
      print(self.progress.line(step, metrics), file=self._stream, flush=True)

  def message(self, text: str) -> None:
    """Prints a line of text (evaluations, checkpoints, the end)."""
    if self.enabled:
      print(text, file=self._stream, flush=True)

  def close(self) -> None:
    """Flushes and closes the files."""
    if self.enabled:
      self._jsonl.close()
      self._tb.close()
