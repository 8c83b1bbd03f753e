"""Ipopt (interior-point NLP solver) through the generic ``nlpsol`` adapter.

The registry backend ``ipopt`` is :func:`trajopt.backends.nlpsol.register_plugin` of
:data:`IPOPT`: Ipopt's status table, :data:`DEFAULT_OPTIONS`, and the solver-neutral
options ``max_iter`` / ``tol`` / ``max_wall_s`` translated to ``ipopt.max_iter`` /
``ipopt.tol`` / ``ipopt.max_wall_time``; Ipopt's own options are given with their
``"ipopt."`` prefix (CasADi's convention). Stopping, progress and vetting are the
adapter's (:mod:`trajopt.backends.nlpsol`).

Statuses: ``Solved_To_Acceptable_Level`` and ``Search_Direction_Becomes_Too_Small`` are
``inaccurate``: counted as such, and used only if the point meets the bounds of ``g`` and
``x`` to :data:`trajopt.backends.INACCURATE_TOL` (else ``error``; see
:func:`trajopt.backends.finish`).

Planners do not import this module: they ask the registry
(``get_backend("ipopt", kind="nlp")``). :func:`build` and :func:`solve` remain for
direct use (tests, scripts).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trajopt.backends import NLPSolution, SolveStatus
from trajopt.backends.nlpsol import Plugin, Solver, register_plugin
from trajopt.backends.nlpsol import build as _build

__all__ = ["DEFAULT_OPTIONS", "IPOPT", "NLPSolution", "Solver", "build", "solve"]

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
    "NonIpopt_Exception_Thrown": SolveStatus.ERROR,
}

#: Ipopt options used unless the caller overrides them.
DEFAULT_OPTIONS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "print_time": False,
    "ipopt.sb": "yes",
    "ipopt.max_iter": 3000,
    "ipopt.tol": 1e-8,
}

IPOPT = Plugin(name="ipopt", plugin="ipopt", defaults=DEFAULT_OPTIONS, status=_STATUS,
               neutral={"max_iter": ("ipopt.max_iter",), "tol": ("ipopt.tol",),
                        "max_wall_s": ("ipopt.max_wall_time",)},
               nested=True, description="Ipopt interior-point NLP solver via CasADi")


def build(nlp: dict[str, Any], options: dict[str, Any] | None = None) -> Solver:
    """An Ipopt solver for ``nlp = {"x": ..., "f": ..., "g": ..., "p": ...}`` with
    :data:`DEFAULT_OPTIONS` updated by ``options`` (keys like ``"ipopt.max_iter"``, or the
    solver-neutral ``max_iter``)."""
    return _build(IPOPT, nlp, options)


def solve(solver: Solver, *, x0: np.ndarray, lbx: Any = -np.inf, ubx: Any = np.inf,
          lbg: Any = -np.inf, ubg: Any = np.inf, p: Any = None) -> NLPSolution:
    """``solver.solve(...)``: one solve of a solver made by :func:`build`."""
    return solver.solve(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=p)


register_plugin(IPOPT)
