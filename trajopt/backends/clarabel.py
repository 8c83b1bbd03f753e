"""Clarabel (interior point; zero, nonnegative, second-order and PSD cones)."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from trajopt.backends import (
    Backend,
    ConicProgram,
    Solution,
    SolveStatus,
    finish_conic,
    installed,
    register,
    time_capped,
    upper_triangle,
)
from trajopt.core import deadline

_STATUS = {
    "Solved": SolveStatus.OPTIMAL,
    "AlmostSolved": SolveStatus.INACCURATE,
    "PrimalInfeasible": SolveStatus.INFEASIBLE,
    "AlmostPrimalInfeasible": SolveStatus.INFEASIBLE,
    "DualInfeasible": SolveStatus.UNBOUNDED,
    "AlmostDualInfeasible": SolveStatus.UNBOUNDED,
    "MaxIterations": SolveStatus.MAX_ITER,
    "MaxTime": SolveStatus.MAX_ITER,
    "NumericalError": SolveStatus.ERROR,
    "InsufficientProgress": SolveStatus.INACCURATE,
}


@functools.cache
def _cone_types() -> dict[str, Any]:
    """Clarabel's cone constructors by our cone kind (imported on first use)."""
    import clarabel

    return {"zero": clarabel.ZeroConeT, "nonneg": clarabel.NonnegativeConeT,
            "soc": clarabel.SecondOrderConeT, "psd": clarabel.PSDTriangleConeT}


def solve(program: ConicProgram, options: dict[str, Any]) -> Solution:
    """Solve with Clarabel; ``options`` are ``DefaultSettings`` attributes.

    Every call builds a fresh ``DefaultSolver``. Clarabel 0.11's data-update API
    (``solver.update``) was measured for the per-step programs and not used: it saves
    ~8 us of a ~110 us solve and keeps the first program's equilibration, so its answers
    differ from a fresh solve's by up to ~1e-8.
    """
    import clarabel

    cone_map = _cone_types()
    cones = [cone_map[k](s) for k, s in program.cones]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for k, v in options.items():
        setattr(settings, k, v)
    cap = time_capped(options.get("time_limit"))
    if cap is not None:
        settings.time_limit = cap
    P = upper_triangle(program.P)

    def setup_and_solve() -> Any:  # the setup factorises too: both in the worker
        return clarabel.DefaultSolver(P, program.q, program.A, program.b, cones,
                                      settings).solve()

    sol = deadline.run_interruptible(setup_and_solve, program.A.nnz + P.nnz)
    raw = str(sol.status).split(".")[-1]
    status = _STATUS.get(raw, SolveStatus.ERROR)
    x = np.array(sol.x) if status.ok else None
    return finish_conic("clarabel", program, Solution(
        status=status, x=x, objective=float(sol.obj_val) if status.ok else None,
        iterations=int(sol.iterations), solve_time_s=float(sol.solve_time), raw_status=raw))


register(Backend(name="clarabel", kind="conic",
                 cones=frozenset({"zero", "nonneg", "soc", "psd"}), available=installed("clarabel"),
                 solve=solve, description="Clarabel interior-point conic solver (PSD cones)"))
