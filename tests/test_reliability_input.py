"""Issue 11, deliverable 1: every input ends in exit 0, 1 or 2, and the sizes that
``check`` accepts are bounded before anything is allocated.

The targeted cases of the issue (each a known escape once) are here one by one; the
random mutations are in tests/test_fuzz_inputs.py.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from trajopt import graph as g


def _roots_by_search(A: np.ndarray) -> list[int]:
    """Oracle: agents whose state reaches every agent, by a breadth-first search per agent
    along the information flow (edge (i, j) carries j's state to i)."""
    n = A.shape[0]
    roots = []
    for r in range(n):
        seen, todo = {r}, [r]
        while todo:
            j = todo.pop()
            for i in np.flatnonzero(A[:, j]):
                if int(i) not in seen:
                    seen.add(int(i))
                    todo.append(int(i))
        if len(seen) == n:
            roots.append(r)
    return roots


@st.composite
def _digraphs(draw: st.DrawFn) -> np.ndarray:
    n = draw(st.integers(1, 9))
    density = draw(st.sampled_from([0.1, 0.25, 0.5]))
    seed = draw(st.integers(0, 2**31))
    A = (np.random.default_rng(seed).random((n, n)) < density).astype(float)
    np.fill_diagonal(A, 0)
    return A


@settings(max_examples=150, deadline=None)
@given(_digraphs())
def test_spanning_tree_roots_match_a_search_per_agent(A):
    assert g.spanning_tree_roots(A) == _roots_by_search(A)


def test_spanning_tree_roots_scale_linearly_in_the_edges():
    """No n x n work: a 200 000-agent chain (a dense matrix would need 320 GB) is answered
    from its sparse form, and a 2000-agent complete graph from its dense one."""
    import scipy.sparse as sp

    n = 200_000
    chain = sp.csr_matrix((np.ones(n - 1), (np.arange(1, n), np.arange(n - 1))), shape=(n, n))
    assert g.spanning_tree_roots(chain) == [0]  # i hears i - 1: agent 0 reaches everyone
    assert g.spanning_tree_roots(chain + chain.T) == list(range(n))  # both ways: all roots
    assert g.spanning_tree_roots(chain.T.tocsr()) == [n - 1]  # reversed: the last agent
    assert len(g.spanning_tree_roots(g.topology("complete", 2000))) == 2000
    assert g.spanning_tree_roots(g.topology("leader_follower", 2000)) == [0]
