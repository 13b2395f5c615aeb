"""`jaxsc view` and `jaxsc.completion.viewer`: the scene of a saved result
on a viser server, live thresholds, loopback only, Ctrl-C.

The result is built from analytic fields (a ball, and an uncertain blob on
its +x side) and saved, so no model compiles; the viewer reads it back
with `CompletionResult.load`, as the command does.
"""

import os
import pathlib
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

pytest.importorskip("viser")

import completion_helpers  # noqa: E402

from jaxsc.cli import main  # noqa: E402
from jaxsc.cli import view as view_cli  # noqa: E402
from jaxsc.completion import grasps as grasps_lib  # noqa: E402
from jaxsc.completion import result as result_lib  # noqa: E402
from jaxsc.completion import viewer  # noqa: E402
from jaxsc.completion.result import CompletionResult  # noqa: E402
from jaxsc.grasping import gripper as gripper_lib  # noqa: E402
from jaxsc.meshing import export, marching  # noqa: E402
from jaxsc.meshing.grid import VoxelGrid  # noqa: E402
from jaxsc.uncertainty import measures, rules  # noqa: E402

TAU, TAU_U = 0.5, 0.3
PADDING = 1.5


def synthetic_result(resolution: int = 32) -> CompletionResult:
  """A result whose occupied field is a ball of radius 0.4 (net frame) at
  tau 0.5, its uncertain field a ball of 0.3 around (0.6, 0, 0), masked
  as a method's; output frame: 0.1 m per net unit, 0.6 m ahead."""
  centres = VoxelGrid(resolution, PADDING).points(
    np.arange(resolution ** 3)).reshape((resolution,) * 3 + (3,))
  occupied = (10.0 * (0.4 - np.linalg.norm(centres, axis=-1))).astype(
    np.float32)
  blob = 10.0 * (0.3 - np.linalg.norm(centres - [0.6, 0.0, 0.0], axis=-1))
  levels = float(measures.logit(TAU)), float(measures.logit(TAU_U))
  mask = (blob >= levels[1]) & (occupied < levels[0])
  uncertain = rules.masked_field(blob, mask, levels[1]).astype(np.float32)
  labels = np.where(occupied >= levels[0], 1, np.where(
    uncertain >= levels[1], 2, 0)).astype(np.uint8)
  to_output = np.diag([0.1, 0.1, 0.1, 1.0])
  to_output[:3, 3] = [0.0, 0.0, 0.6]
  rng = np.random.default_rng(0)
  seen = rng.normal(size=(400, 3))
  seen = 0.4 * seen / np.linalg.norm(seen, axis=1, keepdims=True)
  seen = seen[seen[:, 0] < 0]  # the camera sees the -x half
  centres_2 = result_lib.voxel_centres(labels, 2, PADDING)
  return CompletionResult(
    source="ball.ply",
    occupied_surface=marching.extract(occupied, levels[0], padding=PADDING,
                                      affine=to_output),
    uncertain_surface=marching.extract(uncertain, levels[1],
                                       padding=PADDING, affine=to_output),
    uncertain_points=centres_2 @ to_output[:3, :3].T + to_output[:3, 3],
    points=seen @ to_output[:3, :3].T + to_output[:3, 3], labels=labels,
    occupied_field=occupied, uncertain_field=uncertain,
    grid_bounds=result_lib.grid_bounds(PADDING), net_to_output=to_output,
    center=np.zeros(3), scale=0.1, camera_to_gravity=np.eye(4),
    method="trinary", threshold=TAU, uncertain_threshold=TAU_U,
    model={"id": "analytic"}, frame="camera", frame_source="gravity",
    units="m")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
  out = tmp_path_factory.mktemp("view") / "ball"
  synthetic_result().save(out, preview=False)
  return out


@pytest.fixture(scope="module")
def shown(folder):
  server = viewer.start_server("127.0.0.1", 0)
  try:
    yield server, viewer.show(server, CompletionResult.load(folder))
  finally:
    viewer.stop_server(server)


def _mesh(server, name):
  handle = server.scene.get_handle_by_name(name)
  assert handle is not None, name
  return np.asarray(handle.vertices), np.asarray(handle.faces)


def test_the_scene_holds_points_and_both_meshes(shown, folder):
  server, view = shown
  saved = CompletionResult.load(folder)
  layers = ("/points", "/occupied", "/uncertain")  # no grasps.json
  for name in layers:
    assert server.scene.get_handle_by_name(name) is not None, name
  assert server.scene.get_handle_by_name("/grasps/0") is None
  points = server.scene.get_handle_by_name("/points").points
  np.testing.assert_allclose(points, saved.points, atol=1e-3)  # float16
  assert set(view.layers) == set(layers)
  # At the result's thresholds the meshes are the saved ones (the fields
  # went through float16).
  for name, mesh in (("/occupied", saved.occupied_mesh),
                     ("/uncertain", saved.uncertain_mesh)):
    vertices, faces = _mesh(server, name)
    assert len(faces) == len(mesh.faces) > 0, name
    np.testing.assert_allclose(vertices.min(0), mesh.bounds[0], atol=1e-3)
    np.testing.assert_allclose(vertices.max(0), mesh.bounds[1], atol=1e-3)
  assert view.thresholds == (TAU, TAU_U)
  assert "occupied" in view.status.content


def test_sliders_rethreshold_the_stored_fields(shown):
  server, view = shown
  before, _ = _mesh(server, "/occupied")
  uncertain_before, _ = _mesh(server, "/uncertain")
  view.tau.value = 0.8
  after, _ = _mesh(server, "/occupied")
  assert view.thresholds == (0.8, TAU_U)
  assert len(after) != len(before)
  # logit(0.8) = 10 (0.4 - r): the ball's radius drops to about 0.26.
  radius = np.ptp(after[:, 0]) / 2 / 0.1
  assert 0.22 < radius < 0.3, radius
  view.tau_u.value = 0.9
  uncertain_after, _ = _mesh(server, "/uncertain")
  assert np.ptp(uncertain_after, axis=0).max() < np.ptp(
    uncertain_before, axis=0).max()
  view.reset()
  assert view.thresholds == (TAU, TAU_U)
  np.testing.assert_allclose(_mesh(server, "/occupied")[0], before)
  # tau_u cannot go below the result's own: the file keeps nothing there.
  assert view.tau_u.min == pytest.approx(TAU_U)


def test_grasps_are_drawn_green_or_orange_and_toggle(folder, tmp_path):
  hands = np.tile(np.eye(4), (12, 1, 1))
  hands[:, 0, 3] = np.linspace(-0.1, 0.1, 12)
  planned = grasps_lib.ResultGrasps(
    grasps=gripper_lib.Grasps(hands, np.full(12, 0.03),
                              np.linspace(1.0, 0.5, 12),
                              np.zeros((12, 2, 3))),
    enters_uncertain=np.arange(12) == 1, avoid="none", frame="camera",
    units="m", gripper=gripper_lib.Gripper(), table_height=None,
    requested=12, num_candidates=40)
  grasps_lib.write_grasps(tmp_path / "grasps.json", planned)
  server = viewer.start_server("127.0.0.1", 0)
  try:
    view = viewer.show(server, CompletionResult.load(folder),
                       grasps_lib.read_grasps(tmp_path / "grasps.json"))
    names = [f"/grasps/{i}" for i in range(viewer.MAX_GRASPS)]
    handles = [server.scene.get_handle_by_name(n) for n in names]
    assert all(h is not None for h in handles)
    assert server.scene.get_handle_by_name(
      f"/grasps/{viewer.MAX_GRASPS}") is None  # the best 10 of 12 only
    green = tuple(export.GRASP_RGBA[:3])
    assert tuple(handles[0].color) == green
    assert tuple(handles[1].color) == viewer.RISKY_GRASP_RGBA[:3]
    # The best hand sits at the first pose: its x centre is -0.1.
    assert np.asarray(handles[0].vertices)[:, 0].mean() == pytest.approx(
      -0.1, abs=0.02)
    assert view.layers["/grasps"].label == "best 10 of 12 grasps"
    view.layers["/grasps"].value = False
    assert not server.scene.get_handle_by_name("/grasps").visible
  finally:
    viewer.stop_server(server)


def test_toggles_hide_layers_and_survive_a_remesh(shown):
  server, view = shown
  view.layers["/occupied"].value = False
  assert not server.scene.get_handle_by_name("/occupied").visible
  view.tau.value = 0.6
  assert not server.scene.get_handle_by_name("/occupied").visible
  assert server.scene.get_handle_by_name("/uncertain").visible
  view.layers["/occupied"].value = True
  view.reset()
  assert server.scene.get_handle_by_name("/occupied").visible


def _listening(port: int) -> list[str]:
  """The local addresses of the TCP sockets listening on `port`."""
  out = []
  for table, family in (("/proc/net/tcp", 4), ("/proc/net/tcp6", 6)):
    if not os.path.exists(table):
      continue
    for line in pathlib.Path(table).read_text().splitlines()[1:]:
      local, state = line.split()[1], line.split()[3]
      address, hex_port = local.split(":")
      if state != "0A" or int(hex_port, 16) != port:  # 0A: LISTEN
        continue
      raw = bytes.fromhex(address)
      # /proc prints each 32-bit word in host (little-endian) order.
      raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
      out.append(socket.inet_ntop(socket.AF_INET if family == 4
                                  else socket.AF_INET6, raw))
  return out


def _other_addresses() -> list[str]:
  """This machine's IPv4 addresses that are not loopback (maybe none)."""
  found = set()
  try:
    found |= {info[4][0] for info in socket.getaddrinfo(
      socket.gethostname(), None, socket.AF_INET)}
  except OSError:
    pass
  try:  # a UDP connect sends nothing; it only picks the outgoing address
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
      probe.connect(("10.255.255.255", 1))
      found.add(probe.getsockname()[0])
  except OSError:
    pass
  return sorted(a for a in found if not a.startswith("127."))


def _get(url: str) -> int:
  try:
    with urllib.request.urlopen(url, timeout=10) as response:
      return response.status
  except urllib.error.HTTPError as err:
    return err.code


def test_listens_on_loopback_only_and_serves_no_files(shown):
  server, _ = shown
  port = server.get_port()
  if os.path.exists("/proc/net/tcp"):
    assert _listening(port) == ["127.0.0.1"]
  for address in _other_addresses():
    with pytest.raises(OSError):
      socket.create_connection((address, port), timeout=2).close()
  base = f"http://127.0.0.1:{port}"
  assert _get(base + "/") == 200  # viser's page
  for path in ("/labels.npz", "/result.json", "/../result.json",
               "/%2e%2e/result.json", "/etc/passwd"):
    assert _get(base + path) == 404, path
  # The page's share button would open a public tunnel: it is off.
  assert server.request_share_url() is None


def test_hosts(capsys):
  assert view_cli.is_loopback("127.0.0.1") and view_cli.is_loopback("::1")
  assert view_cli.is_loopback("localhost")
  assert not view_cli.is_loopback("0.0.0.0")
  assert view_cli.url("::1", 8) == "http://[::1]:8"
  # viser would retry 1000 ports and then wait forever on an address the
  # machine does not have (TEST-NET-3): it fails first.
  with pytest.raises(OSError):
    viewer.check_host("203.0.113.7")


def _run(*args):
  try:
    main.run(["jaxsc", "view", *map(str, args)])
  except SystemExit as exit_:
    return exit_.code
  raise AssertionError("the command did not exit")


def test_command_errors(tmp_path, folder, capsys, monkeypatch):
  assert _run(tmp_path / "nope") == 1
  assert "no such folder" in capsys.readouterr().err
  assert _run(tmp_path) == 1
  assert "result.json" in capsys.readouterr().err
  assert _run(folder, folder) == 2
  assert "give one result folder" in capsys.readouterr().err
  assert _run(folder, "--port=70000") == 2
  capsys.readouterr()
  assert _run(folder, "--host=203.0.113.7", "--port=0") == 1
  err = capsys.readouterr().err
  assert "warning: --host 203.0.113.7: anyone" in err
  assert "error: --host 203.0.113.7" in err
  monkeypatch.setitem(sys.modules, "viser", None)  # as if not installed
  assert _run(folder) == 1
  assert "pip install 'jaxsc[view]'" in capsys.readouterr().err
  with pytest.raises(ImportError, match=r"jaxsc\[view\]"):
    viewer.start_server()


class _Overslept(Exception):
  pass


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(),
                    reason="signal handlers need the main thread")
def test_ctrl_c_caught_by_another_thread_still_stops_the_sleep():
  # A SIGINT taken by another thread than the main one (sent to a helper
  # thread here with pthread_kill) runs Python's handler only when the main
  # thread wakes, so the sleep must wake by itself. A watchdog signal to
  # the main thread ends the test if it does not (the old hour-long sleep);
  # it fires only while the sleep still runs, never after the test.
  main_thread = threading.get_ident()
  woke = threading.Event()

  def alarm(*_):
    raise _Overslept

  def helper():
    time.sleep(0.2)
    signal.pthread_kill(threading.get_ident(), signal.SIGINT)
    if not woke.wait(10):
      signal.pthread_kill(main_thread, signal.SIGUSR1)

  previous = signal.signal(signal.SIGUSR1, alarm)
  thread = threading.Thread(target=helper, daemon=True)
  start = time.monotonic()
  with completion_helpers.sigint_handled_by(signal.default_int_handler):
    try:
      thread.start()
      with pytest.raises(KeyboardInterrupt):
        view_cli._sleep_until_interrupted()
    finally:
      woke.set()
      thread.join()
      signal.signal(signal.SIGUSR1, previous)
  assert time.monotonic() - start < 5


def test_command_serves_until_ctrl_c(folder, tmp_path):
  # Started as from a terminal: a SIGINT ignored by whoever ran pytest
  # (xdist's workers, a background job) stays ignored in `jaxsc view`, by
  # design, and was the hang this test met in such runs. PYTHONFAULTHANDLER:
  # a process that does not stop is aborted below and prints every thread's
  # stack.
  env = dict(os.environ, JAX_PLATFORMS="cpu", JAXSC_COMPILATION_CACHE="off",
             PYTHONFAULTHANDLER="1")
  process = subprocess.Popen(
    completion_helpers.terminal_command("view", str(folder), "--port=0"),
    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    cwd=tmp_path)
  try:
    ready, _, _ = select.select([process.stdout], [], [], 120)
    assert ready, "no address printed"
    line = process.stdout.readline()
    assert line.startswith("http://127.0.0.1:"), line
    assert str(folder) in line
    address = line.split()[0]
    assert _get(address + "/") == 200
    process.send_signal(signal.SIGINT)
    try:
      out, err = process.communicate(timeout=60)
    except subprocess.TimeoutExpired:
      process.send_signal(signal.SIGABRT)
      out, err = process.communicate(timeout=30)
      pytest.fail(f"still running 60 s after SIGINT; its threads:\n{err}")
  finally:
    if process.poll() is None:
      process.kill()
      process.communicate()
  assert process.returncode == 0, err
  assert out.strip().endswith("stopped"), out
  assert "Traceback" not in err and "warning" not in err, err
