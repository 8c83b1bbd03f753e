"""Graph tools (thesis chapter 2) against the thesis's printed matrices and invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trajopt.maths import graph as g

# Figure 2.3 (a): the digraph whose matrices the thesis prints in section 2.1.2
FIG23_A = np.array([
    [0, 1, 0, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 0],
    [0, 1, 0, 0, 1, 1, 0, 0],
    [0, 1, 1, 0, 1, 0, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 1, 0, 0, 0, 1, 0],
    [0, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, 0, 1, 0, 0],
], dtype=float)


def test_thesis_figure_2_3_matrices():
    D = g.out_degree(FIG23_A)
    assert np.array_equal(np.diag(D), [1, 0, 3, 3, 0, 2, 0, 1])
    L = g.laplacian(FIG23_A)
    assert L[2].tolist() == [0, -1, 3, 0, -1, -1, 0, 0]
    assert L[7].tolist() == [0, 0, 0, 0, 0, -1, 0, 1]
    Abar = g.normalized_adjacency(FIG23_A)
    assert np.allclose(Abar[3], [0, 1 / 3, 1 / 3, 0, 1 / 3, 0, 0, 0])
    assert np.allclose(Abar[1], 0)  # d_ii^-1 = 0 for out-degree 0
    Lbar = g.normalized_laplacian(FIG23_A)
    assert np.allclose(Lbar[5], [0, 0, -1 / 2, 0, 0, 1, -1 / 2, 0])


def test_incidence_matches_laplacian_of_symmetric_graph():
    A = g.topology("complete", 5)
    B = g.incidence(A)
    # each undirected edge appears twice (both directions): B B^T = 2 L
    assert np.allclose(B @ B.T, 2 * g.laplacian(A))
    assert np.allclose(B.sum(axis=0), 0)


@pytest.mark.parametrize("name", ["leader_follower", "complete", "cycle_with_leader", "cycle"])
@pytest.mark.parametrize("n", [2, 3, 7])
def test_named_topologies_have_spanning_trees(name, n):
    A = g.topology(name, n)
    assert g.has_spanning_tree(A)
    assert g.algebraic_connectivity(A) > 0
    L = g.laplacian(A)
    assert np.allclose(L.sum(axis=1), 0)


def test_leaders_are_the_roots():
    assert g.spanning_tree_roots(g.topology("leader_follower", 5)) == [0]
    assert g.spanning_tree_roots(g.topology("cycle_with_leader", 5)) == [0]
    assert g.spanning_tree_roots(g.topology("cycle", 4)) == [0, 1, 2, 3]


def test_connectivity_kinds():
    chain = g.topology("leader_follower", 4)
    assert g.is_weakly_connected(chain) and not g.is_strongly_connected(chain)
    assert g.is_strongly_connected(g.topology("cycle", 4))
    two_parts = g.adjacency_from_edges(4, [(0, 1), (2, 3)], directed=False)
    assert not g.is_weakly_connected(two_parts) and not g.has_spanning_tree(two_parts)
    # two followers of two different leaders: weakly connected, no spanning tree
    split = g.adjacency_from_edges(3, [(1, 0), (1, 2)])
    assert g.is_weakly_connected(split) and not g.has_spanning_tree(split)


def test_lambda2_of_complete_graph_is_n():
    assert g.algebraic_connectivity(g.topology("complete", 6)) == pytest.approx(6)


def test_perron_matrix_is_stochastic():
    A = g.topology("cycle_with_leader", 6)
    P = g.perron(A, g.max_perron_step(A))
    assert (P >= -1e-15).all()
    assert np.allclose(P.sum(axis=1), 1)


def test_bad_edges_raise():
    with pytest.raises(ValueError):
        g.adjacency_from_edges(3, [(0, 3)])
    with pytest.raises(ValueError):
        g.adjacency_from_edges(3, [(1, 1)])
    with pytest.raises(ValueError):
        g.topology("star", 3)


@st.composite
def digraphs(draw):
    n = draw(st.integers(2, 8))
    bits = draw(st.lists(st.booleans(), min_size=n * n, max_size=n * n))
    A = np.array(bits, float).reshape(n, n)
    np.fill_diagonal(A, 0)
    return A


@settings(max_examples=60, deadline=None)
@given(digraphs())
def test_consensus_weights_are_a_left_null_vector(A):
    L = g.laplacian(A)
    if not g.has_spanning_tree(A):
        with pytest.raises(ValueError):
            g.consensus_weights(A)
        return
    w = g.consensus_weights(A)
    assert np.allclose(w @ L, 0, atol=1e-9)
    assert w.sum() == pytest.approx(1)
    assert (w >= -1e-12).all()
    # only roots carry weight
    roots = set(g.spanning_tree_roots(A))
    assert all(i in roots for i in np.nonzero(w > 1e-9)[0])


@settings(max_examples=60, deadline=None)
@given(digraphs())
def test_spanning_tree_iff_simple_zero_eigenvalue(A):
    ev = np.sort(np.linalg.eigvals(g.laplacian(A)).real)
    assert g.has_spanning_tree(A) == (ev[1] > 1e-9)
