"""Ipopt through CasADi's ``nlpsol`` (interior-point NLP solver)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import Backend, SolveStatus, register

_STATUS = {
    "Solve_Succeeded": SolveStatus.OPTIMAL,
    "Solved_To_Acceptable_Level": SolveStatus.INACCURATE,
    "Infeasible_Problem_Detected": SolveStatus.INFEASIBLE,
    "Search_Direction_Becomes_Too_Small": SolveStatus.INACCURATE,
    "Diverging_Iterates": SolveStatus.UNBOUNDED,
    "Maximum_Iterations_Exceeded": SolveStatus.MAX_ITER,
    "Maximum_CpuTime_Exceeded": SolveStatus.MAX_ITER,
    "Maximum_WallTime_Exceeded": SolveStatus.MAX_ITER,
    "Restoration_Failed": SolveStatus.ERROR,
    "Error_In_Step_Computation": SolveStatus.ERROR,
    "Invalid_Number_Detected": SolveStatus.ERROR,
    "Not_Enough_Degrees_Of_Freedom": SolveStatus.ERROR,
    "Invalid_Problem_Definition": SolveStatus.ERROR,
    "Internal_Error": SolveStatus.ERROR,
    "User_Requested_Stop": SolveStatus.ERROR,
}

#: Ipopt options used unless the caller overrides them.
DEFAULT_OPTIONS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "print_time": False,
    "ipopt.sb": "yes",
    "ipopt.max_iter": 3000,
    "ipopt.tol": 1e-8,
}


@dataclass
class NLPSolution:
    """Result of :func:`solve`: status, primal point, objective, multipliers, stats."""

    status: SolveStatus
    x: np.ndarray
    objective: float
    g: np.ndarray
    lam_g: np.ndarray
    iterations: int
    solve_time_s: float
    raw_status: str
    stats: dict[str, Any] = field(default_factory=dict)


def _available() -> bool:
    import casadi as ca

    return bool(ca.has_nlpsol("ipopt"))


def build(nlp: dict[str, Any], options: dict[str, Any] | None = None) -> Any:
    """A CasADi ``nlpsol`` function for ``nlp = {"x": ..., "f": ..., "g": ..., "p": ...}``
    with :data:`DEFAULT_OPTIONS` updated by ``options`` (keys like ``"ipopt.max_iter"``)."""
    import casadi as ca

    opts = dict(DEFAULT_OPTIONS)
    opts.update(options or {})
    return ca.nlpsol("trajopt_nlp", "ipopt", nlp, opts)


def solve(solver: Any, *, x0: np.ndarray, lbx: Any = -np.inf, ubx: Any = np.inf,
          lbg: Any = -np.inf, ubg: Any = np.inf, p: Any = None) -> NLPSolution:
    """Run a solver made by :func:`build` and map its status."""
    args: dict[str, Any] = {"x0": x0, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
    if p is not None:
        args["p"] = p
    t0 = time.perf_counter()
    out = solver(**args)
    wall = time.perf_counter() - t0
    st = solver.stats()
    raw = str(st.get("return_status", "unknown"))
    status = _STATUS.get(raw, SolveStatus.OPTIMAL if st.get("success") else SolveStatus.ERROR)
    return NLPSolution(status=status, x=np.array(out["x"]).ravel(),
                       objective=float(out["f"]), g=np.array(out["g"]).ravel(),
                       lam_g=np.array(out["lam_g"]).ravel(),
                       iterations=int(st.get("iter_count", -1)), solve_time_s=wall,
                       raw_status=raw, stats={k: v for k, v in st.items()
                                              if isinstance(v, int | float | str | bool)})


register(Backend(name="ipopt", kind="nlp", cones=frozenset(), available=_available,
                 solve=solve, description="Ipopt interior-point NLP solver via CasADi"))
