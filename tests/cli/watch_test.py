"""`jaxsc complete --watch`: which files are read when (`watch.Folder`, on a
clock of the test's own), stopping on signals, and the command end to end
in a subprocess with the tiny model."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.dirname(__file__)))

import completion_helpers  # noqa: E402

from jaxsc import atomic  # noqa: E402
from jaxsc.cli import complete, watch  # noqa: E402
from jaxsc.io import clouds  # noqa: E402


class _Clock:
  def __init__(self):
    self.now = 0.0

  def __call__(self):
    return self.now


class _Messages:
  """`Folder`'s warn and error, kept."""

  def __init__(self):
    self.warnings, self.errors = [], []

  def warn(self, source, text):
    self.warnings.append(f"{source}: {text}")

  def error(self, text):
    self.errors.append(text)


def _folder(path, *, done=(), needs_sidecar=True, clock=None):
  messages = _Messages()
  folder = watch.Folder(path, is_done=lambda path, name: name in done,
                        needs_sidecar=needs_sidecar, warn=messages.warn,
                        error=messages.error, clock=clock or _Clock())
  return folder, messages


def _cloud(path, seed=0, count=300):
  rng = np.random.default_rng(seed)
  cloud = rng.normal(size=(count, 3)) * [0.03, 0.03, 0.04] + [0, 0, 0.6]
  clouds.write_cloud(path, cloud)


def _names(ready):
  return [(path.name, name) for path, name in ready]


def test_a_growing_file_waits_until_its_size_holds(tmp_path):
  folder, messages = _folder(tmp_path)
  _cloud(tmp_path / "a.ply")
  data = (tmp_path / "a.ply").read_bytes()
  (tmp_path / "a.ply").write_bytes(data[:1000])
  assert folder.poll() == []  # first seen
  with open(tmp_path / "a.ply", "ab") as f:
    f.write(data[1000:2000])
  assert folder.poll() == []  # still growing
  with open(tmp_path / "a.ply", "ab") as f:
    f.write(data[2000:])
  assert folder.poll() == []
  ready = folder.poll()
  assert _names(ready) == [("a.ply", "a")]
  assert folder.poll() == []  # handed out once
  folder.settle(ready[0][0], True)
  (tmp_path / "a.ply").write_bytes(data[:10])
  assert folder.poll() == [] and folder.poll() == []  # done is done
  assert messages.errors == messages.warnings == []


def test_a_depth_image_waits_for_its_sidecar(tmp_path):
  clock = _Clock()
  folder, _ = _folder(tmp_path, clock=clock)
  image = Image.fromarray(np.full((4, 5), 600, np.uint16))
  image.save(tmp_path / "d.png")
  image.save(tmp_path / "e.png")
  assert folder.poll() == [] and folder.poll() == []
  clock.now = 1.0
  (tmp_path / "d.json").write_text("{}")
  assert folder.poll() == []  # the sidecar just came: one more poll
  assert _names(folder.poll()) == [("d.png", "d")]
  # Without a sidecar a depth image is read in the end, to say what lacks.
  clock.now = watch.SIDECAR_WAIT_S + 0.1
  assert _names(folder.poll()) == [("e.png", "e")]
  # With --intrinsics no sidecar is waited for.
  other, _ = _folder(tmp_path, needs_sidecar=False)
  assert other.poll() == []
  assert _names(other.poll()) == [("d.png", "d"), ("e.png", "e")]


def test_a_failed_input_is_retried_when_it_changes(tmp_path):
  folder, _ = _folder(tmp_path)
  (tmp_path / "bad.ply").write_bytes(b"not a cloud")
  folder.poll()
  (path, _), = folder.poll()
  folder.settle(path, False)
  assert folder.poll() == [] and folder.poll() == []
  (tmp_path / "bad.json").write_text("{}")  # its sidecar counts too
  assert folder.poll() == []
  assert _names(folder.poll()) == [("bad.ply", "bad")]


def test_what_is_no_input_and_complete_outputs(tmp_path):
  for name in ("done.ply", ".partial.ply", "x_mask.png", "x.json",
               "notes.txt", "a.ply", "a.pcd"):
    (tmp_path / name).write_bytes(b"1")
  (tmp_path / "sub.ply").mkdir()
  Image.new("RGB", (4, 4)).save(tmp_path / "colour.png")
  folder, messages = _folder(tmp_path, done={"done"}, needs_sidecar=False)
  folder.poll()
  assert folder.skipped == 1
  # One output folder per stem: the second a.* is refused, saying why.
  assert _names(folder.poll()) == [("a.pcd", "a")]
  assert len(messages.errors) == 1 and "a.ply" in messages.errors[0]
  assert "same stem" in messages.errors[0]
  assert messages.warnings == [f"{tmp_path / 'colour.png'}: a colour "
                               f"image, skipped: depth images are 16-bit"]


def test_bags_are_inputs_once_whole(tmp_path):
  folder, messages = _folder(tmp_path)
  (tmp_path / "one.bag").write_bytes(b"1")
  (tmp_path / "one.bag.active").write_bytes(b"1")  # rosbag record's
  # A ROS 2 bag is a folder, whole once its recorder wrote metadata.yaml.
  two = tmp_path / "two"
  two.mkdir()
  (two / "two_0.mcap").write_bytes(b"12")
  assert folder.poll() == []
  assert _names(folder.poll()) == [("one.bag", "one")]
  (two / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
  assert folder.poll() == []
  with open(two / "two_0.mcap", "ab") as f:  # still written
    f.write(b"3")
  assert folder.poll() == []
  assert _names(folder.poll()) == [("two", "two")]
  assert messages.errors == messages.warnings == []


def _bag(path, kind, clouds):
  """A bag of `clouds` on /points (camera frame, no TF), written beside
  the watched folder and moved in whole."""
  import bag_helpers
  staging = path.parent.parent / "staging" / path.name
  staging.parent.mkdir(exist_ok=True)
  writer = bag_helpers.BagWriter(staging, kind)
  for i, cloud in enumerate(clouds):
    writer.cloud("/points", bag_helpers.T0 + i * bag_helpers.SECOND,
                 "optical", cloud)
  writer.close()
  os.rename(staging, path)


def _watch_in_process(inputs, out, model, drive):
  """Runs `jaxsc complete --watch` here (the main thread, for its signal
  handlers) while `drive()` runs in a thread, then SIGINT; returns the
  exit status and what `drive` raised."""
  failures = []

  def driver():
    try:
      drive()
    except BaseException as err:  # noqa: BLE001 - reported by the test
      failures.append(err)
    finally:
      os.kill(os.getpid(), signal.SIGINT)

  thread = threading.Thread(target=driver)
  with completion_helpers.sigint_handled_by(signal.default_int_handler):
    thread.start()
    try:
      status = _run("--watch", inputs, "-o", out, "--model", model,
                    "--topic=/points", "--resolution=32", "--nopreview",
                    "--formats=ply", "--quiet", "--watch_interval=0.02")
    finally:
      thread.join()
  return status, failures


def test_the_watch_completes_bags_message_by_message(tmp_path,
                                                     trinary_model_path):
  pytest.importorskip("rosbags")
  inputs, out = tmp_path / "in", tmp_path / "out"
  inputs.mkdir()
  rng = np.random.default_rng(0)
  clouds_ = [rng.normal(size=(300, 3)) * [0.03, 0.03, 0.04] + [0, 0, 0.6]
             for _ in range(3)]
  _bag(inputs / "one.bag", "ros1", clouds_[:2])  # there before the watch

  def result(name):
    return out / name / "result.json"

  def wait(name, seconds=180):
    deadline = time.monotonic() + seconds
    while not result(name).is_file():
      assert time.monotonic() < deadline, f"timed out waiting for {name}"
      time.sleep(0.05)

  def first():
    wait("one_0000")
    wait("one_0001")
    _bag(inputs / "two", "sqlite3", clouds_[2:])  # a ROS 2 bag folder
    wait("two_0000")

  status, failures = _watch_in_process(inputs, out, trinary_model_path,
                                       first)
  assert not failures, failures
  assert status == 0
  assert sorted(p.name for p in out.iterdir() if p.is_dir()) == [
    "one_0000", "one_0001", "two_0000"]
  summary = json.loads(result("two_0000").read_text())
  assert summary["input"].endswith("two:/points/two_0000")
  # A restart completes only the messages whose output is missing.
  kept = result("one_0000").stat().st_mtime_ns
  shutil.rmtree(out / "one_0001")
  status, failures = _watch_in_process(
    inputs, out, trinary_model_path, lambda: wait("one_0001"))
  assert not failures and status == 0, failures
  assert result("one_0000").stat().st_mtime_ns == kept
  assert result("two_0000").is_file()


def test_symlinks_out_of_the_folder_are_not_followed(tmp_path):
  inside, outside = tmp_path / "in", tmp_path / "elsewhere"
  inside.mkdir()
  outside.mkdir()
  for name in ("out.ply", "side.ply", "side.json"):
    (outside / name).write_bytes(b"1")
  (inside / "real.ply").write_bytes(b"1")
  (inside / "b.ply").write_bytes(b"1")
  (inside / "out.ply").symlink_to(outside / "out.ply")
  (inside / "up.ply").symlink_to("../elsewhere/out.ply")
  (inside / "link.ply").symlink_to("real.ply")  # stays inside: followed
  (inside / "b.json").symlink_to(outside / "side.json")
  folder, messages = _folder(inside)
  folder.poll()
  assert _names(folder.poll()) == [("link.ply", "link"),
                                   ("real.ply", "real")]
  assert sorted(messages.warnings) == [
    f"{inside / 'b.ply'}: its b.json is a symlink out of the watched "
    f"folder: ignored",
    f"{inside / 'out.ply'}: a symlink out of the watched folder: ignored",
    f"{inside / 'up.ply'}: a symlink out of the watched folder: ignored"]
  # Replaced by a regular file, an ignored input is looked at again.
  (inside / "out.ply").unlink()
  (inside / "out.ply").write_bytes(b"2")
  folder.poll()
  assert _names(folder.poll()) == [("out.ply", "out")]
  assert sorted(os.listdir(outside)) == ["out.ply", "side.json", "side.ply"]


class _Log:
  quiet = False

  def __init__(self):
    self.lines = []

  def error(self, text):
    self.lines.append(f"error: {text}")

  def warning(self, source, text):
    self.lines.append(f"warning: {source}: {text}")

  def info(self, text):
    self.lines.append(text)


def _watch_sending(tmp_path, sent):
  """Watches two inputs whose first completion sends itself `sent` (signal
  numbers) halfway through writing its folder; returns `(status, handled,
  log)`."""
  (tmp_path / "in").mkdir()
  out = tmp_path / "out"
  for name in ("a.ply", "b.ply"):
    (tmp_path / "in" / name).write_bytes(b"1")
  handled = []

  def complete_items(items):
    for _, name in items:
      handled.append(name)
      with atomic.replacing_folder(out / name) as folder:
        (folder / "half.txt").write_text("1")
        for number in sent:
          os.kill(os.getpid(), number)
        (folder / "result.json").write_text("{}")

  log = _Log()
  status = watch.watch(tmp_path / "in", complete_items,
                       is_done=lambda path, name: (
                         out / name / "result.json").is_file(),
                       needs_sidecar=True, interval=0.01, batch_size=1,
                       log=log)
  return status, handled, log


@pytest.mark.parametrize("signals", [1, 2])
def test_signals_stop_the_watch(tmp_path, signals):
  """One SIGINT finishes the view in progress, a second abandons it; no
  half-written result folder either way, and exit status 0."""
  with completion_helpers.sigint_handled_by(signal.default_int_handler):
    status, handled, log = _watch_sending(tmp_path,
                                          [signal.SIGINT] * signals)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
  assert status == 0 and handled == ["a"]
  assert os.listdir(tmp_path / "out") == ([] if signals == 2 else ["a"])
  summary = log.lines[-1]
  assert summary.startswith("watch stopped by SIGINT: ")
  assert ("abandoned" in summary) == (signals == 2)
  assert sorted(os.listdir(tmp_path / "in")) == ["a.ply", "b.ply"]


def test_an_ignored_sigint_stays_ignored(tmp_path):
  """A watch started as a shell's background job (SIGINT ignored) keeps
  ignoring it, as every other command does; SIGTERM still stops it."""
  with completion_helpers.sigint_handled_by(signal.SIG_IGN):
    status, handled, log = _watch_sending(
      tmp_path, [signal.SIGINT, signal.SIGTERM])
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
  assert status == 0 and handled == ["a"]
  assert os.listdir(tmp_path / "out") == ["a"]
  assert log.lines[-1].startswith("watch stopped by SIGTERM: ")
  assert "abandoned" not in log.lines[-1]


def _run(*args):
  return completion_helpers.run_command(complete.run, "jaxsc complete",
                                        *args)


def test_usage_and_the_output_lock(tmp_path, trinary_model_path, capsys):
  (tmp_path / "in").mkdir()
  _cloud(tmp_path / "in" / "a.ply")
  out = tmp_path / "out"
  assert _run("--watch", tmp_path / "nope", "-o", out) == 2
  assert "no such folder" in capsys.readouterr().err
  assert _run(tmp_path / "in" / "a.ply", "--watch", tmp_path / "in", "-o",
              out) == 2
  assert "not both" in capsys.readouterr().err
  out.mkdir()
  with atomic.exclusive(out):
    assert _run("--watch", tmp_path / "in", "-o", out, "--model",
                trinary_model_path) == 1
  assert "another `jaxsc complete` run" in capsys.readouterr().err
  assert os.listdir(out) == [atomic.LOCK_FILE]


def _wait(predicate, what, process, seconds=180):
  deadline = time.monotonic() + seconds
  while not predicate():
    assert process.poll() is None, f"the watch ended waiting for {what}"
    assert time.monotonic() < deadline, f"timed out waiting for {what}"
    time.sleep(0.05)


def test_the_watch_end_to_end(tmp_path, trinary_model_path, table_view):
  inputs, out, outside = tmp_path / "in", tmp_path / "out", tmp_path / "o"
  inputs.mkdir()
  outside.mkdir()
  _cloud(inputs / "first.ply")  # there before the watch: completed too
  _cloud(outside / "away.ply", 3)
  err_path = tmp_path / "stderr.txt"
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  # Started with SIGINT handled: an ignored one (xdist) stays ignored.
  command = completion_helpers.terminal_command(
    "complete", "--watch", str(inputs), "-o", str(out), "--model",
    str(trinary_model_path), "--resolution=32", "--nopreview",
    "--formats=ply")
  with open(err_path, "w") as err:
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE,
                               stderr=err, text=True)
  try:
    def result(name):
      return lambda: (out / name / "result.json").is_file()

    _wait(result("first"), "first", process)
    _cloud(inputs / "second.ply", 1)
    _wait(result("second"), "second", process)
    # A bad file: one error line, and the watch goes on.
    (inputs / "bad.ply").write_bytes(b"ply\nformat nonsense\n")
    (inputs / "away.ply").symlink_to(outside / "away.ply")
    _wait(lambda: "error: " in err_path.read_text(), "the error", process)
    # A depth image without its sidecar yet is not read...
    depth = np.rint(table_view.depth * 1000).astype(np.uint16)
    Image.fromarray(depth).save(inputs / "depth.png")
    time.sleep(1.5)
    assert not (out / "depth").exists()
    # ... until the sidecar with its intrinsics comes.
    k = table_view.intrinsics
    (inputs / "depth.json").write_text(json.dumps({
      "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                     "width": k.width, "height": k.height},
      "camera_to_world": table_view.camera_to_world.tolist()}))
    _wait(result("depth"), "depth", process)
    _cloud(inputs / "third.ply", 2)
    _wait(result("third"), "third", process)
    process.send_signal(signal.SIGINT)
    stdout, _ = process.communicate(timeout=60)
  finally:
    if process.poll() is None:
      process.kill()
      process.wait()
  stderr = err_path.read_text()
  assert process.returncode == 0, stderr
  assert sorted(os.listdir(out)) == [atomic.LOCK_FILE, "depth", "first",
                                     "second", "third"]
  for name in ("depth", "first", "second", "third"):
    assert sorted(os.listdir(out / name)) == [
      "labels.npz", "mesh.ply", "result.json", "uncertain.ply",
      "uncertain_points.ply"]
  summary = json.loads((out / "depth" / "result.json").read_text())
  assert summary["frame"]["orientation_from"] == "sidecar"
  errors = [line for line in stderr.splitlines()
            if line.startswith("error:")]
  assert len(errors) == 1 and "bad.ply" in errors[0], stderr
  assert "away.ply: a symlink out of the watched folder" in stderr
  assert "watch stopped by SIGINT: 4 completed, 1 failed" in stdout
  assert sorted(os.listdir(inputs)) == [
    "away.ply", "bad.ply", "depth.json", "depth.png", "first.ply",
    "second.ply", "third.ply"]
