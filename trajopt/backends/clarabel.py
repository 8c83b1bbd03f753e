"""Clarabel (interior point; zero, nonnegative, second-order and PSD cones)."""

from __future__ import annotations

import importlib.util
from typing import Any

import numpy as np
import scipy.sparse as sp

from . import Backend, ConicProgram, ConicSolution, SolveStatus, register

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


def _available() -> bool:
    return importlib.util.find_spec("clarabel") is not None


def solve(program: ConicProgram, options: dict[str, Any]) -> ConicSolution:
    """Solve with Clarabel; ``options`` are ``DefaultSettings`` attributes."""
    import clarabel

    cone_map = {"zero": clarabel.ZeroConeT, "nonneg": clarabel.NonnegativeConeT,
                "soc": clarabel.SecondOrderConeT, "psd": clarabel.PSDTriangleConeT}
    cones = [cone_map[k](s) for k, s in program.cones]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for k, v in options.items():
        setattr(settings, k, v)
    P = sp.triu(program.P, format="csc")
    solver = clarabel.DefaultSolver(P, program.q, program.A, program.b, cones, settings)
    sol = solver.solve()
    raw = str(sol.status).split(".")[-1]
    status = _STATUS.get(raw, SolveStatus.ERROR)
    x = np.array(sol.x) if status.ok else None
    return ConicSolution(status=status, x=x, objective=float(sol.obj_val) if status.ok else None,
                         iterations=int(sol.iterations), solve_time_s=float(sol.solve_time),
                         raw_status=raw)


register(Backend(name="clarabel", kind="conic",
                 cones=frozenset({"zero", "nonneg", "soc", "psd"}), available=_available,
                 solve=solve, description="Clarabel interior-point conic solver (PSD cones)"))
