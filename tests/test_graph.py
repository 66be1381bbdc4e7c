"""holeopt.graph.connected_components against scipy's, the reference it replaces."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as scipy_components

from holeopt.graph import connected_components


def _reference(n, a, b):
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    return scipy_components(graph, directed=False)


@given(st.integers(1, 60).flatmap(lambda n: st.tuples(
    st.just(n), st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=120))))
def test_components_equal_scipy_including_label_order(case):
    n, edges = case
    a = np.array([e[0] for e in edges], dtype=np.int64)
    b = np.array([e[1] for e in edges], dtype=np.int64)
    count, labels = connected_components(n, a, b)
    ref_count, ref_labels = _reference(n, a, b)
    assert count == ref_count
    np.testing.assert_array_equal(labels, ref_labels)


def test_long_chain_numbered_backwards_is_one_component():
    # a path whose nodes are numbered against the edge order: the worst case for naive label propagation
    n = 20000
    order = np.random.default_rng(7).permutation(n)
    count, labels = connected_components(n, order[:-1], order[1:])
    assert count == 1 and not labels.any()


def test_isolated_nodes_and_self_loops():
    count, labels = connected_components(5, np.array([3, 1]), np.array([3, 4]))
    assert count == 4
    assert labels.tolist() == [0, 1, 2, 3, 1]
