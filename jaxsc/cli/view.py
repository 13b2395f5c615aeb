"""`jaxsc view`: look at a result folder in the browser.

  jaxsc view OUT/mug_0001                 http://127.0.0.1:8080 on this machine
  jaxsc view OUT/mug_0001 --port 0        a free port
  jaxsc view OUT/mug_0001 --host 0.0.0.0  every network this machine is on

Serves one result folder of `jaxsc complete` or `jaxsc demo` as a page
made with viser: the input points, the occupied mesh and the translucent
red uncertain region, the best grasps where the folder has grasps.json
(`jaxsc complete --grasps N`), a toggle per layer, and sliders for tau and tau_u
that re-threshold the stored probability grids (labels.npz) live, with
marching cubes (`jaxsc.completion.viewer`). Open the printed address in a
browser; Ctrl-C stops the server.

The server listens on 127.0.0.1 unless --host says otherwise, and sends
only this folder's result: it serves no files (neither the folder's nor
any other), and the page's share button is off. A --host other than
loopback lets anyone who can reach this machine on that network see the
scene. The viewer needs the optional viser: pip install 'jaxsc[view]'.

Exit status: 0 after Ctrl-C, 1 if the folder is no readable result or
viser is missing, 2 for a usage error.
"""

from __future__ import annotations

import ipaddress
import pathlib
import signal
import sys
import time

from absl import app

from jaxsc.cli import command

COMMAND = command.Command("view", __doc__, args=True,
                          quiet="errors and the address")
_HOST = COMMAND.define(
  "string", "host", "127.0.0.1", "address to listen on; other than "
  "loopback, anyone on that network can see the scene")
_PORT = COMMAND.define(
  "integer", "port", 8080, "port to listen on (0: a free one); a taken "
  "port moves on to the next free one", lower_bound=0, upper_bound=65535)


def is_loopback(host: str) -> bool:
  """Whether an address keeps the server on this machine."""
  if host == "localhost":
    return True
  try:
    return ipaddress.ip_address(host).is_loopback
  except ValueError:
    return False


def url(host: str, port: int) -> str:
  """The page's address."""
  return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


def main(argv: list[str]) -> int:
  """Serves the folder until Ctrl-C (absl main); returns the exit status."""
  if len(argv) != 2:
    raise app.UsageError("give one result folder" if len(argv) < 2 else
                         f"give one result folder, not {len(argv) - 1}")
  return serve(pathlib.Path(argv[1]), _HOST.value, _PORT.value,
               COMMAND.quiet.value)


# A SIGINT taken by another thread than the main one (one of the server's,
# e.g. sent with pthread_kill) runs Python's handler only when the main
# thread next wakes; one long sleep would outlast it by up to its length.
_WAKE_S = 0.25


def _sleep_until_interrupted() -> None:
  """Sleeps until Ctrl-C raises KeyboardInterrupt, under Python's own
  handler: `jaxsc.cli.main`'s ends the process at once, and the server
  is stopped here first. An ignored SIGINT stays ignored."""
  with command.handling(command.sigint_unless_ignored(),
                        signal.default_int_handler):
    while True:
      time.sleep(_WAKE_S)


def serve(folder: pathlib.Path, host: str = "127.0.0.1", port: int = 8080,
          quiet: bool = False) -> int:
  """Serves one result folder until Ctrl-C (`jaxsc view`, `jaxsc complete
  --view`); returns the exit status (module docstring)."""
  from jaxsc.completion import grasps as grasps_lib
  from jaxsc.completion import viewer
  from jaxsc.completion.result import CompletionResult
  from jaxsc.io.errors import InputError

  say = (lambda *a: None) if quiet else print
  if not folder.is_dir():
    print(f"error: {folder}: no such folder", file=sys.stderr)
    return 1
  try:
    viewer.import_viser()
    result = CompletionResult.load(folder)
  except (ImportError, InputError) as err:
    print(f"error: {err}", file=sys.stderr)
    return 1
  grasps = None
  if (folder / grasps_lib.GRASPS_FILE).is_file():
    try:
      grasps = grasps_lib.read_grasps(folder / grasps_lib.GRASPS_FILE)
    except InputError as err:  # the rest of the folder is still worth seeing
      print(f"warning: {err}; showing no grasps", file=sys.stderr)
  if not is_loopback(host):
    print(f"warning: --host {host}: anyone who can reach this machine on "
          f"that network can see the scene", file=sys.stderr)
  server = None
  try:
    server = viewer.start_server(host, port, label=f"jaxsc {result.name}")
    viewer.show(server, result, grasps)
    bound = server.get_port()
    if port and bound != port:
      say(f"port {port} is taken; using {bound}")
    print(f"{url(host, bound)}  {folder} (Ctrl-C stops)", flush=True)
    _sleep_until_interrupted()
  except OSError as err:  # e.g. an address this machine does not have
    print(f"error: --host {host}: {err}", file=sys.stderr)
    return 1
  except KeyboardInterrupt:
    say("stopped")
    return 0
  finally:
    if server is not None:
      viewer.stop_server(server)


def run(argv: list[str]) -> None:
  """Entry point used by `jaxsc.cli.main`."""
  COMMAND.run(main, argv)


if __name__ == "__main__":
  run([COMMAND.program] + sys.argv[1:])
