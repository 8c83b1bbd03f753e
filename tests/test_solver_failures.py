"""Honest verdicts under solver trouble (issue 11): faults injected through the backend
registry (:func:`trajopt.backends.inject`) into every backend -- clarabel, scs, superscs,
osqp, ipopt -- are counted in the summary (``solver_failures``, ``solver_inaccurate``)
exactly as injected, and each planner's documented fallback (docs/results.md) gives the
verdict: hold -> a deadlock, ``stalled``, never ``reached`` and never a collision; no
fallback -> ``error``; an inaccurate point that meets its constraints is used (and counted).
A NaN anywhere in a trajectory or a measure is ``error``."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import trajopt
from trajopt import backends as B
from trajopt.backends import ConicProgram, Solution, SolveStatus
from trajopt.metrics import evaluate
from trajopt.models.result import Outcome, Result

S = SolveStatus

#: (problem, method, options, backend): runs whose every solver call goes to ``backend``
#: (relax on head_on_2 without its closed forms poses the Q-CAC cone program at every
#: avoiding step; the crowd's safety QP is OSQP).
HOLDING = [
    ("head_on_2", "relax", {"fast_path": False}, "superscs"),
    ("head_on_2", "relax", {"fast_path": False, "solver": "clarabel"}, "clarabel"),
    ("head_on_2", "relax", {"fast_path": False, "solver": "scs", "form": "lmi"}, "scs"),
]


def _margin(name: str):
    """Bundled problem ``name`` with E kept as a margin (the thesis's head-on declares it a
    detection width, where crowd keeps r* and needs only 4 safety QPs; at r* + E it needs
    8, enough for every-other-call faults to hit three times)."""
    from dataclasses import replace

    p = trajopt.load(name)
    return replace(p, agents=tuple(replace(a, safety_meaning="margin") for a in p.agents))


#: The crowd's safety QP (OSQP): a failed answer takes the decentralized fallback.
CROWD = pytest.param(_margin("head_on_2"), "crowd", {}, "osqp", id="head_on_2_margin-crowd")


def _counts(r: Result) -> tuple[int, int, int]:
    s = r.summary
    return s["solver_calls"], s["solver_failures"], s["solver_inaccurate"]


@pytest.mark.parametrize("problem,method,options,backend", HOLDING)
@pytest.mark.parametrize("fault", [{"status": S.ERROR}, {"status": None, "nan": True}])
def test_failed_steps_hold_and_stall_never_reach(problem: str, method: str, options: dict,
                                                  backend: str, fault: dict) -> None:
    """Every answer unusable (an error, or a NaN point): the vehicles that must avoid
    hold (relax: no admissible direction; crowd: the safety QP stops the group), the
    head-on pair never passes: ``stalled`` with no collision, every failure counted."""
    with B.inject(backend, **fault) as f:  # a short deadlock test keeps the test fast
        r = trajopt.solve(problem, method, **{**options, "stall_steps": 30})
    assert f.hits > 0
    calls, failures, inaccurate = _counts(r)
    assert (calls, failures, inaccurate) == (f.calls, f.hits, 0)
    assert r.summary["status"] == "stalled"
    assert r.summary["collisions"] == 0
    assert f"{failures} of {calls} solver calls failed" in r.summary["message"]


@pytest.mark.parametrize("fault", [{"status": S.ERROR}, {"status": None, "nan": True}])
def test_failed_crowd_qps_take_the_decentralized_fallback(fault: dict) -> None:
    """Every safety-QP answer of ``crowd`` unusable: each takes the documented fallback
    (the group's decentralized programs, exact), so the head-on pair still passes, with
    no collision, every failure counted and the fallback said in the message."""
    problem, method, options, backend = CROWD.values
    with B.inject(backend, **fault) as f:
        r = trajopt.solve(problem, method, **options)
    assert f.hits > 0
    calls, failures, inaccurate = _counts(r)
    assert (calls, failures, inaccurate) == (f.calls, f.hits, 0)
    assert r.stats["safety_qp_fallbacks"] == f.hits
    assert r.summary["status"] == "reached" and r.summary["collisions"] == 0
    assert f"{failures} of {calls} solver calls failed" in r.summary["message"]
    assert "took the decentralized fallback" in r.summary["message"]


@pytest.mark.parametrize("problem,method,options,backend", HOLDING + [CROWD])
def test_some_failed_steps_are_counted_and_survived(problem: str, method: str, options: dict,
                                                    backend: str) -> None:
    """Every other answer runs out of iterations: the fallback carries the run through
    (it still reaches, without a collision) and the summary says how many failed."""
    with B.inject(backend, S.MAX_ITER, start=1, every=2) as f:
        r = trajopt.solve(problem, method, **options)
    calls, failures, _ = _counts(r)
    assert f.hits >= 3 and (calls, failures) == (f.calls, f.hits)
    assert r.summary["status"] == "reached" and r.summary["collisions"] == 0


@pytest.mark.parametrize("problem,method,options,backend", HOLDING + [CROWD])
def test_inaccurate_answers_that_hold_are_used_and_counted(problem: str, method: str,
                                                           options: dict, backend: str
                                                           ) -> None:
    with B.inject(backend, S.INACCURATE, raw_status="InsufficientProgress") as f:
        r = trajopt.solve(problem, method, **options)
    calls, failures, inaccurate = _counts(r)
    assert f.hits > 0 and calls == f.calls
    # the genuine answers meet their constraints, so they stay usable (OSQP's safety QP
    # may leave a point outside its step polytope at its tolerance: that one fails)
    assert inaccurate + failures == f.hits and inaccurate >= f.hits - 1
    assert r.summary["status"] == "reached"


def test_clean_run_counts_no_trouble() -> None:
    r = trajopt.solve("head_on_2", "relax", fast_path=False, solver="clarabel")
    calls, failures, inaccurate = _counts(r)
    assert calls > 0 and failures == 0 and inaccurate == 0
    assert r.summary["status"] == "reached"


def test_sphere_sdp_failures_end_in_error() -> None:
    """sphere relax holds a step whose SDP fails, retries once with looser tolerances,
    and gives up after MAX_FAILURES failed steps in a row: ``error``."""
    from trajopt.planners.sphere_relax import MAX_FAILURES

    with B.inject("clarabel", S.ERROR) as f:
        r = trajopt.solve("sphere_formation_4", "relax")
    assert r.summary["status"] == "error"
    assert _counts(r) == (2 * MAX_FAILURES, 2 * MAX_FAILURES, 0) == (f.calls, f.hits, 0)


def test_attitude_consensus_sdp_failure_is_an_error() -> None:
    with B.inject("clarabel", S.ERROR):
        r = trajopt.solve("att_4_5_1_rendezvous", "relax")
    assert r.summary["status"] == "error"
    assert r.summary["solver_failures"] == 1


@pytest.mark.parametrize("problem", ["head_on_2", "sphere_no_fly_zones",
                                     "att_4_5_1_rendezvous"])
@pytest.mark.parametrize("fault", [{"status": S.ERROR}, {"status": None, "nan": True}])
def test_failed_nlp_is_an_error_not_a_retry_that_reaches(problem: str, fault: dict) -> None:
    """Ipopt failing (or answering NaN) on a horizon method: ``error``, every failed
    call counted (positions nlp tries its second barrier strategy: two calls)."""
    with B.inject("ipopt", **fault) as f:
        r = trajopt.solve(problem, "nlp", max_iter=300) if problem == "sphere_no_fly_zones" \
            else trajopt.solve(problem, "nlp")
    assert f.hits >= 1
    assert r.summary["status"] == "error"
    assert r.summary["solver_failures"] == f.hits
    assert np.isfinite(r.states).all()  # the kept point of a NaN answer is its start


@pytest.mark.parametrize("problem", ["head_on_2", "att_4_5_1_rendezvous"])
def test_acceptable_ipopt_answer_is_counted_inaccurate(problem: str) -> None:
    with B.inject("ipopt", S.INACCURATE, raw_status="Solved_To_Acceptable_Level") as f:
        r = trajopt.solve(problem, "nlp")
    assert f.hits == 1
    assert r.summary["solver_inaccurate"] == 1 and r.summary["solver_failures"] == 0
    assert r.summary["status"] == "reached"
    assert "1 inaccurate" in r.summary["message"]


def test_positions_scp_counts_both_its_backends() -> None:
    with B.inject("clarabel", S.ERROR) as fc, B.inject("osqp", None) as fo:
        r = trajopt.solve("head_on_2", "scp")
    calls, failures, _ = _counts(r)
    assert calls == fc.calls + fo.calls and failures == fc.hits
    assert r.summary["collisions"] == 0  # its fallback (the guarded warm start) is safe


# -- the backends' own vetting -------------------------------------------------------------
def _lp() -> ConicProgram:
    """min x0 + x1 s.t. x >= 1 (nonneg rows: 1 - x >= 0 ... written as b - A x >= 0)."""
    return ConicProgram(q=np.ones(2), A=sp.csc_matrix(-np.eye(2)), b=-np.ones(2),
                        cones=[("nonneg", 2)])


@pytest.mark.parametrize("raw", ["AlmostSolved", "InsufficientProgress"])
def test_inaccurate_point_that_violates_constraints_is_an_error(raw: str) -> None:
    prog = _lp()
    bad = B.finish_conic("clarabel", prog, Solution(S.INACCURATE, np.array([0.5, 1.0]),
                                                         raw_status=raw))
    assert bad.status == S.ERROR and bad.x is None and "violates" in bad.raw_status
    good = B.finish_conic("clarabel", prog, Solution(S.INACCURATE, np.array([1.0, 1.0]),
                                                          raw_status=raw))
    assert good.status == S.INACCURATE and good.x is not None


def test_ipopt_acceptable_point_that_violates_bounds_is_an_error() -> None:
    """An Ipopt point stopped after one iteration, called acceptable: its constraint
    violation exceeds the tolerance, so it is a failure, not an inaccurate success."""
    import casadi as ca

    ipopt = B.get_backend("ipopt", kind="nlp")
    x = ca.MX.sym("x", 2)
    solver = ipopt.build({"x": x, "f": ca.sumsqr(x), "g": ca.exp(x[0]) * x[1]},
                         {"ipopt.max_iter": 1})
    with B.inject("ipopt", S.INACCURATE, raw_status="Solved_To_Acceptable_Level"):
        sol = solver.solve(x0=np.full(2, 0.1), lbg=5.0, ubg=5.0)
    assert abs(np.exp(sol.x[0]) * sol.x[1] - 5.0) > 1e-3  # one iteration is not enough
    assert sol.status == S.ERROR and "violates" in sol.raw_status
    solver = ipopt.build({"x": x, "f": ca.sumsqr(x), "g": x[0] + x[1]})
    with B.inject("ipopt", S.INACCURATE, raw_status="Search_Direction_Becomes_Too_Small"):
        sol = solver.solve(x0=np.zeros(2), lbg=5.0, ubg=5.0)
    assert sol.status == S.INACCURATE and np.allclose(sol.x, 2.5)


def test_status_maps_name_the_issue_statuses_inaccurate() -> None:
    from trajopt.backends import clarabel, ipopt

    assert clarabel._STATUS["InsufficientProgress"] == S.INACCURATE
    assert ipopt._STATUS["Solved_To_Acceptable_Level"] == S.INACCURATE
    assert ipopt._STATUS["Search_Direction_Becomes_Too_Small"] == S.INACCURATE


def test_injection_reaches_every_backend_and_is_removed() -> None:
    """Each registered backend's answers pass through the injection, and leaving the
    block restores clean answers."""
    prog = ConicProgram(q=np.ones(2), A=sp.csc_matrix(-np.eye(2)), b=-np.ones(2),
                        cones=[("nonneg", 2)], P=sp.eye(2, format="csc"))
    for name in ("clarabel", "scs", "superscs", "osqp"):
        with B.inject(name, S.ERROR) as f:
            assert B.solve_conic(prog, name).status == S.ERROR
        assert f.hits == 1
        clean = B.solve_conic(prog, name)
        assert clean.status == S.OPTIMAL and np.allclose(clean.x, 1.0, atol=1e-4)


# -- NaN is an error -----------------------------------------------------------------------
def _straight(problem: str = "head_on_2", K: int = 50) -> Result:
    p = trajopt.load(problem)
    s = np.linspace(0.0, 1.0, K)[:, None, None]
    goals = np.array([a.goal for a in p.agents])
    x = (1 - s) * p.starts[None] + s * goals[None]
    return Result(problem=p, method="relax", outcome=Outcome.CONVERGED,
                  t=np.arange(K) * p.dt, x=x, targets=goals, radii=p.radii,
                  safety_radii=p.safety_radii)


def test_nan_in_trajectory_is_error() -> None:
    r = _straight()
    r.x = r.x.copy()
    r.x[10, 0, 0] = np.nan
    evaluate(r)
    assert r.summary["status"] == "error"
    assert "NaN in x" in r.summary["message"]


def test_nan_in_per_sample_array_is_error() -> None:
    r = _straight()
    r.arrays["u"] = np.zeros((len(r.t), 2, 2))
    r.arrays["u"][3, 1, 0] = np.nan
    evaluate(r)
    assert r.summary["status"] == "error"


def test_nan_in_a_measure_is_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """A NaN max_violation (it compares false with the tolerance) cannot pass as 0."""
    from dataclasses import replace

    import trajopt.metrics as metrics
    import trajopt.metrics.positions as mp

    real = mp.measure

    def nan_violation(result: Result):
        m = real(result)
        m.fields["max_violation"] = float("nan")
        return m

    monkeypatch.setitem(metrics.JUDGES, "positions", replace(mp.JUDGE, measure=nan_violation))
    r = _straight()
    evaluate(r)
    assert r.summary["status"] == "error"
    assert "max_violation" in r.summary["message"]
    assert r.summary["max_violation"] is None  # JSON has no NaN


def test_clean_straight_line_is_still_judged_normally() -> None:
    r = _straight()
    evaluate(r)
    assert r.summary["status"] == "collided"  # head-on along one line: they meet


# -- a family's goal, not "nothing changed" --------------------------------------------------
def test_sphere_formation_that_cannot_move_is_not_reached() -> None:
    """max_step = 1e-12: the shape changes by less than the planner's settling test after
    one step, but the formation has not formed: ``stalled``, with the residual."""
    import dataclasses

    p = trajopt.load("sphere_formation_4")
    stuck = trajopt.solve(dataclasses.replace(p, max_step=1e-12), "relax")
    assert stuck.summary["status"] == "stalled"
    assert stuck.summary["formation_residual"] > 0.5
    assert "not formed" in stuck.summary["message"]
    formed = trajopt.solve(p, "relax")
    assert formed.summary["status"] == "reached"
    assert formed.summary["formation_residual"] < 1e-6
