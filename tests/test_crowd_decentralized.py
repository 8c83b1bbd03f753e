"""``crowd`` in decentralized mode (issue 26, deliverable 3): each vehicle's program uses
only the neighbours it senses within ``sensing_range``; every vehicle's program of a step
is solved in one vectorised call (:func:`trajopt.safety.local.project`), which equals
each program solved alone by an independent solver (Clarabel); the sliding program (a
pinned vehicle's step of most progress) is the linear program it stands for, within its
derived bound; and a dense swap that froze before reaches."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_crowd_safety_radius import ROUND_OFF, dense_swap, worst_entry

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.families.positions.generate import team_document
from trajopt.io.loader import parse_data
from trajopt.safety.local import project
from trajopt.safety.positions import SLIDE_FAR

clarabel = pytest.importorskip("clarabel")
sp = pytest.importorskip("scipy.sparse")

R_STAR, E = 0.09, 0.03  #: the crowd cases' radius and kept margin, metres
MAX_STEP = R_STAR / 2  #: their step bound, metres per step
#: the layer's reach with these radii: 2 (r* + E) + 2 max_step, metres
REACH = 2 * (R_STAR + E) + 2 * MAX_STEP
#: a sensing range a little over it (the layer adds its clearance buffer), metres
SENSE = REACH + 0.01
#: Clarabel's tolerances here (gap and feasibility)
CLARABEL_TOL = 1e-10
#: what its answers are compared to within, relative to the ball's radius: an
#: interior-point answer on an active ball is accurate to about sqrt(CLARABEL_TOL)
SOLVER_TOL = 10 * CLARABEL_TOL ** 0.5


def _clarabel(p: np.ndarray, A: np.ndarray, b: np.ndarray, s: float, linear: bool
              ) -> np.ndarray | None:
    """One program solved alone by Clarabel: minimise |u - p|^2 (``linear``: maximise
    p . u) subject to A u >= b and |u| <= s; None when infeasible."""
    d = len(p)
    m = len(b)
    P = sp.csc_matrix((d, d)) if linear else sp.csc_matrix(2 * np.eye(d))
    q = -p if linear else -2 * p
    # A u + slack = b form: -A u + s1 = -b, s1 >= 0; (s, u) in the second-order cone
    Ac = sp.csc_matrix(np.vstack([-A, np.zeros((1, d)), -np.eye(d)]))
    bc = np.concatenate([-b, [s], np.zeros(d)])
    cones = [clarabel.NonnegativeConeT(m), clarabel.SecondOrderConeT(d + 1)]
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = CLARABEL_TOL
    sol = clarabel.DefaultSolver(P, q, Ac, bc, cones, st).solve()
    if "Infeasible" in str(sol.status):
        return None
    return np.array(sol.x)


def _random_programs(rng: np.random.Generator, B: int, dim: int):
    """B programs of the layer's shape: desired steps, unit normals, bounds <= 0 (the
    share rows hold at u = 0) or a few > 0 (the buffered rows, possibly infeasible)."""
    s = rng.uniform(0.5, 1.5, B)
    p = rng.normal(size=(B, dim)) * s[:, None]
    m = int(rng.integers(1, 6 if dim == 2 else 7))
    A = rng.normal(size=(B, m, dim))
    A /= np.linalg.norm(A, axis=-1, keepdims=True)
    b = -rng.uniform(0, 0.6, (B, m)) * s[:, None]
    pos = rng.random((B, m)) < 0.1
    b[pos] = rng.uniform(0, 0.3, pos.sum()) * np.broadcast_to(s[:, None], (B, m))[pos]
    valid = rng.random((B, m)) < 0.8
    return p, A, b, valid, s


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", range(4))
def test_batched_programs_equal_each_vehicles_own_program(dim: int, seed: int) -> None:
    """One call for the whole batch gives, for every program, what Clarabel gives for that
    program alone (and reports exactly the infeasible ones)."""
    rng = np.random.default_rng(seed)
    p, A, b, valid, s = _random_programs(rng, 60, dim)
    u, ok = project(p, A, b, valid, s)
    for k in range(len(p)):
        ref = _clarabel(p[k], A[k][valid[k]], b[k][valid[k]], s[k], linear=False)
        if ref is None:
            assert not ok[k]
            continue
        assert ok[k]
        assert np.linalg.norm(u[k] - ref) <= SOLVER_TOL * s[k]
        # exactly feasible, and no farther from p than Clarabel's answer (the projection)
        assert (A[k][valid[k]] @ u[k] >= b[k][valid[k]] - 1e-12 * s[k]).all()
        assert np.linalg.norm(u[k]) <= s[k] * (1 + 1e-12)
        assert np.sum((u[k] - p[k]) ** 2) <= np.sum((ref - p[k]) ** 2) + CLARABEL_TOL * s[k] ** 2


@pytest.mark.parametrize("dim", [2, 3])
def test_sliding_program_is_the_step_of_most_progress(dim: int) -> None:
    """The projection of the far point SLIDE_FAR p, with the ball |u| <= |p|, is within
    |p|^2 / (2 SLIDE_FAR) of the best progress p . u (Clarabel's linear program):
    |u_F|^2 - 2 K p.u_F <= |u_L|^2 - 2 K p.u_L gives p.u_L - p.u_F <= |p|^2 / (2 K)."""
    rng = np.random.default_rng(7)
    p, A, b, valid, _ = _random_programs(rng, 60, dim)
    b = np.minimum(b, 0.0)  # the layer's exact rows: u = 0 is feasible
    lp = np.linalg.norm(p, axis=1)
    u, ok = project(SLIDE_FAR * p, A, b, valid, lp)
    assert ok.all()
    for k in range(len(p)):
        ref = _clarabel(p[k], A[k][valid[k]], b[k][valid[k]], lp[k], linear=True)
        assert ref is not None
        gap = p[k] @ ref - p[k] @ u[k]
        assert gap <= lp[k] ** 2 / (2 * SLIDE_FAR) + SOLVER_TOL * lp[k] ** 2
        assert (A[k][valid[k]] @ u[k] >= b[k][valid[k]] - 1e-9).all()
        assert np.linalg.norm(u[k]) <= lp[k] * (1 + 1e-9)


def _team(starts: np.ndarray, goals: np.ndarray, max_steps: int) -> trajopt.Problem:
    d = team_document(starts, goals, radius=R_STAR, safety=E, dt=0.045,
                      max_steps=max_steps, bias=0.1 / len(starts), max_step=MAX_STEP)
    return parse_data({"family": "positions", **d}, Path("team.toml"))


@pytest.mark.parametrize("seed", range(3))
def test_a_vehicles_step_uses_only_what_it_senses(seed: int) -> None:
    """Decentralized with ``sensing_range`` = the layer's reach: every vehicle's first
    step with the whole team is its first step with only the vehicles within that range
    of it (the others removed from the problem)."""
    p = dense_swap(30, 2, seed=seed)
    starts, goals = p.starts, p.goals
    rng = SENSE
    r = trajopt.solve(_team(starts, goals, 1), "crowd", mode="decentralized",
                      sensing_range=rng)
    step = r.x[1] - r.x[0]
    for i in range(len(starts)):
        near = np.flatnonzero(np.linalg.norm(starts - starts[i], axis=1) <= rng)
        sub = trajopt.solve(_team(starts[near], goals[near], 1), "crowd",
                            mode="decentralized", sensing_range=rng)
        k = int(np.flatnonzero(near == i)[0])
        np.testing.assert_allclose(sub.x[1, k] - sub.x[0, k], step[i], atol=1e-12)


def test_a_vehicle_beyond_sensing_range_is_not_seen() -> None:
    """Head-on, 0.5 m apart (beyond the layer's reach, within the right-hand rule's
    look-ahead of 0.6 m): with the default range each turns right on its first step;
    sensing only the layer's reach, neither sees the other and both go straight."""
    starts = np.array([[0.0, 0.0], [0.5, 0.0]])
    goals = starts[::-1].copy()
    p = _team(starts, goals, 1)
    seen = trajopt.solve(p, "crowd", mode="decentralized")
    blind = trajopt.solve(p, "crowd", mode="decentralized", sensing_range=SENSE)
    assert abs(seen.x[1, 0, 1]) > 1e-3  # turned off the line
    np.testing.assert_allclose(blind.x[1, 0], [MAX_STEP, 0.0], atol=1e-12)


def test_a_sensing_range_shorter_than_the_layers_reach_is_rejected() -> None:
    p = dense_swap(6, 2, seed=1)
    with pytest.raises(ProblemError) as e:
        trajopt.solve(p, "crowd", mode="decentralized", sensing_range=0.5 * REACH)
    assert "method.crowd.sensing_range" in str(e.value)
    assert f"{REACH:.4g}" in str(e.value)
    # `trajopt check` rejects exactly what `solve` would, before any work
    with pytest.raises(ProblemError) as e:
        trajopt.api.check(p, ["crowd"], options={"crowd": {"mode": "decentralized",
                                                           "sensing_range": 0.5 * REACH}})
    assert e.value.field == "method.crowd.sensing_range"


@pytest.mark.parametrize("dim,seed", [(2, 4), (2, 15)])
def test_a_decentralized_swap_that_froze_reaches(dim: int, seed: int) -> None:
    """Dense swaps of 40 (tuning seeds) that froze in decentralized mode ("no vehicle
    moved for 400 steps": vehicles whose goal direction lay in the cone of their contact
    normals got the nearest step 0) reach, without an entry into r* + E; without sliding
    and backing away (and with the breaker's old 20 steps) they still freeze (so this case
    tests them)."""
    p = dense_swap(40, dim, seed=seed)
    r = trajopt.solve(p, "crowd", mode="decentralized")
    assert r.summary["status"] == "reached", r.summary["message"]
    assert worst_entry(r.x, p.kept_radii) <= ROUND_OFF
    r0 = trajopt.solve(p, "crowd", mode="decentralized", slide=0.0, back_away=False,
                       stuck_steps_decentralized=20)
    assert r0.summary["status"] == "stalled"
    assert worst_entry(r0.x, p.kept_radii) <= ROUND_OFF


def test_backing_away_undoes_a_core_that_sliding_leaves() -> None:
    """The dense 2D swap of 40 (tuning seed 10) that slides but still ends with a core of
    travellers in contact, each with only outward steps within its halves, reaches once
    a long-stuck vehicle backs away from its neighbours; without it, it does not."""
    p = dense_swap(40, 2, seed=10)
    r = trajopt.solve(p, "crowd", mode="decentralized")
    assert r.summary["status"] == "reached", r.summary["message"]
    assert r.stats["backed_away"] > 0
    assert worst_entry(r.x, p.kept_radii) <= ROUND_OFF
    r0 = trajopt.solve(p, "crowd", mode="decentralized", back_away=False)
    assert r0.summary["status"] == "stalled"
    assert worst_entry(r0.x, p.kept_radii) <= ROUND_OFF
