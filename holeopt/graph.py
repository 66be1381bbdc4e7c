"""Connected components of an undirected graph given as an edge list, in numpy.

scipy.sparse.csgraph does the same, but importing scipy.sparse costs ~0.2 s of every command's
start-up, more than the labelling itself takes on a 200k-facet mesh.
"""

from __future__ import annotations

import numpy as np


def connected_components(n_nodes: int, a: np.ndarray, b: np.ndarray) -> tuple[int, np.ndarray]:
    """(count, labels): the components of the graph on nodes 0..n_nodes-1 with edges (a[k], b[k]).

    Labels are 0..count-1, numbered in the order of each component's smallest node (as scipy's
    connected_components numbers them); an isolated node is a component of its own.

    Args:
        n_nodes: number of nodes.
        a, b: (E,) integer node ids of the edge ends.

    Returns:
        count, and (n_nodes,) int64 labels.
    """
    parent = np.arange(n_nodes, dtype=np.int64)
    a = np.asarray(a, dtype=np.int64).reshape(-1)
    b = np.asarray(b, dtype=np.int64).reshape(-1)
    while len(a):
        # hook: every root joined to a smaller root points at the smallest one (parent[x] <= x throughout)
        ra, rb = parent[a], parent[b]
        differ = ra != rb
        if not differ.any():
            break
        ra, rb = ra[differ], rb[differ]
        a, b = a[differ], b[differ]  # edges inside one tree stay inside it
        np.minimum.at(parent, np.maximum(ra, rb), np.minimum(ra, rb))
        # shortcut: pointer jumping until every node points at its root
        while True:
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand
    roots, labels = np.unique(parent, return_inverse=True)
    return len(roots), labels.astype(np.int64).reshape(-1)
