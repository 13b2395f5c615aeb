"""Connected components of a graph, in numpy.

`scipy.sparse.csgraph.connected_components` gives the same labels, but
importing it takes 0.4 s, a tenth of a warm `jaxsc complete` process that
needs it only to drop a mesh's floaters.
"""

import numpy as np


def connected_components(num_nodes: int, pairs) -> np.ndarray:
  """Connected components of a graph given as node pairs.

  Union-find in whole-array steps: each root is hooked onto the smallest
  root it shares an edge with, then every node jumps to its root, until no
  edge joins two roots. Pointers only ever go to smaller nodes, so each
  component ends up under its smallest node, and the labels are numbered
  in that order, as scipy numbers them.

  Args:
    num_nodes: nodes `n`.
    pairs: `(e, 2)` int node pairs (edges, undirected).

  Returns:
    `(n,)` int64 labels in `[0, k)`, ascending with each component's
    smallest node.
  """
  parent = np.arange(num_nodes)
  pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
  a, b = pairs[:, 0], pairs[:, 1]
  while True:
    ra, rb = parent[a], parent[b]
    apart = ra != rb
    if not apart.any():
      break
    lo, hi = np.minimum(ra, rb)[apart], np.maximum(ra, rb)[apart]
    np.minimum.at(parent, hi, lo)
    # Flatten until every node points at its root again.
    while True:
      grand = parent[parent]
      if (grand == parent).all():
        break
      parent = grand
  _, labels = np.unique(parent, return_inverse=True)
  return labels.astype(np.int64).ravel()
