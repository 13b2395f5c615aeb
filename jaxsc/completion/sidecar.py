"""The checks of a model's sidecar `<model>.json`: numbers and named
operating points, each failing with a one-line `InputError` naming the file.

  metadata = completion.read_metadata(path)
  name, (tau, tau_u) = operating_point(metadata, None, methods.get("trinary"),
                                       path)
"""

from __future__ import annotations

import pathlib
from collections.abc import Mapping

from jaxsc.completion import settings as settings_lib
from jaxsc.io.errors import InputError


def operating_points(metadata: Mapping, path: pathlib.Path
                     ) -> dict[str, tuple[float, float]]:
  """The named `(tau, tau_u)` pairs of a sidecar's `operating_points`.

  Args:
    metadata: the sidecar's contents.
    path: the sidecar, for errors.
  """
  stored = metadata.get("operating_points") or {}
  if not isinstance(stored, Mapping):
    raise InputError(path, "operating_points must be a JSON object")
  points = {}
  for name, pair in stored.items():
    try:
      points[str(name)] = (float(pair["threshold"]),
                           float(pair["uncertain_threshold"]))
    except (KeyError, TypeError, ValueError, OverflowError):
      raise InputError(path, (
        f"operating point {name!r} needs numbers threshold and "
        f"uncertain_threshold, got {pair!r}")) from None
  return points


def operating_point(metadata: Mapping, name: str | None, description,
                    model_path: pathlib.Path
                    ) -> tuple[str, tuple[float, float]]:
  """`(name, (tau, tau_u))` of a named operating point, checked.

  Args:
    metadata: the sidecar's contents.
    name: "safe", "iou", or None for "safe" where stored, else "iou".
    description: the method's `methods.Method` (defaults and checks).
    model_path: the model's `.npz` (its sidecar is `.json` beside it).

  Raises:
    ValueError: for an unknown name; InputError for a missing or bad pair.
  """
  path = model_path.with_suffix(".json")
  points = operating_points(metadata, path)
  if name is None:
    name = "safe" if "safe" in points else "iou"
  if name not in settings_lib.OPERATING_POINTS:
    raise ValueError(f"operating_point must be one of "
                     f"{settings_lib.OPERATING_POINTS}, got {name!r}")
  if name in points:
    pair = points[name]
  elif name == "iou":
    # Models tuned before operating points store the iou pair plainly.
    tau, tau_u = description.thresholds
    pair = (number(metadata, "threshold", tau, path),
            number(metadata, "uncertain_threshold", tau_u, path))
  else:
    raise InputError(model_path, f"the model has no {name!r} operating "
                     f"point (tune one: jaxsc sweep --write_model)")
  try:
    description.check_thresholds(*pair)
  except ValueError as err:
    raise InputError(path, f"operating point {name!r}: {err}") from None
  return name, pair


def integer(metadata: Mapping, key: str, default: int, least: int,
            path: pathlib.Path) -> int:
  """An integer of the sidecar, at least `least`, or a one-line error."""
  value = metadata.get(key, default)
  if (isinstance(value, bool) or not isinstance(value, int)
      or value < least):
    raise InputError(path,
                     f"{key} must be an integer >= {least}, got {value!r}")
  return value


def number(metadata: Mapping, key: str, default: float,
           path: pathlib.Path) -> float:
  """A number of the sidecar, with a one-line error naming the file."""
  value = metadata.get(key, default)
  try:
    if isinstance(value, bool) or not isinstance(value, int | float):
      raise TypeError(key)
    return float(value)  # OverflowError: JSON integers are unbounded
  except (TypeError, OverflowError):
    raise InputError(path, f"{key} must be a number, got {value!r}") from None
