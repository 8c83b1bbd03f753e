"""The sphere judge's pair bounds (trajopt/metrics/sphere.py, issue 28): on a large team
only the pairs that can come near are bounded on the arcs (k-d trees on the chords), and
the (interval, pair) table is never formed. That path must give the judge the same
verdict as bounding every pair on every arc: the same smallest angle, the same smallest
margin over β^ij, the same violations; per interval it may only be more cautious."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from trajopt.metrics import sphere as ms

#: :data:`ms.DENSE_LIMIT` values that force each path: every pair, or the near ones only.
ALL_PAIRS, NEAR_PAIRS = 10**12, 0


def _bounds(x: np.ndarray, sep: np.ndarray, limit: int) -> ms.PairBounds:
    """:func:`ms.pair_bounds` with the dense limit set to ``limit`` for the call."""
    saved, ms.DENSE_LIMIT = ms.DENSE_LIMIT, limit
    try:
        return ms.pair_bounds(x, sep)
    finally:
        ms.DENSE_LIMIT = saved


def _team(seed: int, n: int, K: int, spread: float, step: float, share: float
          ) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (K, n, 3) of n vehicles on a cap of about ``spread`` rad, moving by
    random steps of about ``step`` rad; separations β^ij in [0.01, 0.08] rad on a
    ``share`` of the pairs (symmetric, non-uniform), 0 on the others."""
    rng = np.random.default_rng(seed)
    x0 = np.column_stack([rng.normal(scale=spread, size=(n, 2)), np.ones(n)])
    x = x0[None] + np.cumsum(rng.normal(scale=step, size=(K, n, 3)), axis=0)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    sep = rng.uniform(0.01, 0.08, size=(n, n)) * (rng.random((n, n)) < share)
    sep = np.triu(sep, 1)
    return x, sep + sep.T


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 30), K=st.integers(2, 8),
       spread=st.sampled_from([0.05, 0.2, 0.6]), step=st.sampled_from([0.002, 0.02, 0.08]),
       share=st.sampled_from([0.0, 0.3, 1.0]))
def test_near_pairs_give_the_judge_the_all_pairs_verdict(
        seed: int, n: int, K: int, spread: float, step: float, share: float) -> None:
    x, sep = _team(seed, n, K, spread, step, share)
    dense, near = (_bounds(x, sep, limit) for limit in (ALL_PAIRS, NEAR_PAIRS))
    assert near.min_angle.shape == dense.min_angle.shape == (K - 1,)
    assert near.min_angle.min() == dense.min_angle.min()
    assert near.min_margin.min() == dense.min_margin.min()
    assert near.violations.sum() == dense.violations.sum()
    # per interval: lower bounds, never above the all-pairs figure
    assert np.all(near.min_angle <= dense.min_angle)
    assert np.all(near.min_margin <= dense.min_margin)


def test_violations_are_counted_per_constrained_pair_and_interval() -> None:
    """Two vehicles that pass through each other's separation: every interval where they
    are closer than β on the arc counts once, an unconstrained pair never counts, and the
    smallest angle is the crossing's (0 at the meeting point)."""
    t = np.linspace(-0.1, 0.1, 5)  # rad along the equator
    a = np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], -1)
    b = np.stack([np.cos(-t), np.sin(-t), np.zeros_like(t)], -1)
    far = np.tile([0.0, 0.0, 1.0], (5, 1))  # the pole: far from both, unconstrained
    x = np.stack([a, b, far], 1)
    sep = np.zeros((3, 3))
    sep[0, 1] = sep[1, 0] = 0.06
    for limit in (ALL_PAIRS, NEAR_PAIRS):
        pb = _bounds(x, sep, limit)
        # pair angle 2|t|: 0.2, 0.1, 0, 0.1, 0.2 at the samples: the two middle
        # intervals pass through 0 (margin -0.06), the outer ones reach 0.1 (margin 0.04)
        assert pb.min_angle.min() == pytest.approx(0.0, abs=1e-7)
        assert pb.min_margin.min() == pytest.approx(-0.06, abs=1e-7)
        assert pb.violations.tolist() == [0, 1, 1, 0]
