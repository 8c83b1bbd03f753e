"""Consensus protocols (3.2.2, 3.2.3, 3.4.1, 3.4.2, 3.4.12, 3.4.13): they reach their
closed-form equilibria on connected graphs, digraphs included, with saturated steps."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trajopt.maths import consensus as cs
from trajopt.maths import graph as g

STEP = 0.2  # per-step bound (m)
DT = 0.05


def _rooted_digraph(draw, n):
    """A random digraph with a spanning tree: a random tree plus random extra edges."""
    A = np.zeros((n, n))
    order = draw(st.permutations(range(n)))
    for k in range(1, n):  # each node uses some earlier node of the order
        parent = order[draw(st.integers(0, k - 1))]
        A[order[k], parent] = 1
    extra = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=n))
    for i, j in extra:
        if i != j:
            A[i, j] = 1
    return A


@st.composite
def teams(draw):
    n = draw(st.integers(2, 7))
    d = draw(st.sampled_from([2, 3]))
    A = _rooted_digraph(draw, n)
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    return A, rng.uniform(-3, 3, (n, d)), rng.uniform(-1, 1, (n, d))


def _run(vel, x0, target, steps=6000, team=False):
    xs, ok = cs.simulate(vel, x0, dt=DT, step_limits=STEP, max_steps=steps, target=target,
                         tol=1e-6, team_saturation=team)
    return xs, ok


def _bias(A):
    # stable discrete step: dt * 2 * b * d_max <= 1
    return 1.0 / (2 * DT * max(1.0, A.sum(axis=1).max()))


@settings(max_examples=25, deadline=None)
@given(teams())
def test_rendezvous_reaches_weighted_average_on_digraphs(team):
    A, x0, _ = team
    L, b = g.laplacian(A), _bias(A)
    target = cs.equilibrium("rendezvous", A, x0)
    xs, ok = _run(lambda x, k: cs.rendezvous(L, x, b), x0, target, team=True)
    assert ok, np.abs(xs[-1] - target).max()
    w = g.consensus_weights(A)
    # the consensus value is invariant under team saturation, step by step
    assert np.allclose(np.einsum("i,kid->kd", w, xs), w @ x0, atol=1e-9)
    assert (np.linalg.norm(np.diff(xs, axis=0), axis=-1) <= STEP + 1e-12).all()


@settings(max_examples=25, deadline=None)
@given(teams())
def test_formation_reaches_offsets_about_invariant_centre(team):
    A, x0, off = team
    L, b = g.laplacian(A), _bias(A)
    target = cs.equilibrium("formation", A, x0, off)
    xs, ok = _run(lambda x, k: cs.formation(L, x, off, b), x0, target, team=True)
    assert ok
    final = xs[-1]
    # relative positions equal the relative offsets
    assert np.allclose(final - final[0], off - off[0], atol=1e-5)


@settings(max_examples=25, deadline=None)
@given(teams())
def test_leader_follower_reaches_desired_positions(team):
    A, x0, goals = team
    L, b = g.laplacian(A), _bias(A)
    xs, ok = _run(lambda x, k: cs.leader_follower(L, x, goals, 0.5, b), x0, goals)
    assert ok
    assert np.allclose(xs[-1], goals, atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(teams())
def test_leaderless_reaches_goals_with_consistent_offsets(team):
    A, x0, goals = team
    L, b = g.laplacian(A), _bias(A)
    shift = np.array([0.3, -0.2, 0.1][: x0.shape[1]])
    off = goals - shift  # consistent: x_d - x_off equal for all agents
    xs, ok = _run(lambda x, k: cs.leaderless(L, x, off, goals, 0.5, b), x0, goals)
    assert ok and np.allclose(xs[-1], goals, atol=1e-6)


def test_leaderless_inconsistent_offsets_settle_elsewhere():
    """SPEC item 8: with inconsistent offsets the equilibrium is not x_d."""
    A = g.topology("complete", 3)
    L = g.laplacian(A)
    goals = np.array([[0.0, 0], [1, 0], [0, 1]])
    off = np.zeros((3, 2))
    eq = cs.equilibrium("leaderless", A, goals, off, goals, 0.5)
    assert np.abs(eq - goals).max() > 0.1
    xs, ok = _run(lambda x, k: cs.leaderless(L, x, off, goals, 0.5), goals + 1, eq)
    assert ok and np.allclose(xs[-1], eq, atol=1e-6)


@pytest.mark.parametrize("protocol", ["leader_follower", "leaderless"])
def test_log_scaled_protocols_converge(protocol):
    A = g.topology("leader_follower", 5)
    L = g.laplacian(A)
    lam2 = g.algebraic_connectivity(A)
    rng = np.random.default_rng(3)
    x0, goals = rng.uniform(-2, 2, (5, 2)), rng.uniform(-2, 2, (5, 2))
    if protocol == "leader_follower":
        def vel(x, k):
            return cs.leader_follower_log(L, x, goals, k, 0.1, 0.5, 0.5, 0.5, lam2)
    else:
        def vel(x, k):
            return cs.leaderless_log(L, x, goals, goals, k, 0.1, 0.5, 0.5, 0.5, lam2)
    xs, ok = cs.simulate(vel, x0, dt=0.1, step_limits=0.05, max_steps=20000, target=goals,
                         tol=1e-4)
    assert ok
    # the log gain is zero at k = 0: the first step does not move
    assert np.allclose(xs[1], xs[0])


def test_saturate_keeps_direction_and_bound():
    u = np.array([[3.0, 4.0], [0.1, 0.0], [0.0, 0.0]])
    s = cs.saturate(u, 1.0)
    assert np.allclose(s[0], [0.6, 0.8]) and np.allclose(s[1], [0.1, 0]) and (s[2] == 0).all()
    t = cs.saturate_team(u, 1.0)
    assert np.allclose(t, u / 5)


@pytest.mark.parametrize("topology", ["complete", "cycle", "leader_follower"])
def test_leaderless_equilibrium_with_offsets_at_the_goals_is_the_goals(topology):
    """x_off = x_d (the default offsets, every generated crowd): the equilibrium is x_d
    exactly, without the dense solve, and agrees with it (the oracle: the linear system
    solved by LAPACK)."""
    rng = np.random.default_rng(7)
    n = 9
    A = g.topology(topology, n)
    L = g.laplacian(A)
    goals = rng.normal(size=(n, 3))
    eq = cs.equilibrium("leaderless", A, rng.normal(size=(n, 3)), goals.copy(), goals, 0.3,
                        bias=0.5)
    np.testing.assert_array_equal(eq, goals)
    assert eq is not goals
    dense = np.linalg.solve(0.5 * L + 0.3 * np.eye(n), 0.5 * (L @ goals) + 0.3 * goals)
    np.testing.assert_allclose(eq, dense, atol=1e-12)
