"""OSQP (operator splitting; quadratic programs with linear constraints).

Two entry points:

- the registry adapter :func:`solve` for a :class:`~trajopt.backends.ConicProgram` with
  ``zero`` and ``nonneg`` cones only (``A x + s = b``: a zero-cone row is ``A x = b``, a
  nonnegative row ``A x <= b``);
- :class:`QPSession` for programs solved every step of a run: OSQP's own form
  ``min 1/2 x^T P x + q^T x  s.t.  l <= A x <= u``, set up once and then, while the
  sparsity pattern of ``A`` stays the same, updated in place (``update``: no new setup)
  and warm-started from the previous solution.
"""

from __future__ import annotations

import importlib.util
from typing import Any

import numpy as np
import scipy.sparse as sp

from trajopt.backends import (
    Backend,
    ConicProgram,
    Solution,
    SolveStatus,
    finish,
    finish_conic,
    register,
    time_capped,
    upper_triangle,
)
from trajopt.core import deadline

_STATUS = {
    "solved": SolveStatus.OPTIMAL,
    "solved inaccurate": SolveStatus.INACCURATE,
    "primal infeasible": SolveStatus.INFEASIBLE,
    "primal infeasible inaccurate": SolveStatus.INFEASIBLE,
    "dual infeasible": SolveStatus.UNBOUNDED,
    "dual infeasible inaccurate": SolveStatus.UNBOUNDED,
    "maximum iterations reached": SolveStatus.MAX_ITER,
    "run time limit reached": SolveStatus.MAX_ITER,
}

#: Settings of every solve unless the caller overrides them.
DEFAULT_SETTINGS: dict[str, Any] = {"verbose": False, "eps_abs": 1e-6, "eps_rel": 1e-6,
                                    "polishing": False, "max_iter": 4000}


def _available() -> bool:
    return importlib.util.find_spec("osqp") is not None


def status_of(raw: str) -> SolveStatus:
    """Our :class:`SolveStatus` for OSQP's status string."""
    return _STATUS.get(str(raw).lower(), SolveStatus.ERROR)


def can_set_up_once(solver: Any) -> bool:
    """Whether this osqp binding has the parts :func:`setup` uses to factorise once (osqp
    1.0.0 lacks ``raises_error``; :func:`setup` then calls osqp's own ``setup``)."""
    ext = getattr(solver, "ext", None)
    needed = ("CSC", "OSQPSolver", "OSQPSettings", "osqp_set_default_settings")
    return ext is not None and all(hasattr(ext, k) for k in needed) and all(
        hasattr(solver, k) for k in ("_dtype", "update_settings", "raises_error", "constant"))


def setup(solver: Any, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, l: np.ndarray,
          u: np.ndarray, settings: dict[str, Any]) -> None:
    """``solver.setup(P, q, A, l, u, **settings)`` for an ``osqp.OSQP`` ``solver`` and
    canonical CSC matrices (``P`` upper triangular), with one factorisation instead of
    two: osqp 1.0-1.1's ``setup`` factorises the KKT matrix with ``settings["rho"]`` and
    then, when ``rho`` is among the settings, calls ``update_rho`` with the same value,
    which factorises it again (a sixth of the crowd method's time per step). Falls back
    to ``solver.setup`` when the binding does not have the parts this uses."""
    if "rho" not in settings or not can_set_up_once(solver):
        solver.setup(P, q, A, l, u, **settings)
        return
    ext = solver.ext
    dtype = solver._dtype
    big = float(solver.constant("OSQP_INFTY"))
    m, n = A.shape
    solver.m, solver.n = m, n
    if isinstance(getattr(solver, "_derivative_cache", None), dict):  # update() keeps it
        solver._derivative_cache.update({"P": P, "q": q, "A": A, "l": l, "u": u})
    solver.settings = ext.OSQPSettings()
    ext.osqp_set_default_settings(solver.settings)
    solver.update_settings(**settings)  # no solver yet: rho is a setting, not an update
    solver._solver = solver.raises_error(
        ext.OSQPSolver, ext.CSC(P if P.dtype == dtype else P.astype(dtype)), np.asarray(q, dtype),
        ext.CSC(A if A.dtype == dtype else A.astype(dtype)),
        np.maximum(l, -big).astype(dtype), np.minimum(u, big).astype(dtype), m, n,
        solver.settings)


class QPSession:
    """One OSQP solver kept across the steps of a run.

    ``solve(P, q, A, l, u)`` sets the solver up on the first call and whenever the
    sparsity pattern of ``A`` (or ``P``) changes; otherwise it only updates the values
    (``q``, ``l``, ``u``, ``A``'s entries) and warm-starts from ``x0`` (or the last
    solution). ``P`` and ``A`` are CSC matrices in canonical form. With
    ``keep_unconverged`` the last iterate of a solve that ran out of iterations is returned
    too (for callers that repair the point themselves, such as :mod:`trajopt.safety.positions`).
    """

    def __init__(self, settings: dict[str, Any] | None = None,
                 keep_unconverged: bool = False) -> None:
        self.settings = {**DEFAULT_SETTINGS, **(settings or {})}
        self.keep_unconverged = keep_unconverged
        self._solver: Any = None
        self._key: tuple | None = None
        self.program: ConicProgram | None = None  #: set by :func:`solve` for vetting
        self.setups = 0  #: solver set-ups (factorisations of a new sparsity pattern)
        self.updates = 0  #: solves that only updated the values of the last set-up
        self.iterations = 0  #: OSQP iterations over every solve
        self.last_y: np.ndarray | None = None

    def solve(self, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, l: np.ndarray,
              u: np.ndarray, x0: np.ndarray | None = None, y0: np.ndarray | None = None,
              vet: tuple[np.ndarray, np.ndarray] | None = None) -> Solution:
        """Solve and return the status and point (None unless the status is ok), warm
        started from ``x0`` and the multipliers ``y0`` of the rows of ``A`` (OSQP's sign:
        negative on an active lower bound) when given; :attr:`last_y` holds the answer's
        multipliers (None when it has no point). ``vet``: the bounds ``(l, u)`` an
        inaccurate answer must meet to be used (default the program's own), for a caller
        whose program asks for more than it needs (the safety layer's clearance buffer)."""
        import osqp

        P = upper_triangle(P)
        key = (P.shape, A.shape, P.indptr.tobytes(), P.indices.tobytes(),
               A.indptr.tobytes(), A.indices.tobytes())
        fresh = self._solver is None or key != self._key
        cap = time_capped(self.settings.get("time_limit") or None)

        def setup_and_solve() -> Any:  # a setup factorises: in the worker thread too
            if fresh:
                self._solver = osqp.OSQP(algebra="builtin")  # no failed imports of others
                setup(self._solver, P, q, A, l, u, self.settings)
            else:
                self._solver.update(q=q, l=l, u=u, Px=P.data, Ax=A.data)
            if x0 is not None or y0 is not None:
                self._solver.warm_start(x=None if x0 is None else np.asarray(x0, float),
                                        y=None if y0 is None else np.asarray(y0, float))
            if cap is not None:
                self._solver.update_settings(time_limit=cap)
            return self._solver.solve(raise_error=False)

        if fresh:
            self._solver, self._key = None, None  # a setup that does not finish leaves none
        res = deadline.run_interruptible(setup_and_solve, A.nnz + P.nnz)
        if fresh:
            self._key = key
            self.setups += 1
        else:
            self.updates += 1
        status = status_of(res.info.status)
        x = np.array(res.x) if status.ok or (
            self.keep_unconverged and status == SolveStatus.MAX_ITER
            and np.isfinite(res.x).all()) else None
        self.last_y = None if x is None else np.array(res.y)
        self.iterations += int(res.info.iter)
        sol = Solution(status=status, x=x, objective=res.info.obj_val if status.ok
                            else None, iterations=int(res.info.iter),
                            solve_time_s=float(res.info.run_time),
                            raw_status=str(res.info.status))
        if self.program is not None:
            return finish_conic("osqp", self.program, sol)

        lv, uv = (l, u) if vet is None else vet

        def violation(z: np.ndarray) -> float:
            Az = A @ z
            v = np.maximum(np.maximum(lv - Az, Az - uv), 0.0)
            finite = np.concatenate([np.abs(lv[np.isfinite(lv)]),
                                     np.abs(uv[np.isfinite(uv)])])
            return float(v.max(initial=0.0)) / (1.0 + float(finite.max(initial=0.0)))

        return finish("osqp", sol, violation=violation)


def solve(program: ConicProgram, options: dict[str, Any]) -> Solution:
    """Solve a ``zero``/``nonneg`` cone program with OSQP (``options``: OSQP settings)."""
    lo, hi = [], []
    for kind, size in program.cones:
        hi.append(np.zeros(size))
        lo.append(np.zeros(size) if kind == "zero" else np.full(size, -np.inf))
    b = program.b
    # A x + s = b, s = 0 or s >= 0  <=>  b - s = A x:  A x = b or A x <= b
    lo_b = np.concatenate(lo) + b if lo else b
    hi_b = np.concatenate(hi) + b if hi else b
    session = QPSession(options)
    session.program = program
    return session.solve(program.P, program.q, program.A, lo_b, hi_b)


register(Backend(name="osqp", kind="conic", cones=frozenset({"zero", "nonneg"}),
                 available=_available, solve=solve,
                 description="OSQP operator-splitting QP solver (linear constraints)"))
