"""Connected components in numpy give scipy's labels."""

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.csgraph

from jaxsc.geometry import graphs


def _scipy_labels(n, pairs):
  graph = scipy.sparse.coo_matrix(
    (np.ones(len(pairs), bool), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
  return scipy.sparse.csgraph.connected_components(graph, directed=False)[1]


@pytest.mark.parametrize("seed", range(6))
def test_labels_equal_scipy_on_random_graphs(seed):
  rng = np.random.default_rng(seed)
  n = int(rng.integers(1, 3000))
  # Sparse enough to leave many components, isolated nodes, self-loops
  # and repeated edges among them.
  pairs = rng.integers(0, n, (int(rng.integers(0, 2 * n)), 2))
  labels = graphs.connected_components(n, pairs)
  np.testing.assert_array_equal(labels, _scipy_labels(n, pairs))


def test_a_long_path_listed_backwards_is_one_component():
  n = 5000
  order = np.random.default_rng(0).permutation(n)
  pairs = np.stack([order[1:], order[:-1]], axis=1)[::-1]
  np.testing.assert_array_equal(graphs.connected_components(n, pairs),
                                np.zeros(n))


def test_no_edges_gives_one_label_per_node():
  np.testing.assert_array_equal(
    graphs.connected_components(4, np.zeros((0, 2), int)), np.arange(4))
