"""SuperSCS through CasADi's conic interface (zero, nonnegative and second-order cones).

CasADi's ``conic`` takes linear rows ``lba <= A x <= uba`` and one PSD constraint
``resize(Q x, np, np) + P >= 0``; second-order cones are passed inside that PSD constraint
as block-diagonal "fishbone" (arrow) blocks ``soc(u, t) = [[t I, u], [u^T, t]]``
(``|u| <= t``), which plugins such as SuperSCS recognise and hand to the solver as true SOC
cones (``Conic::sdp_to_socp_init`` checks the arrow pattern: each block's last column
dense, every other column holding its diagonal and its last-row entry). General PSD cones
are therefore not accepted here (use clarabel or scs).

Mapping from the standard form ``A x + s = b, s in K``: a ``zero`` row is
``b <= a x <= b``; a ``nonneg`` row is ``a x <= b``; a ``soc`` block of rows ``s = b - A x``
becomes the arrow block with ``t = s_0`` and ``u = s_1..``. The CasADi Function is built
once per sparsity structure and cached, so a stream of same-shaped programs (one per
vehicle and step) pays the construction once.

The quadratic objective is NOT passed to CasADi: its SuperSCS interface returns wrong
minimisers for ``h`` (casadi 3.8.2: ``min 1/2 c x^2 - x`` gives x = 1.414 for c = 1 and
x = 1 for c = 2; tested in tests/test_qcac.py). Instead ``1/2 x^T P x`` is moved into an
exact epigraph: with ``P = L L^T``, a new variable ``t`` and the cone
``|(L^T x, t - 1/2)| <= t + 1/2`` (i.e. ``|L^T x|^2 <= 2 t``), the objective is ``q^T x + t``.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np
import scipy.sparse as sp

from trajopt.backends import (
    Backend,
    ConicProgram,
    Solution,
    SolveStatus,
    finish_conic,
    register,
)

#: Cached CasADi Functions (one per problem structure).
_CACHE_SIZE = 64
_cache: OrderedDict[Any, Any] = OrderedDict()

_STATUS = {
    "SOLVER_RET_SUCCESS": SolveStatus.OPTIMAL,
    "SOLVER_RET_INFEASIBLE": SolveStatus.INFEASIBLE,
    "SOLVER_RET_LIMITED": SolveStatus.MAX_ITER,
    "SOLVER_RET_NAN": SolveStatus.ERROR,
}

#: What casadi 3.8 reports for a SuperSCS run that ended without a solution, whatever
#: SuperSCS said (its "Infeasible" included).
UNKNOWN = "SOLVER_RET_UNKNOWN"


def _confirm_infeasible(program: ConicProgram) -> str | None:
    """Why ``program`` is infeasible, certified by SCS 3 (the ``scs`` backend, a counted
    solver call of its own), or None when SCS does not certify it (then the SuperSCS
    answer stays an ``error``)."""
    from trajopt.backends import SolverNotFound, get_backend

    try:
        scs = get_backend("scs", kind="conic", cones=sorted(program.cone_kinds))
    except SolverNotFound:  # scs not installed: nothing certifies it
        return None
    answer = scs.solve(program, {})
    if answer.status == SolveStatus.INFEASIBLE:
        return f"SuperSCS's 'Infeasible', hidden by casadi, certified by scs: {answer.raw_status}"
    return None


#: Default SuperSCS settings (tight enough for unit-vector geometry).
DEFAULTS = {"eps": 1e-9, "max_iters": 20000, "verbose": 0}


def _available() -> bool:
    try:
        import casadi

        return bool(casadi.has_conic("superscs"))
    except ImportError:  # pragma: no cover - casadi is a dependency
        return False


def _split(program: ConicProgram) -> tuple[list[int], list[int], list[tuple[int, int]]]:
    """Row indices of zero and nonneg cones, and (start, size) of each SOC block."""
    zero, nonneg, socs = [], [], []
    r = 0
    for kind, size in program.cones:
        rows = list(range(r, r + size))
        if kind == "zero":
            zero += rows
        elif kind == "nonneg":
            nonneg += rows
        elif kind == "soc":
            socs.append((r, size))
        else:
            raise ValueError(f"superscs through casadi does not take '{kind}' cones")
        r += size
    return zero, nonneg, socs


def _arrow_pattern(socs: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray, list]:
    """Row/col of every entry of the block-diagonal arrow pattern, and for each entry the
    (SOC row of the standard form) it holds."""
    rows, cols, src = [], [], []
    off = 0
    for start, m in socs:
        last = off + m - 1
        for k in range(m - 1):
            rows += [off + k, last, off + k]
            cols += [off + k, off + k, last]
            src += [start, start + 1 + k, start + 1 + k]  # diag t, then u_k twice
        rows.append(last)
        cols.append(last)
        src.append(start)
        off += m
    return np.array(rows, int), np.array(cols, int), src


def _function(n: int, A_lin: sp.csc_matrix, H: sp.csc_matrix, Qsp: Any, Psp: Any,
              options: dict[str, Any]) -> Any:
    import casadi as ca

    key = (n, A_lin.shape, A_lin.indices.tobytes(), A_lin.indptr.tobytes(),
           H.indices.tobytes(), H.indptr.tobytes(),
           None if Qsp is None else (repr(Qsp.get_triplet()), repr(Psp.get_triplet())),
           tuple(sorted(options.items())))
    f = _cache.get(key)
    if f is not None:
        _cache.move_to_end(key)
        return f

    def sparsity(M: sp.csc_matrix) -> Any:
        M = sp.csc_matrix(M)
        return ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist())

    qp = {"h": sparsity(H), "a": sparsity(A_lin)}
    if Qsp is not None:
        qp["q"] = Qsp
        qp["p"] = Psp
    f = ca.conic("superscs_trajopt", "superscs", qp,
                 {"superscs": dict(options), "error_on_fail": False, "print_time": False})
    _cache[key] = f
    if len(_cache) > _CACHE_SIZE:
        _cache.popitem(last=False)
    return f


def epigraph(program: ConicProgram) -> ConicProgram:
    """The same program with a linear objective: ``1/2 x^T P x`` becomes ``t`` with the
    SOC ``|(L^T x, t - 1/2)| <= t + 1/2`` (P = L L^T); the extra variable ``t`` is last."""
    P = sp.csc_matrix(program.P)
    if P.nnz == 0:
        return program
    lam, U = np.linalg.eigh(P.toarray())
    keep = lam > 1e-12 * max(1.0, float(lam.max(initial=0.0)))
    Lt = (U[:, keep] * np.sqrt(lam[keep])).T  # (r, n): |Lt x|^2 = x^T P x
    n, r = program.q.size, Lt.shape[0]
    A0 = sp.hstack([sp.csc_matrix(program.A), sp.csc_matrix((program.A.shape[0], 1))])
    # s = b - A [x; t]: s_0 = t + 1/2, s_1..r = Lt x, s_r+1 = t - 1/2
    Ae = np.zeros((r + 2, n + 1))
    Ae[0, n] = -1.0
    Ae[1:r + 1, :n] = -Lt
    Ae[r + 1, n] = -1.0
    be = np.zeros(r + 2)
    be[0], be[r + 1] = 0.5, -0.5
    return ConicProgram(q=np.append(program.q, 1.0), A=sp.vstack([A0, sp.csc_matrix(Ae)]),
                        b=np.concatenate([program.b, be]),
                        cones=[*program.cones, ("soc", r + 2)])


def solve(program: ConicProgram, options: dict[str, Any]) -> Solution:
    """Solve ``program`` with SuperSCS via ``casadi.conic``; ``options`` are SuperSCS
    settings (``eps``, ``max_iters``, ``do_super_scs``, ...)."""
    import casadi as ca

    n_user = program.q.size
    original = program
    program = epigraph(program)

    opts = dict(DEFAULTS)
    opts.update(options)
    n = program.q.size
    A = sp.csr_matrix(program.A)
    b = program.b
    zero, nonneg, socs = _split(program)
    lin = zero + nonneg
    A_lin = sp.csc_matrix(A[lin]) if lin else sp.csc_matrix((0, n))
    lba = np.concatenate([b[zero], np.full(len(nonneg), -np.inf)])
    uba = b[lin] if lin else np.zeros(0)
    H = sp.csc_matrix(program.P)
    H = sp.csc_matrix(H + H.T) / 2
    H.sort_indices()
    A_lin.sort_indices()
    Qsp = Psp = None
    qv = pv = None
    if socs:
        npsd = sum(m for _, m in socs)
        r, c, src = _arrow_pattern(socs)
        lin_idx = r + c * npsd  # column-major position in the npsd x npsd matrix
        # vec(M(x)) = Q x + vec(P): entry e holds s_src = b_src - A_src x
        Q = sp.csr_matrix(-A[src]).tocoo()
        Qmat = sp.csc_matrix((Q.data, (lin_idx[Q.row], Q.col)), shape=(npsd * npsd, n))
        Qmat.sum_duplicates()
        Qmat.sort_indices()
        Qsp = ca.Sparsity(npsd * npsd, n, Qmat.indptr.tolist(), Qmat.indices.tolist())
        Psp = ca.Sparsity.triplet(npsd, npsd, r.tolist(), c.tolist())
        Pmat = sp.csc_matrix((b[src], (r, c)), shape=(npsd, npsd))
        qv = ca.DM(Qsp, Qmat.data) if Qmat.nnz else ca.DM(Qsp)
        # values in the order of Psp's nonzeros (column-major)
        Pdense = Pmat.toarray()
        pr, pc = Psp.get_triplet()
        pv = ca.DM(Psp, Pdense[np.array(pr, int), np.array(pc, int)])
    f = _function(n, A_lin, H, Qsp, Psp, opts)
    args = dict(h=ca.DM(f.sparsity_in("h"), H.data) if H.nnz else ca.DM(f.sparsity_in("h")),
                g=program.q, lba=lba, uba=uba)
    if A_lin.nnz:
        args["a"] = ca.DM(f.sparsity_in("a"), A_lin.data)
    if socs:
        args["q"] = qv
        args["p"] = pv
    sol = f(**args)
    st = f.stats()
    raw = str(st.get("unified_return_status", ""))
    status = SolveStatus.OPTIMAL if st.get("success") else _STATUS.get(raw, SolveStatus.ERROR)
    if status == SolveStatus.OPTIMAL and raw in _STATUS and raw != "SOLVER_RET_SUCCESS":
        status = _STATUS[raw]
    x = np.array(sol["x"]).ravel()[:n_user]
    ok = status.ok and np.isfinite(x).all()
    if raw == UNKNOWN and not st.get("success") and not np.isfinite(x).all():
        # casadi 3.8's SuperSCS interface reports SuperSCS's own "Infeasible" (with its
        # certificate) as SOLVER_RET_UNKNOWN and returns NaN and no certificate: ask SCS 3
        # (the same splitting method, which reports certificates) whether it is one
        verdict = _confirm_infeasible(original)
        if verdict is not None:
            status, raw = SolveStatus.INFEASIBLE, f"{raw} ({verdict})"
    return finish_conic("superscs", original, Solution(
        status=status if ok or not status.ok else SolveStatus.ERROR, x=x if ok else None,
        objective=float(sol["cost"]) if ok else None, iterations=int(st.get("iter_count", -1)),
        raw_status=raw, solve_time_s=float(st.get("t_wall_total", 0.0)) or None))


register(Backend(name="superscs", kind="conic", cones=frozenset({"zero", "nonneg", "soc"}),
                 available=_available, solve=solve,
                 description="SuperSCS via casadi.conic (SOC passed as arrow PSD blocks)"))
