"""Ipopt through CasADi's ``nlpsol`` (interior-point NLP solver).

Stopping: the iteration callback of every solver built here returns "stop" to Ipopt as
soon as the running solve must end (:func:`trajopt.core.deadline.should_stop`: a Ctrl-C or the
time limit), and :func:`solve` then raises (``KeyboardInterrupt`` or
:class:`~trajopt.core.deadline.TimeLimitReached`) instead of returning the stopped point, so a
planner never retries it (with another barrier strategy, say) as if it had failed. A
Ctrl-C during the call only sets the interrupt flag of :mod:`trajopt.core.deadline`
(:func:`trajopt.core.deadline.native`; an exception raised inside the callback would be swallowed
by CasADi), and :func:`solve` raises once Ipopt has returned.

Statuses: ``Solved_To_Acceptable_Level`` and ``Search_Direction_Becomes_Too_Small`` are
``inaccurate``: counted as such, and used only if the point meets the bounds of ``g`` and
``x`` to :data:`trajopt.backends.INACCURATE_TOL` (else ``error``; see
:func:`trajopt.backends.finish`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trajopt.backends import Backend, SolveStatus, finish, register
from trajopt.core import deadline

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


def _iteration_callback(nlp: dict[str, Any]) -> Any:
    """A CasADi callback that Ipopt calls after every iteration; it reports the iteration
    to the :func:`trajopt.core.progress.active` progress of the running solve (if any) and
    returns 1 (stop) when the solve must end (:func:`trajopt.core.deadline.should_stop`)."""
    import casadi as ca

    sizes = {"x": nlp["x"].numel(), "g": nlp["g"].numel() if "g" in nlp else 0,
             "p": nlp["p"].numel() if "p" in nlp else 0}

    class _Iterations(ca.Callback):
        def __init__(self) -> None:
            ca.Callback.__init__(self)
            self.k = 0
            self.stopped = False
            self.lbg: Any = -np.inf
            self.ubg: Any = np.inf
            self.construct("trajopt_ipopt_iterations", {})

        def get_n_in(self) -> int:
            return ca.nlpsol_n_out()

        def get_n_out(self) -> int:
            return 1

        def get_name_in(self, i: int) -> str:
            return ca.nlpsol_out(i)

        def get_name_out(self, i: int) -> str:
            return "ret"

        def get_sparsity_in(self, i: int) -> Any:
            name = ca.nlpsol_out(i)
            if name == "f":
                return ca.Sparsity.scalar()
            key = {"x": "x", "lam_x": "x", "g": "g", "lam_g": "g", "lam_p": "p"}[name]
            return ca.Sparsity.dense(sizes[key], 1)

        def eval(self, arg: list[Any]) -> list[Any]:
            from trajopt.core.progress import active

            if deadline.should_stop():
                self.stopped = True
                return [1]
            self.k += 1
            prog = active()
            if prog is not None:
                g = np.asarray(arg[ca.nlpsol_out().index("g")]).ravel()
                viol = np.maximum(np.asarray(self.lbg) - g, g - np.asarray(self.ubg))
                prog.iteration(self.k, float(arg[ca.nlpsol_out().index("f")]),
                               float(max(0.0, np.max(viol))) if g.size else 0.0)
            return [0]

    return _Iterations()


class Solver:
    """An Ipopt ``nlpsol`` function and the iteration callback it holds (CasADi keeps only
    a pointer to the callback, so it must live as long as the function)."""

    def __init__(self, function: Any, callback: Any) -> None:
        self.function, self.callback = function, callback

    def __call__(self, **args: Any) -> Any:
        cb = self.callback
        cb.k, cb.lbg, cb.ubg = 0, args.get("lbg", -np.inf), args.get("ubg", np.inf)
        cb.stopped = False
        return self.function(**args)

    def stats(self) -> dict[str, Any]:
        return self.function.stats()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.function, name)


def build(nlp: dict[str, Any], options: dict[str, Any] | None = None) -> Solver:
    """A CasADi ``nlpsol`` function for ``nlp = {"x": ..., "f": ..., "g": ..., "p": ...}``
    with :data:`DEFAULT_OPTIONS` updated by ``options`` (keys like ``"ipopt.max_iter"``).

    Every iteration is reported to the running solve's progress: its bar shows the
    iteration, the objective and the largest violation of the constraint bounds."""
    import casadi as ca

    deadline.check()  # building costs about a solve on big programs: not past the limit
    opts = dict(DEFAULT_OPTIONS)
    opts.update(options or {})
    callback = _iteration_callback(nlp)
    opts.setdefault("iteration_callback", callback)
    return Solver(ca.nlpsol("trajopt_nlp", "ipopt", nlp, opts), callback)


def solve(solver: Any, *, x0: np.ndarray, lbx: Any = -np.inf, ubx: Any = np.inf,
          lbg: Any = -np.inf, ubg: Any = np.inf, p: Any = None) -> NLPSolution:
    """Run a solver made by :func:`build` and map its status."""
    args: dict[str, Any] = {"x0": x0, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
    if p is not None:
        args["p"] = p
    deadline.check()  # a solve already out of time or interrupted does not start Ipopt
    t0 = time.perf_counter()
    with deadline.native():
        out = solver(**args)
    wall = time.perf_counter() - t0
    if deadline.interrupted():
        raise KeyboardInterrupt
    st = solver.stats()
    raw = str(st.get("return_status", "unknown"))
    status = _STATUS.get(raw, SolveStatus.OPTIMAL if st.get("success") else SolveStatus.ERROR)
    sol = NLPSolution(status=status, x=np.array(out["x"]).ravel(),
                      objective=float(out["f"]), g=np.array(out["g"]).ravel(),
                      lam_g=np.array(out["lam_g"]).ravel(),
                      iterations=int(st.get("iter_count", -1)), solve_time_s=wall,
                      raw_status=raw, stats={k: v for k, v in st.items()
                                             if isinstance(v, int | float | str | bool)})
    if getattr(getattr(solver, "callback", None), "stopped", False) and not status.ok:
        d = deadline.current()
        raise deadline.TimeLimitReached(d.message() if d is not None else
                                        "time limit reached")

    def violation(x: np.ndarray) -> float:
        g = sol.g
        bounds = [np.broadcast_to(np.asarray(b, float), v.shape)
                  for b, v in ((lbg, g), (ubg, g), (lbx, x), (ubx, x))]
        over = max(float(np.maximum(bounds[0] - g, g - bounds[1]).max(initial=0.0)),
                   float(np.maximum(bounds[2] - x, x - bounds[3]).max(initial=0.0)), 0.0)
        finite = [np.abs(b[np.abs(b) < 1e19]).max(initial=0.0) for b in bounds]  # Ipopt's inf
        return over / (1.0 + float(max(finite)))

    return finish("ipopt", sol, violation=violation,
                  start=np.broadcast_to(np.asarray(x0, float).ravel(), sol.x.shape))


register(Backend(name="ipopt", kind="nlp", cones=frozenset(), available=_available,
                 solve=solve, description="Ipopt interior-point NLP solver via CasADi"))
