"""`write_cloud(..., properties=)`: extra PLY vertex properties that
`read_cloud` reads past."""

import numpy as np
import pytest

from jaxsc.io import clouds


def test_ply_properties_round_trip(tmp_path):
  points = np.random.default_rng(0).normal(size=(7, 3))
  probability = np.linspace(0, 1, 7)
  path = tmp_path / "p.ply"
  clouds.write_cloud(path, points, properties={"probability": probability})
  np.testing.assert_allclose(clouds.read_cloud(path), points, rtol=1e-6)
  head, body = path.read_bytes().split(b"end_header\n")
  assert head.endswith(b"property float z\nproperty float probability\n")
  rows = np.frombuffer(body, [(n, "<f4") for n in ("x", "y", "z", "p")])
  np.testing.assert_allclose(rows["p"], probability, rtol=1e-6)
  clouds.write_cloud(tmp_path / "e.ply", np.zeros((0, 3)),
                     properties={"probability": np.zeros(0)})
  assert clouds.read_cloud(tmp_path / "e.ply").shape == (0, 3)


@pytest.mark.parametrize("name,values,suffix", [
  ("x", np.zeros(2), ".ply"), ("two words", np.zeros(2), ".ply"),
  ("p", np.zeros(3), ".ply"), ("p", np.zeros(2), ".pcd")])
def test_bad_properties_are_refused(tmp_path, name, values, suffix):
  with pytest.raises(ValueError, match="properties"):
    clouds.write_cloud(tmp_path / f"c{suffix}", np.zeros((2, 3)),
                       properties={name: values})
