"""Tests of masked scatter mean/max into cells against numpy loops."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsc.geometry import scatter


def make_inputs(seed=0, b=2, n=40, c=3, cells=7):
  rng = np.random.default_rng(seed)
  values = rng.standard_normal((b, n, c)).astype(np.float32)
  index = rng.integers(0, cells, (b, n)).astype(np.int32)
  mask = rng.uniform(size=(b, n)) < 0.7
  # Padded points hold huge values that would dominate any reduction.
  values[~mask] = 1e6
  return values, index, mask, cells


def reference(values, index, mask, cells, reduce):
  b, _, c = values.shape
  out = np.zeros((b, cells, c), np.float32)
  for i in range(b):
    for cell in range(cells):
      rows = values[i][(index[i] == cell) & mask[i]]
      if len(rows):
        out[i, cell] = reduce(rows, axis=0)
  return out


@pytest.mark.parametrize("name,reduce", [("mean", np.mean),
                                         ("max", np.max)])
def test_scatter_matches_reference(name, reduce):
  values, index, mask, cells = make_inputs()
  fn = scatter.scatter_mean if name == "mean" else scatter.scatter_max
  got = fn(jnp.asarray(values), jnp.asarray(index), jnp.asarray(mask),
           cells)
  np.testing.assert_allclose(got, reference(values, index, mask, cells,
                                            reduce), rtol=1e-5, atol=1e-6)


def test_empty_cells_are_zero_and_counts_exact():
  values, index, mask, cells = make_inputs(seed=1, cells=50)
  got = scatter.scatter_max(jnp.asarray(values), jnp.asarray(index),
                            jnp.asarray(mask), cells)
  counts = scatter.count_points(jnp.asarray(index), jnp.asarray(mask), cells)
  for i in range(values.shape[0]):
    expected = np.bincount(index[i][mask[i]], minlength=cells)
    np.testing.assert_array_equal(counts[i], expected)
    np.testing.assert_array_equal(got[i][expected == 0], 0.0)


def test_gather_cells_returns_each_points_cell():
  values, index, mask, cells = make_inputs(seed=2)
  cell_values = np.random.default_rng(3).standard_normal(
    (values.shape[0], cells, 5)).astype(np.float32)
  got = scatter.gather_cells(jnp.asarray(cell_values), jnp.asarray(index))
  for i in range(values.shape[0]):
    np.testing.assert_array_equal(got[i], cell_values[i][index[i]])


def test_shape_errors_name_the_argument():
  with pytest.raises(ValueError, match="values"):
    scatter.scatter_mean(jnp.zeros((1, 4)), jnp.zeros((1, 4), jnp.int32),
                         jnp.ones((1, 4), bool), 3)
  with pytest.raises(ValueError, match="mask"):
    scatter.scatter_max(jnp.zeros((1, 4, 2)), jnp.zeros((1, 4), jnp.int32),
                        jnp.ones((1, 3), bool), 3)
