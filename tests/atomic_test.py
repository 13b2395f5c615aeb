"""Atomic writes leave the old file or the new one, never a partial one."""

import os

import pytest

from jaxsc import atomic


def test_write_replaces_and_leaves_no_temporary(tmp_path):
  path = tmp_path / "sub" / "out.txt"
  atomic.write_text(path, "first")
  atomic.write_bytes(path, b"second", sync=True)
  assert path.read_bytes() == b"second"
  assert os.listdir(path.parent) == ["out.txt"]


def test_failed_write_keeps_the_old_file(tmp_path):
  path = tmp_path / "model.npz"
  path.write_bytes(b"old")
  with pytest.raises(RuntimeError, match="disk"):
    with atomic.replacing(path, suffix=".tmp.npz") as tmp:
      assert tmp.endswith(".tmp.npz") and os.path.dirname(tmp) == str(
        tmp_path)
      with open(tmp, "wb") as f:
        f.write(b"half")
      raise RuntimeError("disk full")
  assert path.read_bytes() == b"old"
  assert os.listdir(tmp_path) == ["model.npz"]


@pytest.fixture
def umask():
  """Sets the process umask for one test and restores it afterwards."""
  old = os.umask(0o022)
  yield lambda mask: os.umask(mask)
  os.umask(old)


@pytest.mark.parametrize("mask,file_mode,dir_mode", [
  (0o022, 0o644, 0o755), (0o002, 0o664, 0o775), (0o077, 0o600, 0o700)],
  ids=["umask022", "umask002", "umask077"])
def test_files_get_the_mode_of_a_new_file(tmp_path, umask, mask, file_mode,
                                          dir_mode):
  # mkstemp's 0600 survived the rename: shared datasets were unreadable.
  umask(mask)
  path = tmp_path / "made" / "out.txt"
  atomic.write_text(path, "x")
  with atomic.replacing(tmp_path / "made" / "a.npz", suffix=".tmp.npz") as t:
    assert os.stat(t).st_mode & 0o777 == file_mode
  assert os.stat(path).st_mode & 0o777 == file_mode
  assert os.stat(tmp_path / "made" / "a.npz").st_mode & 0o777 == file_mode
  assert os.stat(path.parent).st_mode & 0o777 == dir_mode


def test_a_folder_is_replaced_as_a_whole(tmp_path):
  target = tmp_path / "view"
  target.mkdir()
  (target / "old.txt").write_text("old")
  with pytest.raises(RuntimeError):
    with atomic.replacing_folder(target) as tmp:
      (tmp / "mesh.ply").write_text("new")
      raise RuntimeError("killed half way")
  assert sorted(p.name for p in tmp_path.iterdir()) == ["view"]
  assert [p.name for p in target.iterdir()] == ["old.txt"]
  with atomic.replacing_folder(target) as tmp:
    (tmp / "mesh.ply").write_text("new")
    assert not (target / "mesh.ply").exists()
  assert sorted(p.name for p in tmp_path.iterdir()) == ["view"]
  assert [p.name for p in target.iterdir()] == ["mesh.ply"]


def test_stale_temporary_folders_of_a_killed_writer_are_removed(tmp_path):
  (tmp_path / "view").mkdir()
  (tmp_path / ".view.0123456789ab.tmpdir").mkdir()
  (tmp_path / ".view.0123456789ab.old").mkdir()
  (tmp_path / ".view.notrandom.tmpdir").mkdir()  # not ours: kept
  atomic.remove_stale_folders(tmp_path)
  assert sorted(p.name for p in tmp_path.iterdir()) == [
    ".view.notrandom.tmpdir", "view"]


def test_one_process_at_a_time_holds_a_folder(tmp_path):
  import subprocess
  import sys

  holder = subprocess.Popen(
    [sys.executable, "-c",
     "import sys, time; from jaxsc import atomic\n"
     f"with atomic.exclusive({str(tmp_path)!r}):\n"
     "  print('held', flush=True); time.sleep(60)"],
    stdout=subprocess.PIPE, text=True)
  try:
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(atomic.FolderBusy, match=r"\.lock"):
      with atomic.exclusive(tmp_path):
        pass
  finally:
    holder.kill()  # SIGKILL: the kernel still drops the lock.
    holder.wait()
  with atomic.exclusive(tmp_path):
    assert (tmp_path / atomic.LOCK_FILE).exists()


def test_members_of_one_run_share_a_folder_and_exclude_others(tmp_path):
  # flock conflicts between two open files, even in one process.
  with atomic.exclusive(tmp_path, member=0):
    with atomic.exclusive(tmp_path, member=1):
      with pytest.raises(atomic.FolderBusy, match=r"\.lock\.1"):
        with atomic.exclusive(tmp_path, member=1):
          pass
    with pytest.raises(atomic.FolderBusy, match=r"\.lock$"):
      with atomic.exclusive(tmp_path):
        pass
  with atomic.exclusive(tmp_path):
    with pytest.raises(atomic.FolderBusy, match=r"\.lock$"):
      with atomic.exclusive(tmp_path, member=0):
        pass


def test_a_member_removes_only_its_own_stale_folders(tmp_path):
  for name in ("a", "b.v2"):
    (tmp_path / f".{name}.0123456789ab.tmpdir").mkdir()
  atomic.remove_stale_folders(tmp_path, names=["b.v2", "c"])
  assert [p.name for p in tmp_path.iterdir()] == [".a.0123456789ab.tmpdir"]
