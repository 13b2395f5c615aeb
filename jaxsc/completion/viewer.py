"""A result in the browser: its scene on a viser server, thresholds live.

`show(server, result)` builds the scene of one `CompletionResult` on a
`viser.ViserServer` (the optional extra `jaxsc[view]`):

  /points     the input points (from `scene.glb`; absent without it),
  /occupied   the occupied mesh, grey,
  /uncertain  the uncertain region, red, translucent and double-sided,
  /grasps     with `grasps` (a folder's `grasps.json`): the open hands of
              the best grasps, green, orange where a hand enters the
              uncertain region (only with `--avoid none`),

each with a checkbox, and two sliders, tau and tau_u, that re-threshold the
stored fields (`labels.npz`) and replace both mesh nodes (`remesh`): the
occupied mesh is `{p(occupied) >= tau}`, the uncertain one `{p(uncertain)
>= tau_u}` outside it, as `CompletionResult.query` labels points. The
stored uncertain field is masked: outside the region it was saved with it
holds just under that tau_u (`lookup`), so tau_u only goes up from there.
Away from the saved tau the occupied mesh is as fine as the grid there was
evaluated (multiresolution refines near the saved surface only).

Everything reaches the page over viser's websocket: its HTTP server serves
viser's own client files and nothing of the result folder; the page's
share button (a public tunnel through viser's server) is turned off.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import socket
import threading

import numpy as np
import trimesh

from jaxsc.completion import methods
from jaxsc.completion.result import CompletionResult
from jaxsc.completion.settings import Settings
from jaxsc.meshing import components, export, marching
from jaxsc.uncertainty import measures, rules

INSTALL = "pip install 'jaxsc[view]'"
NODES = ("/points", "/occupied", "/uncertain", "/grasps")
# Hands drawn at most: more hide the object.
MAX_GRASPS = 10
# A hand that enters the uncertain region.
RISKY_GRASP_RGBA = (255, 150, 0, 255)
LOOPBACK = ("127.0.0.1", "localhost", "::1")
_STEP = 0.01


def import_viser():
  """The `viser` module.

  Raises:
    ImportError: saying how to install it, when it is missing.
  """
  try:
    import viser
  except ImportError as err:
    raise ImportError(f"the viewer needs viser, an optional extra of jaxsc: "
                      f"{INSTALL}") from err
  return viser


def start_server(host: str = "127.0.0.1", port: int = 0, *,
                 label: str | None = None):
  """A `viser.ViserServer` on `host:port` that cannot share itself.

  Args:
    host: the address to listen on; loopback keeps the page on this
      machine.
    port: the port; 0 lets the system pick a free one; viser moves on to
      the next one while a port is taken (`server.get_port()`).
    label: the title of the page's panel.

  Returns:
    The running server (`stop_server` ends it).

  Raises:
    OSError: when `host` is no address of this machine.
  """
  viser = import_viser()
  check_host(host)
  # viser prints its own banner whatever `verbose` says; callers print
  # the address.
  with contextlib.redirect_stdout(io.StringIO()):
    server = viser.ViserServer(host=host, port=port, label=label,
                               verbose=False)
  # The page's share button asks viser's public relay for a tunnel to this
  # server; no result leaves the machine unless --host says so.
  server.request_share_url = lambda *args, **kwargs: None
  server.gui.configure_theme(show_share_button=False)
  return server


def check_host(host: str) -> None:
  """Raises OSError unless a server can listen on `host`.

  viser tries the next port on any OSError, and waits forever after its
  last one: an address this machine does not have must fail first.
  """
  for family, kind, proto, _, address in socket.getaddrinfo(
      host, 0, type=socket.SOCK_STREAM):
    with socket.socket(family, kind, proto) as probe:
      probe.bind(address)


def stop_server(server) -> None:
  """Stops a server without viser's own line about it."""
  with contextlib.redirect_stdout(io.StringIO()):
    server.stop()


def padding_of(result: CompletionResult) -> float:
  """The padding of a result's grid (its cube's side is `1 + padding`)."""
  return float(result.grid_bounds[1, 0] - result.grid_bounds[0, 0]) - 1.0


def region_meshes(result: CompletionResult, tau: float, tau_u: float
                  ) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
  """Both region meshes of a result's stored fields at other thresholds.

  Args:
    result: a result (e.g. `CompletionResult.load`).
    tau: the occupancy threshold, in (0, 1).
    tau_u: the uncertainty threshold, at least the result's own (module
      docstring).

  Returns:
    `(occupied, uncertain)` meshes in the output frame; the uncertain one
    filtered as the method's (`Method.filter_uncertain`).
  """
  occupied_level = float(measures.logit(tau))
  uncertain_level = float(measures.logit(tau_u))
  padding = padding_of(result)
  occupied = marching.extract_mesh(result.occupied_field, occupied_level,
                                   padding=padding,
                                   affine=result.net_to_output)
  # The region is uncertain only outside the occupied one, as `query`.
  mask = ((result.uncertain_field >= uncertain_level)
          & (result.occupied_field < occupied_level))
  field = rules.masked_field(result.uncertain_field, mask, uncertain_level)
  uncertain = marching.extract_mesh(field, uncertain_level, padding=padding,
                                    affine=result.net_to_output)
  if methods.get(result.method).filter_uncertain:
    settings = Settings(result.method, tau, tau_u, result.resolution)
    uncertain = components.filter_components(
      uncertain, min_faces=settings.min_uncertain_faces(), min_fraction=0.5)
  return occupied, uncertain


def _rgb(rgba) -> tuple[int, int, int]:
  return tuple(int(c) for c in rgba[:3])


@dataclasses.dataclass
class Viewer:
  """The scene of one result on a server, and its controls.

  Attributes:
    server: the `viser.ViserServer`.
    result: the result shown.
    tau: the tau slider.
    tau_u: the tau_u slider.
    layers: `{node name: checkbox}` of the nodes there are.
    status: the panel's line of volumes at the current thresholds.
    thresholds: `(tau, tau_u)` the meshes were last built at.
  """

  server: object
  result: CompletionResult
  tau: object = None
  tau_u: object = None
  layers: dict = dataclasses.field(default_factory=dict)
  status: object = None
  thresholds: tuple[float, float] | None = None
  _lock: threading.Lock = dataclasses.field(default_factory=threading.Lock)

  def remesh(self, _event=None) -> None:
    """Rebuilds both meshes at the sliders' values, replacing their nodes.

    Slider events run on viser's thread pool; under the lock each event
    builds the sliders' latest pair, so a drag's backlog costs one build.
    """
    with self._lock:
      pair = (float(self.tau.value), float(self.tau_u.value))
      if pair == self.thresholds:
        return
      occupied, uncertain = region_meshes(self.result, *pair)
      scene = self.server.scene
      with self.server.atomic():
        scene.add_mesh_simple(
          "/occupied", np.asarray(occupied.vertices, np.float32),
          np.asarray(occupied.faces, np.uint32),
          color=_rgb(export.OCCUPIED_RGBA),
          visible=self.layers["/occupied"].value)
        scene.add_mesh_simple(
          "/uncertain", np.asarray(uncertain.vertices, np.float32),
          np.asarray(uncertain.faces, np.uint32),
          color=_rgb(export.UNCERTAIN_RGBA),
          opacity=export.UNCERTAIN_RGBA[3] / 255.0, side="double",
          cast_shadow=False, receive_shadow=False,
          visible=self.layers["/uncertain"].value)
      self.thresholds = pair
      self.status.content = self._status(*pair)

  def _status(self, tau: float, tau_u: float) -> str:
    occupied = self.result.occupied_field >= float(measures.logit(tau))
    uncertain = ~occupied & (self.result.uncertain_field
                             >= float(measures.logit(tau_u)))
    unit = f"{self.result.units}³"
    volume = self.result.voxel_volume
    return (f"occupied {occupied.sum() * volume:.4g} {unit}, uncertain "
            f"{uncertain.sum() * volume:.4g} {unit}")

  def reset(self, _event=None) -> None:
    """Puts both sliders back to the result's own thresholds."""
    self.tau.value = self.result.threshold
    self.tau_u.value = self.result.uncertain_threshold


def _toggle(viewer: Viewer, name: str, checkbox) -> None:
  @checkbox.on_update
  def _(_event) -> None:
    handle = viewer.server.scene.get_handle_by_name(name)
    if handle is not None:
      handle.visible = checkbox.value


def _place_camera(server, result: CompletionResult) -> None:
  """Up along gravity; the camera above the object, beside the camera's
  view, so the hidden side (+x of the net frame) shows."""
  to_output = result.net_to_output
  up = to_output[:3, :3] @ np.array([0.0, 0.0, 1.0])
  centre = to_output[:3, 3]
  server.scene.set_up_direction(up / np.linalg.norm(up))
  camera = server.initial_camera
  camera.up = up / np.linalg.norm(up)
  camera.look_at = centre
  camera.position = to_output[:3, :3] @ np.array([-0.8, -1.6, 1.0]) + centre


def _add_grasps(server, grasps) -> None:
  """The best `MAX_GRASPS` open hands under `/grasps`, best first."""
  hands = grasps.meshes(MAX_GRASPS)
  for index, (hand, risky) in enumerate(zip(
      hands, grasps.enters_uncertain[:len(hands)], strict=True)):
    server.scene.add_mesh_simple(
      f"/grasps/{index}", np.asarray(hand.vertices, np.float32),
      np.asarray(hand.faces, np.uint32),
      color=_rgb(RISKY_GRASP_RGBA if risky else export.GRASP_RGBA))


def show(server, result: CompletionResult, grasps=None) -> Viewer:
  """Builds a result's scene and controls on a viser server.

  Args:
    server: a `viser.ViserServer` (`start_server`).
    result: the result to show.
    grasps: its `completion.grasps.ResultGrasps` (`read_grasps` of the
      folder's `grasps.json`), or None.

  Returns:
    The `Viewer`; its nodes are those of `NODES` there is data for.
  """
  gui, scene = server.gui, server.scene
  viewer = Viewer(server, result)
  _place_camera(server, result)
  gui.add_markdown(f"**{result.name}**: {result.method}, "
                   f"{result.resolution}³ voxels, {result.frame} frame, "
                   f"{result.units}")
  with gui.add_folder("Layers"):
    if len(result.points):
      side = result.voxel_volume ** (1.0 / 3.0)
      scene.add_point_cloud("/points", np.asarray(result.points, np.float32),
                            _rgb(export.POINTS_RGBA), point_size=side,
                            point_shape="circle")
      viewer.layers["/points"] = gui.add_checkbox("input points", True)
    viewer.layers["/occupied"] = gui.add_checkbox("occupied", True)
    viewer.layers["/uncertain"] = gui.add_checkbox("uncertain (red)", True)
    if grasps is not None and len(grasps):
      _add_grasps(server, grasps)
      shown = min(len(grasps), MAX_GRASPS)
      viewer.layers["/grasps"] = gui.add_checkbox(
        f"best {shown} of {len(grasps)} grasps", True)
  for name, checkbox in viewer.layers.items():
    _toggle(viewer, name, checkbox)
  with gui.add_folder("Thresholds"):
    tau_u = result.uncertain_threshold
    viewer.tau = gui.add_slider(
      "tau", min=_STEP, max=1.0 - _STEP, step=_STEP,
      initial_value=float(np.clip(result.threshold, _STEP, 1.0 - _STEP)),
      hint="p(occupied) at which the occupied mesh is drawn")
    viewer.tau_u = gui.add_slider(
      "tau_u", min=tau_u, max=max(tau_u, 1.0 - _STEP), step=_STEP,
      initial_value=tau_u, disabled=tau_u >= 1.0 - _STEP,
      hint="uncertain-field probability of the red region; it can only "
      "rise above the result's own tau_u (the file keeps no values below)")
    viewer.status = gui.add_markdown("")
    reset = gui.add_button("result's thresholds")
  viewer.remesh()
  viewer.tau.on_update(viewer.remesh)
  viewer.tau_u.on_update(viewer.remesh)
  reset.on_click(viewer.reset)
  return viewer
