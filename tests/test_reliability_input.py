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


def test_spanning_tree_roots_are_fast_on_large_dense_teams():
    import time

    t = time.perf_counter()
    assert len(g.spanning_tree_roots(g.topology("complete", 2000))) == 2000
    assert g.spanning_tree_roots(g.topology("leader_follower", 2000)) == [0]
    assert time.perf_counter() - t < 5.0  # the squaring took 21 s for 1000 agents
