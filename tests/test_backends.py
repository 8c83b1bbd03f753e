"""Solver backends: the registry, status mapping and the conic standard form."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trajopt.backends import (
    ConicProgram,
    SolveStatus,
    backends,
    get_backend,
    smat,
    solve_conic,
    svec,
)
from trajopt.core.errors import SolverNotFound

PSD_SOLVERS = [b.name for b in backends("conic", ["psd"])]
#: Solvers whose infeasible answers are certified: clarabel and scs themselves; superscs
#: through scs (casadi 3.8's SuperSCS interface reports SuperSCS's own "Infeasible" as
#: "unknown" with NaN, so the adapter asks scs for the certificate).
CERTIFY_INFEASIBILITY = {"clarabel", "scs", "superscs"}


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 6), st.integers(0, 2**31 - 1))
def test_svec_is_an_isometry(n, seed):
    rng = np.random.default_rng(seed)
    X, Y = rng.normal(size=(2, n, n))
    X, Y = X + X.T, Y + Y.T
    assert np.allclose(smat(svec(X)), X)
    assert svec(X) @ svec(Y) == pytest.approx(np.trace(X @ Y))


@pytest.mark.parametrize("solver", PSD_SOLVERS)
def test_psd_program_matches_eigenvalue_closed_form(solver):
    """min t s.t. t I - C >= 0 has the answer lambda_max(C)."""
    rng = np.random.default_rng(1)
    C = rng.normal(size=(4, 4))
    C = C + C.T
    A = -svec(np.eye(4))[:, None]
    prog = ConicProgram(q=[1.0], A=A, b=-svec(C), cones=[("psd", 4)])
    sol = solve_conic(prog, solver)
    assert sol.status == SolveStatus.OPTIMAL
    assert sol.x[0] == pytest.approx(np.linalg.eigvalsh(C).max(), abs=1e-5)


@pytest.mark.parametrize("solver", [b.name for b in backends("conic", ["soc"])])
def test_soc_program(solver):
    """min x0 + x1 s.t. ||(x0, x1)|| <= 1  ->  -sqrt(2)."""
    A = -np.array([[0, 0], [1, 0], [0, 1.0]])
    prog = ConicProgram(q=[1.0, 1.0], A=A, b=[1.0, 0, 0], cones=[("soc", 3)])
    sol = solve_conic(prog, solver)
    assert sol.status.ok and sol.objective == pytest.approx(-np.sqrt(2), abs=1e-5)


@pytest.mark.parametrize("solver", [b.name for b in backends("conic", ["nonneg"])])
def test_infeasible_is_reported(solver):
    """x >= 1 and x <= 0."""
    prog = ConicProgram(q=[1.0], A=[[-1.0], [1.0]], b=[-1.0, 0.0], cones=[("nonneg", 2)])
    sol = solve_conic(prog, solver)
    assert not sol.status.ok and sol.x is None
    if solver in CERTIFY_INFEASIBILITY:
        assert sol.status == SolveStatus.INFEASIBLE


@pytest.mark.parametrize("solver", [b.name for b in backends("conic", ["soc"])])
def test_an_infeasible_soc_program_is_infeasible_not_an_error(solver):
    """||(x0, x1)|| <= 1 and x0 >= 2: the conic route's tangent programs around an anchor
    whose region holds no admissible direction are of this kind (soccer_play_off with
    fast_path = false: 24 of 130), an answer, not a solver failure."""
    A = np.vstack([-np.array([[0, 0], [1, 0], [0, 1.0]]), [[-1.0, 0.0]]])
    prog = ConicProgram(q=[1.0, 0.0], A=A, b=[1.0, 0, 0, -2.0],
                        cones=[("soc", 3), ("nonneg", 1)])
    sol = solve_conic(prog, solver)
    assert sol.status == SolveStatus.INFEASIBLE, sol.raw_status
    assert sol.x is None


def test_unknown_or_unsuitable_solver_lists_alternatives():
    with pytest.raises(SolverNotFound, match="available"):
        get_backend("gurobi")
    with pytest.raises(SolverNotFound, match="nlp solver"):
        get_backend("clarabel", kind="nlp")


def test_ipopt_status_mapping():
    import casadi as ca

    ipopt = get_backend("ipopt", kind="nlp")
    x = ca.SX.sym("x")
    ok = ipopt.build({"x": x, "f": x**2, "g": x}).solve(x0=np.array([3.0]), lbg=1.0, ubg=2.0)
    assert ok.status == SolveStatus.OPTIMAL and ok.x[0] == pytest.approx(1.0)
    bad = ipopt.build({"x": x, "f": x**2, "g": ca.vertcat(x, -x)}).solve(
        x0=np.array([0.0]), lbg=np.array([1.0, 1.0]), ubg=np.array([2.0, 2.0]))
    assert bad.status == SolveStatus.INFEASIBLE
