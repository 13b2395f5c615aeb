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
