"""Tests of the host-side chunker: results, padding, one compilation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import absltest, parameterized

from jaxsc.meshing import chunks


def _traced(counter):
  """A jitted field that counts its traces (one trace = one compilation)."""
  def field(points):
    counter.append(points.shape)
    radius = jnp.linalg.norm(points, axis=-1)
    return {"logits": 5.0 * (0.5 - radius), "points": points}

  return jax.jit(field)


def _reference(points):
  return 5.0 * (0.5 - np.linalg.norm(points, axis=-1))


class QueryInChunksTest(parameterized.TestCase):

  @parameterized.parameters((1,), (7,), (64,), (100,), (129,))
  def test_matches_direct_evaluation(self, num_points):
    points = np.random.default_rng(0).uniform(-1, 1, (num_points, 3))
    out = chunks.query_in_chunks(_traced([]), points, chunk_size=16)
    np.testing.assert_allclose(out["logits"], _reference(points), rtol=1e-5,
                               atol=1e-6)
    np.testing.assert_array_equal(out["points"], points.astype(np.float32))

  def test_batched_points_keep_the_batch_axis(self):
    points = np.random.default_rng(1).uniform(-1, 1, (3, 50, 3))
    out = chunks.query_in_chunks(_traced([]), points, chunk_size=16)
    self.assertEqual(out["logits"].shape, (3, 50))
    np.testing.assert_allclose(out["logits"], _reference(points), rtol=1e-5,
                               atol=1e-6)

  def test_compiles_once_for_every_chunk_and_call(self):
    traces = []
    fn = _traced(traces)
    rng = np.random.default_rng(2)
    for num_points in (5, 33, 64, 200):
      chunks.query_in_chunks(fn, rng.uniform(-1, 1, (num_points, 3)), 32)
    self.assertEqual(traces, [(32, 3)])
    self.assertEqual(fn._cache_size(), 1)

  def test_padding_repeats_the_last_point(self):
    seen = []

    def fn(points):
      seen.append(np.asarray(points))
      return points[:, 0]

    points = np.arange(15, dtype=np.float32).reshape(5, 3)
    chunks.query_in_chunks(fn, points, chunk_size=4)
    np.testing.assert_array_equal(seen[1], points[[4, 4, 4, 4]])

  def test_rejects_bad_input(self):
    fn = _traced([])
    with pytest.raises(ValueError, match="points"):
      chunks.query_in_chunks(fn, np.zeros((4, 2)), 8)
    with pytest.raises(ValueError, match="points"):
      chunks.query_in_chunks(fn, np.zeros((0, 3)), 8)
    with pytest.raises(ValueError, match="chunk_size"):
      chunks.query_in_chunks(fn, np.zeros((4, 3)), 0)
    with pytest.raises(ValueError, match="per-point"):
      chunks.query_in_chunks(lambda p: jnp.sum(p), np.zeros((4, 3)), 8)


if __name__ == "__main__":
  absltest.main()
