"""NLP solvers behind the one backend interface (issue 14, part 2).

- every backend answers one :class:`~trajopt.backends.Solution` type;
- the generic ``nlpsol`` adapter gives Ipopt and ``sqpmethod`` from a plugin name, both
  reaching the KKT point of a small constrained NLP;
- the NLP planners take their solver from the registry through the option ``solver``
  (a fake backend registered here is the one they call), and reject an unknown one
  naming the field and the solvers there are;
- one function maps every solver status to a planner outcome.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest
import scipy.sparse as sp

import trajopt
import trajopt.backends as B
from trajopt.backends import (
    Backend,
    ConicProgram,
    NLPProgram,
    Solution,
    SolveStatus,
    get_backend,
    solve_conic,
    solve_nlp,
)
from trajopt.core.errors import ProblemError, SolverNotFound
from trajopt.models.result import Outcome
from trajopt.planners import outcome_of

ROOT = Path(__file__).resolve().parents[1]


def _rosenbrock() -> NLPProgram:
    """min (1-x)^2 + 100 (y-x^2)^2 s.t. x + y <= 1.5: the constraint is active at the
    optimum, where 2(1-x) + 400 x (y - x^2) = 200 (y - x^2) (gradients parallel to
    (1, 1)) and x + y = 1.5."""
    x = ca.SX.sym("x", 2)
    return NLPProgram({"x": x, "f": (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2,
                       "g": x[0] + x[1]}, x0=np.zeros(2), lbg=-10.0, ubg=1.5)


def _kkt_residual(x: np.ndarray) -> float:
    """Distance of ``x`` from the KKT conditions of :func:`_rosenbrock` (active
    constraint): stationarity along the constraint and the constraint itself."""
    a, b = x
    grad = np.array([-2 * (1 - a) - 400 * a * (b - a * a), 200 * (b - a * a)])
    return float(abs(grad[0] - grad[1]) + abs(a + b - 1.5))


@pytest.mark.parametrize("name", ["ipopt", "sqpmethod"])
def test_nlpsol_plugins_reach_the_kkt_point(name: str) -> None:
    b = get_backend(name, kind="nlp")
    assert b.kind == "nlp" and b.build is not None
    sol = b.solve(_rosenbrock(), {"tol": 1e-10})
    assert isinstance(sol, Solution) and sol.solver == name
    assert sol.status == SolveStatus.OPTIMAL and sol.iterations > 0
    assert _kkt_residual(sol.x) < 1e-6
    assert sol.g is not None and sol.g[0] == pytest.approx(1.5, abs=1e-6)
    assert sol.objective == pytest.approx((1 - sol.x[0]) ** 2
                                          + 100 * (sol.x[1] - sol.x[0] ** 2) ** 2)
    # a built solver solves again from another start, to the same point
    again = b.build(_rosenbrock().nlp, {}).solve(x0=np.array([0.5, 0.5]), lbg=-10.0,
                                                  ubg=1.5)
    assert np.allclose(again.x, sol.x, atol=1e-6)


def test_one_solution_type_for_conic_and_nlp_answers() -> None:
    prog = ConicProgram(q=np.ones(2), A=sp.csc_matrix(-np.eye(2)), b=-np.ones(2),
                        cones=[("nonneg", 2)])
    conic = solve_conic(prog, "clarabel")
    nlp = solve_nlp(_rosenbrock(), "ipopt")
    assert type(conic) is type(nlp) is Solution
    assert (conic.solver, nlp.solver) == ("clarabel", "ipopt")


def test_nlp_failures_map_through_the_plugins_status_tables() -> None:
    x = ca.SX.sym("x")
    infeasible = NLPProgram({"x": x, "f": x ** 2, "g": ca.vertcat(x, -x)}, x0=np.zeros(1),
                            lbg=np.ones(2), ubg=np.full(2, 2.0))
    assert solve_nlp(infeasible, "ipopt").status == SolveStatus.INFEASIBLE
    capped = solve_nlp(_rosenbrock(), "sqpmethod", {"max_iter": 2})
    assert capped.status == SolveStatus.MAX_ITER and capped.raw_status.startswith(
        "Maximum_Iterations")
    # sqpmethod's stop on an infeasible program leaves a point that violates the
    # bounds: vetted to an error, never used
    bad = solve_nlp(infeasible, "sqpmethod")
    assert bad.status == SolveStatus.ERROR and "violates" in bad.raw_status


def test_plugin_options_translate_neutral_keys_and_drop_other_backends_keys() -> None:
    from trajopt.backends.ipopt import IPOPT
    from trajopt.backends.nlpsol import SQPMETHOD

    given = {"max_iter": 7, "tol": 1e-9, "max_wall_s": 2.0, "ipopt.mu_strategy": "adaptive",
             "sqpmethod.hessian_approximation": "limited-memory", "print_time": True}
    ip = IPOPT.options(given)
    assert ip["ipopt.max_iter"] == 7 and ip["ipopt.tol"] == 1e-9
    assert ip["ipopt.max_wall_time"] == 2.0 and ip["ipopt.mu_strategy"] == "adaptive"
    assert not any(k.startswith("sqpmethod") or k in ("max_iter", "tol", "max_wall_s",
                                                      "hessian_approximation")
                   for k in ip)
    assert ip["ipopt.sb"] == "yes" and ip["print_time"] is True  # defaults, then given
    sq = SQPMETHOD.options(given)
    assert sq["max_iter"] == 7 and sq["tol_pr"] == sq["tol_du"] == 1e-9
    assert sq["hessian_approximation"] == "limited-memory"
    assert not any(k.startswith("ipopt") or k in ("tol", "max_wall_s") for k in sq)


# -- one status vocabulary, one mapping to outcomes ------------------------------------------
OUTCOMES = {
    SolveStatus.OPTIMAL: Outcome.CONVERGED,
    SolveStatus.INACCURATE: Outcome.CONVERGED,  # a vetted point (finish)
    SolveStatus.INFEASIBLE: Outcome.INFEASIBLE,
    SolveStatus.UNBOUNDED: Outcome.ERROR,
    SolveStatus.MAX_ITER: Outcome.ERROR,
    SolveStatus.ERROR: Outcome.ERROR,
}


def test_outcome_table_covers_every_status() -> None:
    assert set(OUTCOMES) == set(SolveStatus)
    for status, outcome in OUTCOMES.items():
        assert outcome_of(status) == outcome, status


def test_no_planner_maps_statuses_or_imports_an_nlp_adapter_itself() -> None:
    """The NLP planners reach their solver through the registry: no planner module
    imports ``trajopt.backends.ipopt`` / ``.nlpsol``, and none keeps its own status ->
    outcome table (a dict keyed by SolveStatus members)."""
    for path in sorted((ROOT / "trajopt" / "planners").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = {a.name for a in node.names}
                assert not (node.module in ("trajopt.backends.ipopt",
                                            "trajopt.backends.nlpsol")
                            or node.module == "trajopt.backends"
                            and names & {"ipopt", "nlpsol"}), path.name
            if isinstance(node, ast.Dict):
                keys = [k for k in node.keys if isinstance(k, ast.Attribute)
                        and isinstance(k.value, ast.Name) and k.value.id == "SolveStatus"]
                assert not keys, f"{path.name}:{node.lineno}: a status table"


# -- planners pick their NLP backend through the option ----------------------------------------
@pytest.fixture
def fake_nlp(monkeypatch: pytest.MonkeyPatch):
    """An NLP backend ``fake_nlp`` that delegates to Ipopt and records every call."""
    ipopt = get_backend("ipopt", kind="nlp")
    calls: list[str] = []

    class Built:
        def __init__(self, inner: Any) -> None:
            self.inner = inner

        def solve(self, **kw: Any) -> Solution:
            calls.append("solve")
            return self.inner.solve(**kw)

    def build(nlp: dict, options: dict | None = None) -> Built:
        calls.append("build")
        return Built(ipopt.build(nlp, options or {}))

    def solve(program: NLPProgram, options: dict | None = None) -> Solution:
        return build(program.nlp, options).solve(**program.bounds())

    fake = Backend(name="fake_nlp", kind="nlp", cones=frozenset(), available=lambda: True,
                   solve=solve, build=build, description="test double")
    monkeypatch.setitem(B._REGISTRY, "fake_nlp", fake)
    yield calls
    B._AVAILABLE.pop("fake_nlp", None)


@pytest.mark.parametrize("problem", ["head_on_2", "sphere_formation_4",
                                     "att_4_5_1_rendezvous"])
def test_nlp_planners_call_the_backend_named_by_the_option(fake_nlp: list[str],
                                                           problem: str) -> None:
    r = trajopt.solve(problem, "nlp", solver="fake_nlp")
    assert "solve" in fake_nlp and fake_nlp.count("build") >= 1
    assert r.stats["solver"] == "fake_nlp"
    assert r.summary["status"] == "reached"
    ref = trajopt.solve(problem, "nlp")  # Ipopt itself: the same plan
    assert np.array_equal(np.asarray(r.states), np.asarray(ref.states))


@pytest.mark.parametrize("problem", ["head_on_2", "att_4_5_1_rendezvous"])
def test_unknown_nlp_solver_names_the_field_and_the_solvers(problem: str) -> None:
    with pytest.raises(SolverNotFound) as e:
        trajopt.solve(problem, "nlp", solver="gurobi")
    assert "method.nlp.solver" in str(e.value)
    assert "ipopt" in str(e.value) and "sqpmethod" in str(e.value)
    with pytest.raises(SolverNotFound, match="is a conic solver"):
        trajopt.solve(problem, "nlp", solver="clarabel")


def test_sphere_nlp_solver_takes_auto_and_the_nlp_backends() -> None:
    with pytest.raises(ProblemError) as e:
        trajopt.solve("sphere_formation_4", "nlp", solver="gurobi")
    assert e.value.field == "method.nlp.solver"
    assert "auto, ipopt" in str(e.value) and "sqpmethod" in str(e.value)


def test_sqpmethod_plans_a_positions_problem_and_is_counted_under_its_name() -> None:
    """The SQP on the two-vehicle swap: reached (the metrics judge the plan), its calls
    counted as sqpmethod's, its faults injectable by name."""
    r = trajopt.solve("head_on_2", "nlp", solver="sqpmethod")
    assert r.summary["status"] == "reached" and r.stats["solver"] == "sqpmethod"
    assert r.summary["solver_calls"] >= 1 and r.summary["solver_failures"] == 0
    with B.inject("sqpmethod", SolveStatus.ERROR) as f:
        bad = trajopt.solve("head_on_2", "nlp", solver="sqpmethod")
    assert f.hits == 1  # no second barrier strategy off Ipopt: one call, one failure
    assert bad.summary["status"] == "error" and bad.summary["solver_failures"] == 1
