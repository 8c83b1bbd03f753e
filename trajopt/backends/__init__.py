"""Solver backends: thin adapters behind one interface, in a registry keyed by name.

One interface for every kind (:class:`Backend`): ``solve(program, options) -> Solution``.
Conic backends (``kind = "conic"``) solve a :class:`ConicProgram` (the standard form
below) and declare which cones they accept; NLP backends (``kind = "nlp"``) solve an
:class:`NLPProgram` through CasADi's ``nlpsol`` (the generic adapter
:mod:`trajopt.backends.nlpsol`: one registration per plugin, ``ipopt`` and ``sqpmethod``
here), and also ``build`` a solver once for programs re-solved from new starts and
parameters. A backend may also declare the *session* capability (:class:`QPSession`,
opened with :func:`open_session`): one QP ``min 1/2 x^T P x + q^T x  s.t.  l <= A x <= u``
kept across the solves of a run, set up once, updated in place and warm-started (OSQP
has it; the per-step safety layer and the sphere SCP use it). Every answer is one
:class:`Solution`, every solver status maps into :class:`SolveStatus`, and a planner
turns a status into its outcome with :func:`trajopt.planners.outcome_of`. Each adapter
lives in its own module of this package (``trajopt/backends/<name>.py``) and declares
itself with :func:`register`; the registry (:class:`trajopt.core.plugins.Registry`)
imports the package's modules on first use, so adding a backend needs no edit here.
Every solver call of trajopt goes through the registry (:func:`get_backend`,
:func:`open_session`): no module outside this package imports a solver package or an
adapter module (tests/test_architecture.py).

Every adapter ends each solve with :func:`finish`, the one place where answers are vetted
and counted: a point holding NaN or inf becomes an ``error``; an ``inaccurate`` point
(Clarabel ``AlmostSolved``/``InsufficientProgress``, Ipopt ``Solved_To_Acceptable_Level``/
``Search_Direction_Becomes_Too_Small``, OSQP/SCS "inaccurate") is used only if it
satisfies the program's constraints to :data:`INACCURATE_TOL` (else it is an ``error``);
the outcome is counted in the running solve (:func:`trajopt.core.deadline.record`, the summary's
``solver_calls``/``solver_failures``/``solver_inaccurate``); and the solve stops there after a
Ctrl-C or when its time limit stopped the solver (:func:`trajopt.core.deadline.check`). Faults
can be injected per backend with :func:`inject` (tests: every planner's handling of a
failed, inaccurate or NaN answer).

Standard conic form (Clarabel's)::

    minimise    1/2 x^T P x + q^T x
    subject to  A x + s = b,   s in K = K_1 x K_2 x ...

Cones, in the order of the rows of ``A``: ``("zero", m)`` (s = 0), ``("nonneg", m)``
(s >= 0), ``("soc", m)`` (s_0 >= ||s_1..m-1||) and ``("psd", n)`` (the n x n symmetric
matrix whose svec is s is positive semidefinite). ``svec`` (see :func:`svec`) stacks the
upper triangle column by column with off-diagonal entries scaled by sqrt(2).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np
import scipy.sparse as sp

from trajopt.core import deadline
from trajopt.core.errors import SolverNotFound
from trajopt.core.plugins import Registry


class SolveStatus(StrEnum):
    """Solver outcomes, mapped from every backend's own codes."""

    OPTIMAL = "optimal"
    INACCURATE = "inaccurate"  #: solved to reduced accuracy; the point is usable
    INFEASIBLE = "infeasible"
    UNBOUNDED = "unbounded"
    MAX_ITER = "max_iter"
    ERROR = "error"

    @property
    def ok(self) -> bool:
        """True when the returned point can be used."""
        return self in (SolveStatus.OPTIMAL, SolveStatus.INACCURATE)


CONE_KINDS = ("zero", "nonneg", "soc", "psd")


def cone_rows(kind: str, size: int) -> int:
    """Rows of ``A`` a cone takes: ``size``, or ``n(n+1)/2`` for a PSD cone of order n."""
    return size * (size + 1) // 2 if kind == "psd" else size


@dataclass
class ConicProgram:
    """A convex program in the standard form of the module docstring.

    Attributes
    ----------
    P
        Shape (n, n), positive semidefinite (upper triangle is used by some solvers;
        give the full symmetric matrix), or None for a linear objective.
    q
        Shape (n,).
    A
        Shape (m, n), sparse or dense.
    b
        Shape (m,).
    cones
        ``[(kind, size), ...]`` covering the m rows in order.
    """

    q: np.ndarray
    A: Any
    b: np.ndarray
    cones: list[tuple[str, int]]
    P: Any = None

    def __post_init__(self) -> None:
        self.q = np.asarray(self.q, float).ravel()
        self.b = np.asarray(self.b, float).ravel()
        self.A = _as_csc(self.A)
        n = self.q.size
        self.P = sp.csc_matrix((n, n)) if self.P is None else _as_csc(self.P)
        rows = sum(cone_rows(k, s) for k, s in self.cones)
        for k, _ in self.cones:
            if k not in CONE_KINDS:
                raise ValueError(f"unknown cone '{k}'; known: {', '.join(CONE_KINDS)}")
        if self.A.shape != (rows, n) or self.b.size != rows:
            raise ValueError(f"A is {self.A.shape}, b has {self.b.size} rows; the cones "
                             f"need {rows} rows and q gives {n} variables")

    @property
    def cone_kinds(self) -> set[str]:
        """The kinds of cone used."""
        return {k for k, _ in self.cones}


def _as_csc(M: Any) -> sp.csc_matrix:
    """``M`` as a float64 ``csc_matrix``; one that already is one is kept as it is (the
    conversion would only wrap the same arrays again)."""
    if type(M) is sp.csc_matrix and M.dtype == np.float64:
        return M
    return sp.csc_matrix(M, dtype=float)


def csc_from_dense(A: np.ndarray) -> sp.csc_matrix:
    """``scipy.sparse.csc_matrix(A)`` for a dense 2-D float array: the same stored entries
    (exact zeros dropped), in the same order, found with one ``np.nonzero`` instead of
    scipy's general-purpose conversion. For programs assembled densely each step (a
    few dozen rows): ~5x faster than ``csc_matrix(A)`` and far faster than stacking sparse
    blocks."""
    A = np.asarray(A, float)
    cols, rows = np.nonzero(A.T)  # column-major: sorted by column, then row
    indptr = np.zeros(A.shape[1] + 1, dtype=np.int32)
    np.cumsum(np.bincount(cols, minlength=A.shape[1]), out=indptr[1:])
    return sp.csc_matrix((A.T[cols, rows], rows.astype(np.int32), indptr), shape=A.shape)


def upper_triangle(P: sp.csc_matrix) -> sp.csc_matrix:
    """The upper triangle (diagonal included) of a CSC matrix, as ``scipy.sparse.triu(P,
    format="csc")`` gives it (same entries, same order, explicit zeros kept), but found
    by masking the stored entries: ~20x faster for the small programs solved per step.
    ``P`` itself is returned when it is already upper triangular."""
    if not (isinstance(P, sp.csc_matrix) and P.has_canonical_format):
        return sp.triu(P, format="csc")
    n = P.shape[1]
    cols = np.repeat(np.arange(n, dtype=P.indices.dtype), np.diff(P.indptr))
    keep = P.indices <= cols
    if keep.all():
        return P
    indptr = np.zeros(n + 1, dtype=P.indptr.dtype)
    np.cumsum(np.bincount(cols[keep], minlength=n), out=indptr[1:])
    return sp.csc_matrix((P.data[keep], P.indices[keep], indptr), shape=P.shape)


@dataclass
class Solution:
    """What every backend returns, conic and NLP alike.

    Attributes
    ----------
    status
        The solver's status in the common vocabulary.
    x
        Primal point (n,). A conic answer that is not ``ok`` carries None; an NLP answer
        always carries a point (the last iterate, or the start when it was not finite).
    objective
        Objective value at ``x`` (None when there is no usable point).
    iterations, solve_time_s
        The solver's iterations and its solve time (s; wall clock for NLPs).
    raw_status
        The solver's own status string.
    info
        The solver's raw statistics (scalars only for NLPs).
    solver
        Name of the backend that answered (set by :func:`finish`).
    g, lam_g
        NLPs: constraint values g(x) and their multipliers (None for conic answers).
    """

    status: SolveStatus
    x: np.ndarray | None
    objective: float | None = None
    iterations: int | None = None
    solve_time_s: float | None = None
    raw_status: str = ""
    info: dict[str, Any] = field(default_factory=dict)
    solver: str = ""
    g: np.ndarray | None = None
    lam_g: np.ndarray | None = None


@dataclass
class NLPProgram:
    """A nonlinear program for an NLP backend: ``nlp = {"x", "f", "g", "p"}`` CasADi
    expressions (``g`` and ``p`` optional) and the numbers of one solve: the start ``x0``,
    the bounds ``lbx <= x <= ubx`` and ``lbg <= g(x) <= ubg`` (scalars broadcast) and the
    parameter values ``p`` (None when ``nlp`` has no ``"p"``)."""

    nlp: dict[str, Any]
    x0: Any
    lbx: Any = -np.inf
    ubx: Any = np.inf
    lbg: Any = -np.inf
    ubg: Any = np.inf
    p: Any = None

    def bounds(self) -> dict[str, Any]:
        """The keyword arguments of one solve (``x0``, bounds, ``p``)."""
        return {"x0": self.x0, "lbx": self.lbx, "ubx": self.ubx, "lbg": self.lbg,
                "ubg": self.ubg, "p": self.p}


@dataclass(frozen=True)
class Backend:
    """A registered solver adapter; every kind has the one call
    ``solve(program, options) -> Solution``.

    ``kind`` is ``"conic"`` (``program`` is a :class:`ConicProgram`) or ``"nlp"``
    (``program`` is an :class:`NLPProgram`). ``cones`` lists the cone kinds a conic
    backend accepts. ``available()`` says whether the solver is installed here.
    ``build(nlp, options)`` (NLP backends) returns a solver built once for the
    expressions ``nlp``, whose ``solve(x0=..., lbx=..., ubx=..., lbg=..., ubg=..., p=...)
    -> Solution`` is then called as often as needed (building costs about a solve on the
    big programs); ``solve(NLPProgram(nlp, ...), options)`` is ``build`` then one solve.
    Options of NLP backends: see :mod:`trajopt.backends.nlpsol` (the solver-neutral
    ``max_iter``, ``tol``, ``max_wall_s``, plus keys prefixed by a backend's name, which
    only that backend reads).
    """

    name: str
    kind: str
    cones: frozenset[str]
    available: Callable[[], bool]
    solve: Callable[[Any, dict[str, Any]], Solution]
    description: str = ""
    build: Callable[[dict[str, Any], dict[str, Any]], Any] | None = None
    #: The session capability (conic backends): ``session(settings, keep_unconverged)``
    #: opens a :class:`QPSession`; None when the backend has none.
    session: Callable[[dict[str, Any], bool], QPSession] | None = None


class QPSession(Protocol):
    """One QP kept across the solves of a run (the *session* capability of a backend,
    opened with :func:`open_session`).

    The program is ``min 1/2 x^T P x + q^T x  s.t.  l <= A x <= u`` (the solver's own
    units; ``P`` and ``A`` CSC matrices in canonical form, ``P`` symmetric or its upper
    triangle; ``-inf``/``inf`` bounds for missing ones). The primitives:

    - ``setup(P, q, A, l, u)``: a new program (a new factorisation at the next solve);
    - ``update(q=, l=, u=, Px=, Ax=)``: new values of the same sparsity pattern (``Px``,
      ``Ax``: the stored entries of ``P``'s upper triangle and of ``A``, in CSC order);
    - ``warm_start(x=, y=)``: the start of the next solve (primal point and the
      multipliers of the rows of ``A``);
    - ``solve(vet=None) -> Solution``: solve, interruptible (Ctrl-C, time limit) and
      through :func:`finish` like every answer of the registry (vetted, counted,
      fault-injectable under the backend's name). ``vet``: the bounds ``(l, u)`` an
      inaccurate answer must meet to be used (default the program's own).

    and ``solve_qp(P, q, A, l, u, x0=None, y0=None, vet=None) -> Solution``, the step of
    a run: ``setup`` when the sparsity pattern differs from the last one, else ``update``
    of every value, then ``warm_start`` from ``x0``/``y0`` when given, then ``solve``.
    With ``keep_unconverged`` (at opening) a solve that ran out of iterations keeps its
    last finite iterate (for callers that repair or check the point themselves). The
    counters ``setups``, ``updates`` and ``iterations`` add up over the session;
    ``last_y`` holds the last answer's multipliers (None when it has no point).
    """

    setups: int
    updates: int
    iterations: int
    last_y: np.ndarray | None

    def setup(self, P: Any, q: np.ndarray, A: Any, l: np.ndarray, u: np.ndarray) -> None:
        """Set up a new program (factorised at the next :meth:`solve`)."""

    def update(self, q: np.ndarray | None = None, l: np.ndarray | None = None,
               u: np.ndarray | None = None, Px: np.ndarray | None = None,
               Ax: np.ndarray | None = None) -> None:
        """New values of the program set up last (same sparsity pattern)."""

    def warm_start(self, x: np.ndarray | None = None, y: np.ndarray | None = None) -> None:
        """Start the next solve from the primal point ``x`` and the row multipliers ``y``."""

    def solve(self, vet: tuple[np.ndarray, np.ndarray] | None = None) -> Solution:
        """Solve the current program (see the class docstring)."""

    def solve_qp(self, P: Any, q: np.ndarray, A: Any, l: np.ndarray, u: np.ndarray,
                 x0: np.ndarray | None = None, y0: np.ndarray | None = None,
                 vet: tuple[np.ndarray, np.ndarray] | None = None) -> Solution:
        """Set up or update, warm-start, solve (see the class docstring)."""


#: Every backend, by name: each adapter module of this package joins it with
#: :func:`register` (found by the one scan of :class:`~trajopt.core.plugins.Registry`).
_REGISTRY: Registry[Backend] = Registry("solver backend", __name__)
_AVAILABLE: dict[str, bool] = {}  #: ``available()`` of each backend, asked once per process


def installed(package: str) -> Callable[[], bool]:
    """A :attr:`Backend.available` for an adapter whose solver is the Python package
    ``package``: whether it can be imported here (found, not imported)."""
    import importlib.util

    def available() -> bool:
        return importlib.util.find_spec(package) is not None

    return available


def _available(b: Backend) -> bool:
    """``b.available()``, cached: whether a solver is installed does not change while
    trajopt runs, and finding out costs tens of microseconds per ask (the per-step
    planners resolve their backend for every small program)."""
    ok = _AVAILABLE.get(b.name)
    if ok is None:
        ok = _AVAILABLE[b.name] = bool(b.available())
    return ok


def register(backend: Backend) -> Backend:
    """Add a backend to the registry (called by the adapter modules)."""
    _AVAILABLE.pop(backend.name, None)
    return _REGISTRY.add(backend)


def backends(kind: str | None = None, cones: Sequence[str] = (), available_only: bool = True,
             session: bool = False) -> list[Backend]:
    """Registered backends of ``kind`` accepting all of ``cones`` (and with the session
    capability when ``session``), sorted by name."""
    out = [b for b in _REGISTRY.values() if (kind is None or b.kind == kind)
           and set(cones) <= b.cones and (not available_only or _available(b))
           and (not session or b.session is not None)]
    return sorted(out, key=lambda b: b.name)


def get_backend(name: str, *, kind: str | None = None, cones: Sequence[str] = (),
                session: bool = False) -> Backend:
    """The backend ``name``; raises :class:`SolverNotFound` listing what is available
    when it is unknown, not installed, of another kind, lacks a needed cone, or (with
    ``session``) has no session capability (:class:`QPSession`)."""
    b = _REGISTRY.get(name)
    missing = set(cones) - b.cones if b is not None else set()
    no_session = session and b is not None and b.session is None
    if b is not None and _available(b) and not (kind and b.kind != kind) and not missing \
            and not no_session:
        return b  # the common case: no need to list the alternatives
    names = ", ".join(x.name for x in backends(kind, cones, session=session)) or "none"
    need = f" {kind}" if kind else ""
    if b is None:
        raise SolverNotFound(f"unknown solver '{name}'; available{need} solvers: {names}")
    if not _available(b):
        raise SolverNotFound(f"solver '{name}' is not installed here; available{need} "
                             f"solvers: {names}")
    if kind and b.kind != kind:
        raise SolverNotFound(f"solver '{name}' is a {b.kind} solver, a {kind} solver is "
                             f"needed; available: {names}")
    if no_session:
        raise SolverNotFound(f"solver '{name}' has no QP session (set up once, updated in "
                             f"place, warm-started); solvers that have one: {names}")
    raise SolverNotFound(f"solver '{name}' does not accept {', '.join(sorted(missing))} "
                         f"cones; solvers that do: {names}")


def solve_conic(program: ConicProgram, solver: str, options: dict[str, Any] | None = None
                ) -> Solution:
    """Solve ``program`` with the conic backend ``solver``."""
    b = get_backend(solver, kind="conic", cones=sorted(program.cone_kinds))
    return b.solve(program, options or {})


def open_session(name: str, settings: dict[str, Any] | None = None, *,
                 keep_unconverged: bool = False) -> QPSession:
    """A new :class:`QPSession` of the backend ``name`` (``settings``: the solver's own,
    over the backend's defaults); raises :class:`SolverNotFound` when ``name`` has no
    session capability, listing those that have one."""
    opener = get_backend(name, kind="conic", session=True).session
    return opener(dict(settings or {}), keep_unconverged)  # type: ignore[misc]


def solve_nlp(program: NLPProgram, solver: str = "ipopt",
              options: dict[str, Any] | None = None) -> Solution:
    """Solve ``program`` once with the NLP backend ``solver`` (options: see
    :mod:`trajopt.backends.nlpsol`)."""
    return get_backend(solver, kind="nlp").solve(program, options or {})


# -- svec / smat for PSD cones ----------------------------------------------------------
def svec_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the upper triangle of an n x n matrix, column by column."""
    rows, cols = [], []
    for j in range(n):
        for i in range(j + 1):
            rows.append(i)
            cols.append(j)
    return np.array(rows), np.array(cols)


def svec(S: np.ndarray) -> np.ndarray:
    """Scaled vectorisation of a symmetric matrix: upper triangle by columns,
    off-diagonal entries times sqrt(2), so that ``svec(X) @ svec(Y) = trace(X Y)``."""
    S = np.asarray(S, float)
    r, c = svec_indices(S.shape[0])
    return S[r, c] * np.where(r == c, 1.0, np.sqrt(2.0))


def smat(v: np.ndarray) -> np.ndarray:
    """Inverse of :func:`svec`."""
    v = np.asarray(v, float)
    n = int(round((np.sqrt(8 * v.size + 1) - 1) / 2))
    r, c = svec_indices(n)
    S = np.zeros((n, n))
    vals = v / np.where(r == c, 1.0, np.sqrt(2.0))
    S[r, c] = vals
    S[c, r] = vals
    return S


def svec_operator(terms: Sequence[tuple[np.ndarray, int]], n_vars: int, n: int
                  ) -> np.ndarray:
    """Rows ``svec(sum_k x[idx_k] * M_k)`` as a dense (n(n+1)/2, n_vars) matrix.

    ``terms`` pairs a symmetric n x n matrix ``M_k`` with the index of the variable that
    multiplies it; useful to write an LMI ``F0 + sum x_k F_k >= 0`` in standard form as
    ``-sum x_k svec(F_k) + s = svec(F0)``, s in the PSD cone.
    """
    out = np.zeros((n * (n + 1) // 2, n_vars))
    for M, k in terms:
        out[:, k] += svec(M)
    return out


# -- vetting, counting and fault injection of every answer -------------------------------
#: Largest constraint violation (relative to 1 + the largest right-hand side) an
#: ``inaccurate`` answer may have and still be used; above it, it is an ``error``.
INACCURATE_TOL = 1e-6


@dataclass
class Fault:
    """A fault injected into the answers of one backend (see :func:`inject`).

    ``status`` replaces the status of the affected answers (a status that is not ``ok``
    drops the point); ``nan`` fills the point with NaN instead. Answers are affected from
    call ``start`` on (0-based, counted from the injection), then every ``every``-th
    one, at most ``limit`` of them (None: no limit). ``calls`` and ``hits`` count what was
    seen and changed."""

    status: SolveStatus | None = None
    nan: bool = False
    raw_status: str = "injected"
    start: int = 0
    every: int = 1
    limit: int | None = None
    calls: int = 0
    hits: int = 0

    def applies(self) -> bool:
        """Whether the current call is affected (advances the call counter)."""
        i = self.calls
        self.calls += 1
        hit = i >= self.start and (i - self.start) % max(1, self.every) == 0 and (
            self.limit is None or self.hits < self.limit)
        self.hits += hit
        return hit


_FAULTS: dict[str, Fault] = {}


@contextlib.contextmanager
def inject(name: str, status: SolveStatus | str | None = SolveStatus.ERROR, *,
           nan: bool = False, raw_status: str = "injected", start: int = 0, every: int = 1,
           limit: int | None = None) -> Iterator[Fault]:
    """Inject a fault into every answer of backend ``name`` while the block runs (for
    tests: it acts in :func:`finish`, so it reaches every way a planner calls the backend,
    the registry, a :class:`QPSession` and the Ipopt builder alike).

    >>> with inject("clarabel", SolveStatus.ERROR) as f:   # every Clarabel call fails
    ...     result = trajopt.solve(problem, "relax", solver="clarabel")
    """
    f = Fault(status=None if status is None else SolveStatus(status), nan=nan,
              raw_status=raw_status, start=start, every=every, limit=limit)
    previous = _FAULTS.get(name)
    _FAULTS[name] = f
    try:
        yield f
    finally:
        if previous is None:
            _FAULTS.pop(name, None)
        else:
            _FAULTS[name] = previous


def _violation(program: ConicProgram, x: np.ndarray) -> float:
    """Largest violation of ``A x + s = b, s in K`` by ``x`` (s = b - A x), relative to
    1 + max |b|."""
    s = program.b - program.A @ x
    worst, r = 0.0, 0
    for kind, size in program.cones:
        rows = cone_rows(kind, size)
        v = s[r:r + rows]
        r += rows
        if not v.size:
            continue
        if kind == "zero":
            worst = max(worst, float(np.abs(v).max()))
        elif kind == "nonneg":
            worst = max(worst, float(max(0.0, -v.min())))
        elif kind == "soc":
            worst = max(worst, float(max(0.0, np.linalg.norm(v[1:]) - v[0])))
        else:
            worst = max(worst, float(max(0.0, -np.linalg.eigvalsh(smat(v)).min())))
    return worst / (1.0 + float(np.abs(program.b).max(initial=0.0)))


def finish(name: str, sol: Any, *, violation: Callable[[np.ndarray], float] | None = None,
           start: np.ndarray | None = None) -> Any:
    """The last step of every solve of backend ``name`` (see the module docstring).

    ``sol`` is the backend's :class:`Solution`; ``violation(x)`` measures how far a
    point is from feasible (relative, see :data:`INACCURATE_TOL`), for vetting
    ``inaccurate`` answers; ``start`` (NLPs, whose answer always carries a point)
    replaces a non-finite point, so that a planner that keeps the point of a failed
    solve keeps a finite one. Returns ``sol``, changed in place: injected fault applied,
    a non-finite point made an ``error``, an inaccurate point that violates the
    constraints made an ``error``; then counted. Raises :class:`KeyboardInterrupt` after
    a Ctrl-C and :class:`~trajopt.core.deadline.TimeLimitReached` when the time limit
    stopped the solver (an answer that is ``ok`` is returned even at the limit). A conic
    answer (no ``start``) that is not ``ok`` loses its point."""
    conic = start is None
    sol.solver = sol.solver or name
    fault = _FAULTS.get(name)
    if fault is not None and fault.applies():
        if fault.nan and sol.x is not None:
            sol.x = np.full_like(np.asarray(sol.x, float), np.nan)
        if fault.status is not None:
            sol.status = fault.status
            sol.raw_status = fault.raw_status
            if conic and not sol.status.ok:
                sol.x, sol.objective = None, None
    x = None if sol.x is None else np.asarray(sol.x, float)
    if x is not None and not np.isfinite(x).all():
        sol.status = SolveStatus.ERROR
        sol.raw_status = f"{sol.raw_status} (non-finite point)"
        if conic:
            sol.x, sol.objective = None, None
        elif start is not None:
            sol.x = np.array(start, float).ravel()
    elif sol.status == SolveStatus.INACCURATE and x is not None and violation is not None:
        v = violation(x)
        if not v <= INACCURATE_TOL:
            sol.status = SolveStatus.ERROR
            sol.raw_status = f"{sol.raw_status} (violates the constraints by {v:.1e})"
            if conic:
                sol.x, sol.objective = None, None
    deadline.record(name, sol.status)
    deadline.note_native_interrupt(sol.raw_status)  # OSQP / SCS caught the Ctrl-C
    if deadline.interrupted():
        raise KeyboardInterrupt
    if not sol.status.ok:
        d = deadline.current()
        if d is not None and d.expired():
            raise deadline.TimeLimitReached(d.message())
    return sol


def finish_conic(name: str, program: ConicProgram, sol: Solution) -> Solution:
    """:func:`finish` for a conic answer to ``program``."""
    return finish(name, sol, violation=lambda x: _violation(program, x))


def time_capped(seconds: float | None) -> float | None:
    """``seconds`` (a solver's own time limit, None: none) capped at the time left to the
    running solve (:func:`trajopt.core.deadline.remaining`); None when neither limits it."""
    left = deadline.remaining()
    if not np.isfinite(left):
        return seconds
    left = max(left, 1e-3)
    return left if seconds is None else min(seconds, left)
