"""Tests of jaxsc.io.clouds: PLY, PCD, XYZ, NPY/NPZ readers and writers."""

import struct

import numpy as np
import pytest
import trimesh

from jaxsc.io import clouds, pcd
from jaxsc.io.errors import InputError


@pytest.fixture
def points():
  return np.random.default_rng(0).normal(size=(257, 3)).astype(np.float32)


@pytest.mark.parametrize("name", ["a.ply", "a.pcd", "a.xyz", "a.npy"])
def test_write_then_read_round_trips(tmp_path, points, name):
  clouds.write_cloud(tmp_path / name, points)
  np.testing.assert_allclose(clouds.read_cloud(tmp_path / name), points,
                             rtol=1e-7, atol=1e-7)


def test_ascii_pcd_round_trips(tmp_path, points):
  clouds.write_cloud(tmp_path / "a.pcd", points, pcd_data="ascii")
  np.testing.assert_allclose(clouds.read_cloud(tmp_path / "a.pcd"), points,
                             rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_reads_trimesh_ply_with_colours_and_faces(tmp_path, encoding):
  mesh = trimesh.creation.box()
  mesh.visual.vertex_colors = [255, 0, 0, 255]
  (tmp_path / "m.ply").write_bytes(
    trimesh.exchange.ply.export_ply(mesh, encoding=encoding))
  np.testing.assert_allclose(clouds.read_cloud(tmp_path / "m.ply"),
                             mesh.vertices, atol=1e-6)


def test_big_endian_ply(tmp_path, points):
  head = (b"ply\nformat binary_big_endian 1.0\ncomment made by hand\n"
          b"element vertex 257\nproperty double x\nproperty double y\n"
          b"property double z\nproperty uchar red\nend_header\n")
  rows = np.zeros(257, [("x", ">f8"), ("y", ">f8"), ("z", ">f8"),
                        ("red", "u1")])
  rows["x"], rows["y"], rows["z"] = points.T
  (tmp_path / "b.ply").write_bytes(head + rows.tobytes())
  np.testing.assert_allclose(clouds.read_cloud(tmp_path / "b.ply"), points)


def test_pcd_with_extra_fields_and_nan(tmp_path):
  text = ("VERSION .7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\n"
          "COUNT 1 1 1 1\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n"
          "1 2 3 0\nnan nan nan 0\n4 5 6 7\n")
  (tmp_path / "c.pcd").write_text(text)
  out = clouds.read_cloud(tmp_path / "c.pcd")
  assert out.shape == (3, 3)
  np.testing.assert_array_equal(out[[0, 2]], [[1, 2, 3], [4, 5, 6]])
  assert np.isnan(out[1]).all()


def _pcd_compressed(points: np.ndarray) -> bytes:
  """binary_compressed PCD whose LZF stream has literal runs only."""
  columns = b"".join(np.ascontiguousarray(points[:, i]).astype("<f4")
                     .tobytes() for i in range(3))
  stream = bytearray()
  for start in range(0, len(columns), 32):
    chunk = columns[start:start + 32]
    stream += bytes([len(chunk) - 1]) + chunk
  head = ("VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
          f"WIDTH {len(points)}\nHEIGHT 1\nPOINTS {len(points)}\n"
          "DATA binary_compressed\n").encode()
  return head + struct.pack("<II", len(stream), len(columns)) + stream


def test_binary_compressed_pcd(tmp_path, points):
  (tmp_path / "z.pcd").write_bytes(_pcd_compressed(points))
  np.testing.assert_array_equal(clouds.read_cloud(tmp_path / "z.pcd"),
                                points)


def test_lzf_back_references_overlap():
  # "abc" literal, then a 6-byte back-reference 3 bytes back: "abcabcabc".
  stream = bytes([2]) + b"abc" + bytes([(6 - 2) << 5, 2])
  assert pcd.lzf_decompress(stream, 9) == b"abcabcabc"
  # Long form: length 7 + 3 + 2 = 12 copies of "a".
  stream = bytes([0]) + b"a" + bytes([7 << 5, 3, 0])
  assert pcd.lzf_decompress(stream, 13) == b"a" * 13


@pytest.mark.parametrize("stream", [bytes([5]) + b"ab",
                                    bytes([0]) + b"a" + bytes([1 << 5, 9])])
def test_lzf_rejects_corrupt_streams(stream):
  with pytest.raises(ValueError, match="LZF"):
    pcd.lzf_decompress(stream, 4)


def test_xyz_with_commas_comments_and_extra_columns(tmp_path):
  (tmp_path / "p.xyz").write_text("# x y z intensity\n1,2,3,9\n\n4,5,6,9\n")
  np.testing.assert_array_equal(clouds.read_cloud(tmp_path / "p.xyz"),
                                [[1, 2, 3], [4, 5, 6]])


def test_npz_picks_points_key_and_organised_clouds(tmp_path, points):
  np.savez(tmp_path / "a.npz", points=points.reshape(1, 257, 3),
           colors=np.zeros((257, 3)))
  np.testing.assert_array_equal(clouds.read_cloud(tmp_path / "a.npz"),
                                points)


@pytest.mark.parametrize("name,content,problem", [
  ("a.ply", b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\n"
   b"property float y\nproperty float z\nend_header\n1 2 3\n",
   "truncated PLY"),
  ("a.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n"
   b"property float x\nproperty float y\nproperty float z\nend_header\n"
   + b"\0" * 20, "truncated PLY"),
  ("a.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
   b"end_header\n1\n", "lacks x, y, z"),
  ("a.ply", b"solid cube\nfacet normal 0 0 1\n", "not a PLY file"),
  ("a.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
   b"property float y\nproperty float z\nend_header\n1 2 banana\n",
   "corrupt numeric data"),
  ("a.ply", b"ply\n" + bytes(range(256)) * 4, "corrupt header"),
  ("a.pcd", b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 5\n"
   b"DATA binary\n" + b"\0" * 12, "truncated PCD"),
  ("a.pcd", b"VERSION .7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 1\n"
   b"DATA ascii\n1 2\n", "lacks x, y, z"),
  ("a.pcd", b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\n"
   b"DATA binary_compressed\n" + struct.pack("<II", 4, 12) + b"\0\0\0\0",
   "corrupt PCD"),
  ("a.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA lz4\n",
   "unknown PCD DATA"),
  ("a.xyz", b"1 2\n3 4\n", "at least 3 columns"),
  ("a.npy", b"\x93NUMPY garbage", "corrupt or unsupported array"),
  ("a.npz", b"PK\x03\x04 not really a zip", "corrupt or unsupported array"),
])
def test_corrupt_files_name_the_file_and_problem(tmp_path, name, content,
                                                 problem):
  path = tmp_path / name
  path.write_bytes(content)
  with pytest.raises(InputError, match=problem) as err:
    clouds.read_cloud(path)
  assert str(err.value).startswith(str(path))
  assert "\n" not in str(err.value)


def test_object_arrays_are_never_unpickled(tmp_path):
  np.save(tmp_path / "o.npy", np.array([{"a": 1}], dtype=object),
          allow_pickle=True)
  with pytest.raises(InputError, match="never unpickled"):
    clouds.read_cloud(tmp_path / "o.npy")


def test_wrong_array_shape_and_ambiguous_npz(tmp_path):
  np.save(tmp_path / "w.npy", np.zeros((5, 4)))
  with pytest.raises(InputError, match=r"expected an \(n, 3\)"):
    clouds.read_cloud(tmp_path / "w.npy")
  np.savez(tmp_path / "two.npz", a=np.zeros((5, 3)), b=np.zeros((5, 3)))
  with pytest.raises(InputError, match="NPZ holds"):
    clouds.read_cloud(tmp_path / "two.npz")


def test_missing_and_unknown(tmp_path):
  with pytest.raises(InputError, match="no such file"):
    clouds.read_cloud(tmp_path / "none.ply")
  with pytest.raises(InputError, match="unknown point-cloud format"):
    clouds.read_cloud(tmp_path / "cloud.las")
