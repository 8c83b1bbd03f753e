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

Nothing imports this module for solving: planners, tests and scripts ask the registry
(``get_backend("ipopt", kind="nlp")``, then ``.build(nlp, options).solve(x0=...)``).
"""

from __future__ import annotations

from typing import Any

from trajopt.backends import SolveStatus
from trajopt.backends.nlpsol import Plugin, register_plugin

__all__ = ["DEFAULT_OPTIONS", "IPOPT"]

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


register_plugin(IPOPT)
