"""Shard members read back exactly, from one thread or many at once."""

import concurrent.futures
import io

import numpy as np
import pytest

from jaxsc.data import shard


def _npy_bytes(array):
  buffer = io.BytesIO()
  np.lib.format.write_array(buffer, array, allow_pickle=False)
  return buffer.getvalue()


@pytest.mark.parametrize("array", [
  np.arange(24, dtype=np.float32).reshape(2, 3, 4),
  np.asfortranarray(np.arange(12, dtype=np.int16).reshape(3, 4)),
  np.zeros((0, 3), np.float64),
  np.array(7, np.uint8),
  np.array([True, False, True]),
])
def test_read_npy_equals_numpy(array):
  got = shard.read_npy(io.BytesIO(_npy_bytes(array)))
  np.testing.assert_array_equal(got, array)
  assert got.dtype == array.dtype and got.shape == array.shape
  assert got.flags.writeable


def test_read_npy_refuses_object_arrays_and_truncation():
  with pytest.raises(ValueError, match="object"):
    shard.read_npy(io.BytesIO(_npy_bytes_object()))
  data = _npy_bytes(np.arange(100, dtype=np.float64))
  with pytest.raises(ValueError, match="truncated"):
    shard.read_npy(io.BytesIO(data[:-8]))


def _npy_bytes_object():
  # Written by hand: numpy refuses to write object arrays without pickle.
  header = {"descr": "|O", "fortran_order": False, "shape": (1,)}
  buffer = io.BytesIO()
  np.lib.format.write_array_header_1_0(buffer, header)
  return buffer.getvalue() + b"\x80\x04N."


def test_many_threads_read_one_shard_correctly(tmp_path):
  # Grain reads with several threads; each must see its own array intact.
  rng = np.random.default_rng(0)
  arrays = {f"a{i:02d}": rng.normal(size=(50, 3)).astype(np.float32)
            for i in range(40)}
  path = str(tmp_path / "s.npz")
  shard.write_shard(path, arrays, meta={"k": 1})
  reader = shard.ShardReader(path)
  assert reader.meta == {"k": 1}
  names = list(arrays) * 10
  with concurrent.futures.ThreadPoolExecutor(8) as pool:
    got = list(pool.map(lambda n: (n, reader[n]), names))
  for name, array in got:
    np.testing.assert_array_equal(array, arrays[name])
