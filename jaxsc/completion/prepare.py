"""One capture made ready for the network, on the host.

camera frame -> cleanup (`preprocess`) -> gravity-aligned frame
(`geometry.frames`) -> resampled or padded to the model's input size ->
net frame (bbox centre and max extent of the kept points), exactly as
training prepares its inputs (`data.pipeline`: `ResampleCloud` before
`ToNetFrame`, both through `geometry.frames`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping

import numpy as np

from jaxsc.completion import preprocess
from jaxsc.completion.settings import Settings
from jaxsc.geometry import cameras, frames
from jaxsc.io import capture as capture_lib

INPUT_KEYS = ("points", "depth", "intrinsics", "mask", "camera_to_world",
              "gravity", "source")


@dataclasses.dataclass(frozen=True)
class PreparedView:
  """One capture made ready for the network.

  Attributes:
    capture: the capture it came from.
    points: `(k, 3)` cleaned camera-frame points, metres.
    cloud: `(n, 3)` float32 net-frame points, padded to the input size.
    mask: `(n,)` bool, True for real points.
    center: `(3,)` gravity-frame centre of the net frame.
    scale: its scale (metres per net unit).
    net_to_output: `(4, 4)` net frame -> output frame (and units).
    out_from_camera: `(4, 4)` camera frame (metres) -> output frame.
    frame: the output frame's name ("camera", "world", "gravity-aligned").
    counts: points kept by each cleanup step, and "used".
    warnings: what the capture and the cleanup noted.
    seconds: time spent preparing.
  """

  capture: capture_lib.Capture
  points: np.ndarray
  cloud: np.ndarray
  mask: np.ndarray
  center: np.ndarray
  scale: float
  net_to_output: np.ndarray
  out_from_camera: np.ndarray
  frame: str
  counts: dict
  warnings: tuple[str, ...]
  seconds: float


def prepare_view(capture: capture_lib.Capture, settings: Settings,
                 num_points: int, rng: np.random.Generator) -> PreparedView:
  """Cleanup, frames, normalisation and resampling of one capture.

  Args:
    capture: the capture.
    settings: the call's settings (cleanup, output frame).
    num_points: the model's input size `n`.
    rng: seeds the resampling and RANSAC.

  Returns:
    The `PreparedView`.

  Raises:
    InputError: naming the capture, if too little of it is usable.
  """
  start = time.perf_counter()
  out_from_camera, frame = output_transform(capture, settings.frame)
  to_gravity = capture.camera_to_gravity
  cleaned = preprocess.clean(
    capture.points, settings.cleanup, source=capture.source,
    units=capture.units, kind=capture.kind, camera_to_gravity=to_gravity,
    gravity_known=capture.frame_source != "assumed upright",
    crop_transform=out_from_camera, rng=rng)
  gravity_points = cameras.apply_transform(to_gravity, cleaned.points)
  cloud, mask = frames.resample(gravity_points, num_points, rng)
  center, scale = frames.net_normalisation(cloud.astype(np.float64), mask)
  cloud = np.where(mask[:, None], frames.to_net(cloud, center, scale),
                   0.0).astype(np.float32)
  counts = dict(cleaned.counts, used=int(mask.sum()))
  net_to_gravity = np.diag([scale, scale, scale, 1.0])
  net_to_gravity[:3, 3] = center
  net_to_output = out_from_camera @ to_gravity.T @ net_to_gravity
  return PreparedView(capture, cleaned.points, cloud, mask, center,
                      float(scale), net_to_output, out_from_camera, frame,
                      counts, capture.warnings + cleaned.warnings,
                      time.perf_counter() - start)


def to_capture(item, units: str) -> capture_lib.Capture:
  """A `Capture` from a capture or a mapping of `Model.complete` arguments.

  Args:
    item: a `Capture`, or a mapping with keys of `INPUT_KEYS`: exactly one
      of `points` (an `(n, 3)` array, or an Open3D or trimesh point cloud:
      `capture.points_array`) and `depth` `(h, w)`, and the rest optional.
    units: the unit of a mapping's lengths.

  Returns:
    The `Capture`.
  """
  if isinstance(item, capture_lib.Capture):
    return item
  if not isinstance(item, Mapping):
    raise TypeError(f"inputs must be Captures or mappings, got "
                    f"{type(item).__name__}")
  item = dict(item)
  unknown = set(item) - set(INPUT_KEYS)
  if unknown:
    raise TypeError(f"unknown input keys {sorted(unknown)}")
  points, depth = item.pop("points", None), item.pop("depth", None)
  if (points is None) == (depth is None):
    raise ValueError("give exactly one of points= and depth=")
  source = item.pop("source", None) or ("points" if depth is None
                                        else "depth")
  if depth is not None:
    from jaxsc.io import depth as depth_lib

    depth = depth_lib.depth_from_array(depth, capture_lib.check_units(units),
                                       source)
  return capture_lib.make_capture(source, points=points, depth_m=depth,
                                  units=units, **item)


def output_transform(capture: capture_lib.Capture, frame: str
                     ) -> tuple[np.ndarray, str]:
  """`(4, 4)` camera frame (metres) -> output frame (units), its name."""
  to_units = np.diag([1.0 / capture.unit_scale] * 3 + [1.0])
  if frame == "input":
    return to_units, "camera"
  if capture.camera_to_world is not None:
    return to_units @ capture.camera_to_world, "world"
  return to_units @ capture.camera_to_gravity, "gravity-aligned"
