"""Solver backends: thin adapters behind one interface, in a registry keyed by name.

Conic backends solve a :class:`ConicProgram` (the standard form below) and declare which
cones they accept; NLP backends (``kind = "nlp"``) wrap CasADi's ``nlpsol``. Every
solver status maps into :class:`SolveStatus`. Each adapter lives in its own module of this
package (``trajopt/backends/<name>.py``) and registers itself; modules are imported on
first use, so adding a backend needs no edit here.

Standard conic form (Clarabel's)::

    minimise    1/2 x^T P x + q^T x
    subject to  A x + s = b,   s in K = K_1 x K_2 x ...

Cones, in the order of the rows of ``A``: ``("zero", m)`` (s = 0), ``("nonneg", m)``
(s >= 0), ``("soc", m)`` (s_0 >= ||s_1..m-1||) and ``("psd", n)`` (the n x n symmetric
matrix whose svec is s is positive semidefinite). ``svec`` (see :func:`svec`) stacks the
upper triangle column by column with off-diagonal entries scaled by sqrt(2).
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import SolverNotFound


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
class ConicSolution:
    """What a conic backend returns: status, primal point x (n,), objective, info."""

    status: SolveStatus
    x: np.ndarray | None
    objective: float | None = None
    iterations: int | None = None
    solve_time_s: float | None = None
    raw_status: str = ""
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Backend:
    """A registered solver adapter.

    ``kind`` is ``"conic"`` (``solve(program, options) -> ConicSolution``) or ``"nlp"``
    (``solve`` builds a CasADi nlpsol; see :mod:`trajopt.backends.ipopt`). ``cones``
    lists the cone kinds a conic backend accepts. ``available()`` says whether the
    solver is installed here.
    """

    name: str
    kind: str
    cones: frozenset[str]
    available: Callable[[], bool]
    solve: Callable[..., Any]
    description: str = ""


_REGISTRY: dict[str, Backend] = {}
_LOADED = False
_AVAILABLE: dict[str, bool] = {}  #: ``available()`` of each backend, asked once per process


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
    _REGISTRY[backend.name] = backend
    _AVAILABLE.pop(backend.name, None)
    return backend


def _load_all() -> None:
    global _LOADED
    if not _LOADED:
        for m in pkgutil.iter_modules(__path__):
            if not m.name.startswith("_"):
                importlib.import_module(f"{__name__}.{m.name}")
        _LOADED = True


def backends(kind: str | None = None, cones: Sequence[str] = (), available_only: bool = True
             ) -> list[Backend]:
    """Registered backends of ``kind`` accepting all of ``cones``, sorted by name."""
    _load_all()
    out = [b for b in _REGISTRY.values() if (kind is None or b.kind == kind)
           and set(cones) <= b.cones and (not available_only or _available(b))]
    return sorted(out, key=lambda b: b.name)


def get_backend(name: str, *, kind: str | None = None, cones: Sequence[str] = ()) -> Backend:
    """The backend ``name``; raises :class:`SolverNotFound` listing what is available
    when it is unknown, not installed, of another kind, or lacks a needed cone."""
    _load_all()
    b = _REGISTRY.get(name)
    missing = set(cones) - b.cones if b is not None else set()
    if b is not None and _available(b) and not (kind and b.kind != kind) and not missing:
        return b  # the common case: no need to list the alternatives
    names = ", ".join(x.name for x in backends(kind, cones)) or "none"
    need = f" {kind}" if kind else ""
    if b is None:
        raise SolverNotFound(f"unknown solver '{name}'; available{need} solvers: {names}")
    if not _available(b):
        raise SolverNotFound(f"solver '{name}' is not installed here; available{need} "
                             f"solvers: {names}")
    if kind and b.kind != kind:
        raise SolverNotFound(f"solver '{name}' is a {b.kind} solver, a {kind} solver is "
                             f"needed; available: {names}")
    raise SolverNotFound(f"solver '{name}' does not accept {', '.join(sorted(missing))} "
                         f"cones; solvers that do: {names}")


def solve_conic(program: ConicProgram, solver: str, options: dict[str, Any] | None = None
                ) -> ConicSolution:
    """Solve ``program`` with the conic backend ``solver``."""
    b = get_backend(solver, kind="conic", cones=sorted(program.cone_kinds))
    return b.solve(program, options or {})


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
