"""OSQP (operator splitting; quadratic programs with linear constraints).

Two entry points:

- the registry adapter :func:`solve` for a :class:`~trajopt.backends.ConicProgram` with
  ``zero`` and ``nonneg`` cones only (``A x + s = b``: a zero-cone row is ``A x = b``, a
  nonnegative row ``A x <= b``);
- the session capability (:class:`OSQPSession`, opened with
  :func:`trajopt.backends.open_session`) for programs solved every step of a run: OSQP's
  own form ``min 1/2 x^T P x + q^T x  s.t.  l <= A x <= u``, set up once and then, while
  the sparsity pattern of ``A`` stays the same, updated in place (``update``: no new
  setup) and warm-started from the previous solution.
"""

from __future__ import annotations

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
    installed,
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


class OSQPSession:
    """One OSQP solver kept across the steps of a run: the registry's session capability
    (:class:`trajopt.backends.QPSession`, opened with
    :func:`trajopt.backends.open_session`, whose docstring states the contract).

    :meth:`setup`, :meth:`update` and :meth:`warm_start` only record what the next
    :meth:`solve` does: the set-up (a factorisation) runs there, in the interruptible
    worker with the solve. :meth:`solve_qp` sets the solver up on the first call and
    whenever the sparsity pattern of ``A`` (or ``P``) changes; otherwise it only updates
    the values (``q``, ``l``, ``u``, the entries of ``P`` and ``A``) and warm-starts from
    ``x0`` (or, OSQP's own warm start, the last solution). With ``keep_unconverged`` the
    last iterate of a solve that ran out of iterations is returned too (for callers that
    repair the point themselves, such as :mod:`trajopt.safety.positions`).
    """

    def __init__(self, settings: dict[str, Any] | None = None,
                 keep_unconverged: bool = False) -> None:
        self.settings = {**DEFAULT_SETTINGS, **(settings or {})}
        self.keep_unconverged = keep_unconverged
        self._solver: Any = None
        self._key: tuple | None = None  #: sparsity pattern of the set-up solver
        self._fresh = False  #: a set-up is pending (the next solve factorises)
        self._pending: dict[str, np.ndarray] = {}  #: values for the next solve's update
        self._warm: tuple[np.ndarray | None, np.ndarray | None] | None = None
        self._P: sp.csc_matrix | None = None  #: the current program (upper P)
        self._q = self._l = self._u = np.zeros(0)
        self._A: sp.csc_matrix | None = None
        self.program: ConicProgram | None = None  #: set by :func:`solve` for vetting
        self.setups = 0  #: solver set-ups (factorisations of a new sparsity pattern)
        self.updates = 0  #: solves that only updated the values of the last set-up
        self.iterations = 0  #: OSQP iterations over every solve
        self.last_y: np.ndarray | None = None

    @staticmethod
    def _pattern(P: sp.csc_matrix, A: sp.csc_matrix) -> tuple:
        return (P.shape, A.shape, P.indptr.tobytes(), P.indices.tobytes(),
                A.indptr.tobytes(), A.indices.tobytes())

    def setup(self, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, l: np.ndarray,
              u: np.ndarray) -> None:
        """A new program (the next :meth:`solve` sets OSQP up, a new factorisation)."""
        self._P, self._q, self._A, self._l, self._u = upper_triangle(P), q, A, l, u
        self._fresh, self._pending, self._warm = True, {}, None

    def update(self, q: np.ndarray | None = None, l: np.ndarray | None = None,
               u: np.ndarray | None = None, Px: np.ndarray | None = None,
               Ax: np.ndarray | None = None) -> None:
        """New values of the program set up last (same sparsity pattern; ``Px`` and
        ``Ax`` are the stored entries of ``P``'s upper triangle and of ``A``)."""
        if self._P is None or self._A is None:
            raise RuntimeError("OSQP session: update() before setup()")
        if Px is not None:
            self._P = sp.csc_matrix((Px, self._P.indices, self._P.indptr), self._P.shape)
        if Ax is not None:
            self._A = sp.csc_matrix((Ax, self._A.indices, self._A.indptr), self._A.shape)
        self._q = self._q if q is None else q
        self._l = self._l if l is None else l
        self._u = self._u if u is None else u
        if not self._fresh:  # a pending set-up takes the new values as they are
            given = {"q": q, "l": l, "u": u, "Px": Px, "Ax": Ax}
            self._pending.update({k: v for k, v in given.items() if v is not None})

    def warm_start(self, x: np.ndarray | None = None, y: np.ndarray | None = None) -> None:
        """Start the next solve from ``x`` and the multipliers ``y`` of the rows of ``A``
        (OSQP's sign: negative on an active lower bound)."""
        self._warm = (None if x is None else np.asarray(x, float),
                      None if y is None else np.asarray(y, float))

    def solve_qp(self, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, l: np.ndarray,
                 u: np.ndarray, x0: np.ndarray | None = None, y0: np.ndarray | None = None,
                 vet: tuple[np.ndarray, np.ndarray] | None = None) -> Solution:
        """Set up (a new sparsity pattern) or update (the same one), warm-start from
        ``x0`` / ``y0`` when given, and :meth:`solve`."""
        Pu = upper_triangle(P)
        if self._solver is None or self._pattern(Pu, A) != self._key:
            self.setup(Pu, q, A, l, u)
        else:  # update(q, l, u, Px, Ax) without rebuilding the matrices it is given
            self._P, self._q, self._A, self._l, self._u = Pu, q, A, l, u
            self._pending = {"q": q, "l": l, "u": u, "Px": Pu.data, "Ax": A.data}
        if x0 is not None or y0 is not None:
            self.warm_start(x0, y0)
        return self.solve(vet)

    def solve(self, vet: tuple[np.ndarray, np.ndarray] | None = None) -> Solution:
        """Solve the current program and return the status and point (None unless the
        status is ok, or with ``keep_unconverged`` ran out of iterations), vetted and
        counted by :func:`~trajopt.backends.finish`; :attr:`last_y` holds the answer's
        multipliers (None when it has no point). ``vet``: the bounds ``(l, u)`` an
        inaccurate answer must meet to be used (default the program's own), for a caller
        whose program asks for more than it needs (the safety layer's clearance buffer)."""
        import osqp

        P, q, A, l, u = self._P, self._q, self._A, self._l, self._u
        if P is None or A is None:
            raise RuntimeError("OSQP session: solve() before setup()")
        fresh, pending, warm = self._fresh, self._pending, self._warm
        cap = time_capped(self.settings.get("time_limit") or None)

        def setup_and_solve() -> Any:  # a setup factorises: in the worker thread too
            if fresh:
                self._solver = osqp.OSQP(algebra="builtin")  # no failed imports of others
                setup(self._solver, P, q, A, l, u, self.settings)
            elif pending:
                self._solver.update(**pending)
            if warm is not None:
                self._solver.warm_start(x=warm[0], y=warm[1])
            if cap is not None:
                self._solver.update_settings(time_limit=cap)
            return self._solver.solve(raise_error=False)

        if fresh:
            self._solver, self._key = None, None  # a setup that does not finish leaves none
        res = deadline.run_interruptible(setup_and_solve, A.nnz + P.nnz)
        self._fresh, self._pending, self._warm = False, {}, None
        if fresh:
            self._key = self._pattern(P, A)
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
            sol = finish_conic("osqp", self.program, sol)
        else:
            lv, uv = (l, u) if vet is None else vet

            def violation(z: np.ndarray) -> float:
                Az = A @ z
                v = np.maximum(np.maximum(lv - Az, Az - uv), 0.0)
                finite = np.concatenate([np.abs(lv[np.isfinite(lv)]),
                                         np.abs(uv[np.isfinite(uv)])])
                return float(v.max(initial=0.0)) / (1.0 + float(finite.max(initial=0.0)))

            sol = finish("osqp", sol, violation=violation)
        if sol.x is None:  # vetting dropped the point: its multipliers go with it
            self.last_y = None
        return sol


def open_session(settings: dict[str, Any], keep_unconverged: bool) -> OSQPSession:
    """The registry's session capability (:func:`trajopt.backends.open_session`)."""
    return OSQPSession(settings, keep_unconverged)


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
    session = OSQPSession(options)
    session.program = program
    return session.solve_qp(program.P, program.q, program.A, lo_b, hi_b)


register(Backend(name="osqp", kind="conic", cones=frozenset({"zero", "nonneg"}),
                 available=installed("osqp"), solve=solve, session=open_session,
                 description="OSQP operator-splitting QP solver (linear constraints)"))
