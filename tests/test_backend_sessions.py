"""Every solver call through the backend registry (issue 29, item 4): the registry's QP
session capability, and the three paths that used to skip the registry -- the crowd safety
layer, the sphere SCP (``nlp`` with ``solver = "scp"``) and the corridor's taut rounds --
seen by the registry: their answers are counted in the solve, faults injected into the
backend reach them, and (the taut rounds, which check no clock of their own) the time
limit stops them.

The session's primitives are checked against answers of fresh solves (an update of the
values answers what a new set-up of the new program answers), the routes by what the
registry sees (injected faults hit, calls counted) and by what the planner does with a
failed answer (the SCP keeps its feasible seed, the taut pass keeps its valid input).
That the layer's QP is vetted and falls back when every answer fails is
tests/test_solver_failures.py's ``test_failed_crowd_qps_take_the_decentralized_fallback``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp

import trajopt
from trajopt.backends import (
    SolveStatus,
    backends,
    get_backend,
    inject,
    open_session,
)
from trajopt.core import deadline
from trajopt.core.errors import SolverNotFound
from trajopt.families.sphere.airspace import cap_radius_for_density
from trajopt.frontends import corridor, sampling
from trajopt.io.loader import parse_data
from trajopt.models.problem import SphereObstacle

#: Tight OSQP settings, so that answers of different paths agree to ANSWER_TOL.
SETTINGS = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 50000}
#: Agreement of two answers of the same strictly convex QP solved to SETTINGS.
ANSWER_TOL = 1e-6


def _qp(seed: int, n: int = 8, m: int = 12):
    """A strictly convex QP with box-bounded rows: (P CSC, q, A CSC, l, u)."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    P = sp.csc_matrix(M @ M.T + n * np.eye(n))
    A = sp.csc_matrix(rng.normal(size=(m, n)) * (rng.uniform(size=(m, n)) < 0.5)
                      + np.eye(m, n))
    lo = -rng.uniform(0.1, 1.0, m)
    return P, rng.normal(size=n), A, lo, lo + rng.uniform(0.1, 2.0, m)


def _fresh(P, q, A, lo, hi) -> np.ndarray:
    s = open_session("osqp", SETTINGS)
    s.setup(P, q, A, lo, hi)
    sol = s.solve()
    assert sol.status == SolveStatus.OPTIMAL
    return sol.x


# -- the capability ---------------------------------------------------------------------------
def test_session_capability_is_declared_and_asked_for() -> None:
    names = [b.name for b in backends(session=True)]
    assert "osqp" in names and "clarabel" not in names
    assert get_backend("osqp", kind="conic", session=True).session is not None
    with pytest.raises(SolverNotFound, match="no QP session.*osqp"):
        open_session("clarabel")
    with pytest.raises(SolverNotFound, match="unknown solver"):
        open_session("no_such_solver")


def test_update_answers_what_a_new_setup_answers() -> None:
    """``update`` of every kind of value (q, l, u, P's and A's entries) on the one set-up
    gives the answer of a fresh set-up of the changed program."""
    P, q, A, lo, hi = _qp(0)
    s = open_session("osqp", SETTINGS)
    s.setup(P, q, A, lo, hi)
    np.testing.assert_allclose(s.solve().x, _fresh(P, q, A, lo, hi), atol=ANSWER_TOL)
    P2 = sp.csc_matrix((2.0 * P.data, P.indices, P.indptr), P.shape)
    A2 = sp.csc_matrix((A.data * 1.5, A.indices, A.indptr), A.shape)
    s.update(q=-q, l=lo - 0.3, u=hi + 0.2, Px=sp.triu(P2, format="csc").data, Ax=A2.data)
    got = s.solve()
    np.testing.assert_allclose(got.x, _fresh(P2, -q, A2, lo - 0.3, hi + 0.2),
                               atol=ANSWER_TOL)
    assert (s.setups, s.updates) == (1, 1)
    assert s.last_y is not None and s.last_y.shape == (A.shape[0],)


def test_solve_qp_is_setup_or_update_then_solve() -> None:
    """The step of a run: the same pattern updates, a new pattern sets up again; the
    answers are those of fresh solves."""
    a, b = _qp(1), _qp(2, n=8, m=9)
    s = open_session("osqp", SETTINGS)
    for prog in (a, a, b, a):
        np.testing.assert_allclose(s.solve_qp(*prog).x, _fresh(*prog), atol=ANSWER_TOL)
    assert (s.setups, s.updates) == (3, 1)


def test_warm_start_from_the_answer_needs_fewer_iterations() -> None:
    """A solve started from the optimum and its multipliers ends at OSQP's first
    termination check; a cold start of the same program does not."""
    settings = {"eps_abs": 1e-6, "eps_rel": 1e-6, "check_termination": 1,
                "warm_starting": True}
    P, q, A, lo, hi = _qp(3)
    cold = open_session("osqp", settings)
    cold.setup(P, q, A, lo, hi)
    c = cold.solve()
    exact = open_session("osqp", SETTINGS)
    exact.setup(P, q, A, lo, hi)
    x_star = exact.solve().x
    warm = open_session("osqp", settings)
    warm.setup(P, q, A, lo, hi)
    warm.warm_start(x=x_star, y=exact.last_y)
    w = warm.solve()
    assert c.iterations is not None and w.iterations is not None
    assert w.iterations < c.iterations and w.iterations <= 2
    np.testing.assert_allclose(w.x, x_star, atol=1e-4)


def test_primitives_in_the_wrong_order_are_refused() -> None:
    s = open_session("osqp")
    with pytest.raises(RuntimeError, match="before setup"):
        s.update(q=np.zeros(2))
    with pytest.raises(RuntimeError, match="before setup"):
        s.solve()


def test_session_answers_are_vetted_and_counted() -> None:
    P, q, A, lo, hi = _qp(4)
    d = deadline.Deadline()
    s = open_session("osqp", SETTINGS)
    with d.activate(), inject("osqp", None, nan=True, start=1) as f:
        assert s.solve_qp(P, q, A, lo, hi).status == SolveStatus.OPTIMAL
        bad = s.solve_qp(P, -q, A, lo, hi)
    assert f.hits == 1 and bad.status == SolveStatus.ERROR and bad.x is None
    assert s.last_y is None
    assert d.counts.by_backend["osqp"][:2] == [2, 1]


# -- the sphere SCP ---------------------------------------------------------------------------
def _airspace(n: int, seed: int):
    g = dict(kind="airspace", n=n, cap_radius=math.degrees(cap_radius_for_density(n)),
             separation=3.0, min_spacing=4.0, seed=seed)
    return parse_data({"family": "sphere", "name": f"air{n}", "units": {"angle": "deg"},
                       "generate": g})


#: SCP iterations of the runs below (one QP each when none is infeasible).
SCP_ITERATIONS = 4


def test_sphere_scp_qps_are_counted() -> None:
    r = trajopt.solve(_airspace(16, 2), "scp", max_iter=SCP_ITERATIONS)
    assert r.stats["solver"] == "scp-osqp"
    assert r.stats["iterations"] == SCP_ITERATIONS
    # one QP per iteration, two when the first is infeasible (tight contacts frozen)
    assert SCP_ITERATIONS <= r.summary["solver_calls"] <= 2 * SCP_ITERATIONS


@pytest.mark.parametrize("fault", [{"status": SolveStatus.ERROR},
                                   {"status": None, "nan": True}])
def test_osqp_faults_reach_the_sphere_scp(fault: dict) -> None:
    """Every QP of the SCP fails: no iterate is accepted, so the run returns its seed (the
    relax filter's feasible knots) and still reaches, every failure counted."""
    p = _airspace(16, 2)
    with inject("osqp", **fault) as f:
        r = trajopt.solve(p, "scp", max_iter=SCP_ITERATIONS)
    st = r.stats
    assert f.hits == SCP_ITERATIONS == st["iterations"]
    assert st["accepted"] == 0 and st["objective"] == st["seed_objective"]
    assert r.summary["solver_failures"] == f.hits == r.summary["solver_calls"]
    assert r.summary["status"] == "reached" and r.summary["collisions"] == 0


# -- the corridor's taut rounds ---------------------------------------------------------------
def _detour():
    ob = SphereObstacle(name="s", center=np.zeros(2), radius=1.0)
    chk = sampling.Clearance((ob,), 0.1)
    path = np.array([[-4.0, 0.0], [0.0, 3.0], [4.0, 0.0]])  # a valid, loose detour
    assert chk.segments_ok(path[:-1], path[1:]).all()
    return path, (ob,), chk


def test_taut_rounds_are_counted() -> None:
    path, obstacles, chk = _detour()
    d = deadline.Deadline()
    with d.activate():
        out, rounds = corridor.taut(path, obstacles, chk, h=0.2, rounds=5)
    assert rounds >= 1
    assert d.counts.by_backend[corridor.SOLVER] == [rounds, 0, 0]
    assert d.counts.calls == rounds
    length = float(np.linalg.norm(np.diff(out, axis=0), axis=1).sum())
    assert length < float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def test_faults_reach_the_taut_rounds() -> None:
    """Every round fails: each halves the trust box, the pass keeps its (subdivided)
    input, which stays valid."""
    path, obstacles, chk = _detour()
    with inject(corridor.SOLVER, SolveStatus.ERROR) as f:
        out, rounds = corridor.taut(path, obstacles, chk, h=0.2, rounds=5)
    assert f.hits == rounds == 5
    np.testing.assert_array_equal(out, corridor.subdivide(path, 0.2))


def test_time_limit_stops_the_taut_rounds() -> None:
    path, obstacles, chk = _detour()
    d = deadline.Deadline(1e-6)
    with d.activate(), inject(corridor.SOLVER, SolveStatus.ERROR), \
            pytest.raises(deadline.TimeLimitReached):
        corridor.taut(path, obstacles, chk, h=0.2, rounds=5)
