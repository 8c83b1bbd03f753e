"""Sequential convex programming over a horizon for sphere reconfigurations (airspaces).

Knots X_k^i, k = 0..N (X_0 the starts, X_N the goals), each the normalisation of
``X̄_k^i + E_k^i v_k^i``: the current iterate X̄ (unit) plus a step v ∈ R² in its tangent
plane (basis E = [e1 e2]); one QP (OSQP) per iteration::

    minimise    Σ_k Σ_i |X_{k+1}^i - X_k^i|²  (+ w Σ σ + w₂ Σ σ²)  (+ λ |v|²)
    subject to  |v_k^i|_∞ <= ρ                                             trust region
                g_jᵀ(X_{k+1}^i - X_k^i) <= R cos(π/8) ...     steps: octagon, chord R
                n_kᵀ X_k^i + σ >= s c_ρ,  n_kᵀ X_{k+1}^i + σ >= s c_ρ,
                -n_kᵀ X_k^j + σ >= s c_ρ, -n_kᵀ X_{k+1}^j + σ >= s c_ρ    pairs near
                σ >= 0

The slacks are optional (``slack_weight > 0``); without them v = 0 meets every row,
so the QP is always feasible. Plus a proximal term ``λ |v|²`` (option; it bounds the
condition number of the length
objective, a discrete Laplacian over N knots, so that OSQP converges in few iterations),
with ``s = sin(β/2)``, ``c_ρ = sqrt(1 + 2ρ²)`` (>= |X̄ + E v|, so the constraint holds
for the normalised knot), and ``n_k`` the bisector of the two vehicles' knots at the
start of the interval (the relax filter's plane, which its seed meets; a pair whose knots
are not in its caps (with the c_ρ factor) keeps them fixed for the iteration). By the lemmas of
:mod:`trajopt.safety.sphere` (caps are convex on arcs, caps
a plane apart by β/2 each are β apart) a solution with σ = 0 keeps the pair β apart on
the **whole arcs** of the interval, whatever the two speeds; the steps' chord bound
R = 2 sin(Δ/2) bounds every knot step by Δ (normalising is non-expansive outside the
unit ball). Pairs farther apart than β + 2Δ + 2 atan(√2 ρ) at both knots cannot meet
in the interval and are left out.

The planner (:mod:`trajopt.planners.sphere_nlp`, ``solver = "scp"``) accepts an iterate
only when an exact check (steps, and the certified pair bound of
:func:`trajopt.maths.sphere_geometry.pair_arc_min_angles` on the arcs) passes and the length
decreased, so every accepted iterate is feasible on the arcs.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from trajopt.maths.sphere_geometry import angle, pair_arc_min_angles
from trajopt.safety.sphere import PAIR_PAD, tangent_basis

#: Accepted shortfall of the certified pair bound below β, rad (the planner plans with
#: β + PAIR_PAD and checks β, so none is needed).
CHECK_TOL = 0.0
#: Margin added to the pair and step rows where v = 0 has it, as a share of the knot
#: chord R: OSQP solves to ~1e-4 (in units of R, see :func:`build_qp`), so an inexact
#: solution still passes the exact check.
QP_MARGIN = 0.02
#: Octagon directions of the step constraint.
_OCT = np.radians(np.arange(0.0, 360.0, 45.0))
#: Share of the chord allowed out of the tangent plane of the interval midpoint.
_RADIAL = 0.1


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def length_objective(X: np.ndarray) -> float:
    """Σ |X_{k+1} - X_k|² of knots (N+1, n, 3)."""
    d = np.diff(X, axis=0)
    return float(np.einsum("kni,kni->", d, d))


def near_intervals(X: np.ndarray, reach: float) -> np.ndarray:
    """(interval k, i, j) triples, i < j, whose knots k or k+1 are closer than ``reach``."""
    out = []
    chord = 2.0 * math.sin(min(reach, math.pi) / 2.0)
    for k in range(X.shape[0] - 1):
        a = cKDTree(X[k]).query_pairs(chord, output_type="ndarray").reshape(-1, 2)
        b = cKDTree(X[k + 1]).query_pairs(chord, output_type="ndarray").reshape(-1, 2)
        pr = np.unique(np.sort(np.vstack([a, b]), axis=1), axis=0)
        out.append(np.column_stack([np.full(len(pr), k), pr]))
    return np.vstack(out).astype(int) if out else np.zeros((0, 3), int)


def check(X: np.ndarray, beta: float, max_knot_step: float) -> tuple[bool, float]:
    """Exact feasibility of knots (N+1, n, 3): knot steps <= ``max_knot_step`` and every
    pair >= β on the arcs (certified bound). Returns (feasible, smallest pair angle)."""
    steps = angle(X[:-1], X[1:])
    if steps.max(initial=0.0) > max_knot_step * (1 + 1e-9):
        return False, float("nan")
    tri = near_intervals(X, beta + 2 * max_knot_step + 1e-6)
    if tri.size == 0:
        return True, math.pi
    k, i, j = tri.T
    # the bound's error on the angle is dot_tol / sin(angle): ask for PAIR_PAD / 10
    lower, _ = pair_arc_min_angles(X[k, i], X[k + 1, i], X[k, j], X[k + 1, j],
                                   refine_below=beta + 1e-6,
                                   dot_tol=min(1e-8, 0.1 * PAIR_PAD * math.sin(beta)))
    return bool(lower.min() >= beta - CHECK_TOL), float(lower.min())


def build_qp(X: np.ndarray, free: np.ndarray, beta: float, max_knot_step: float, rho: float,
             slack_weight: float, prox: float = 0.0, slack_quad: float = 100.0,
             freeze_tight: bool = True
             ) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """The QP of the module docstring at the iterate X (N+1, n, 3); only the knots marked
    in ``free`` (N+1, n) move (the starts, the goals and a vehicle's knots once it has
    arrived stay).

    ``freeze_tight``: also fix the knots of tight contacts (in the cap, short of the c_ρ
    factor); otherwise they must move away by that shortfall (~s_b ρ²), which a vehicle
    held from two sides cannot: the QP may then be infeasible.

    Returns (OSQP data {P, q, A, l, u}, e1, e2 (N+1, n, 3) tangent bases, varidx (N+1, n):
    first variable of each knot, -1 when fixed).
    """
    K1, n, _ = X.shape
    e1, e2 = tangent_basis(X.reshape(-1, 3))
    e1, e2 = e1.reshape(K1, n, 3), e2.reshape(K1, n, 3)
    s_b = math.sin(beta / 2)
    c_rho = math.sqrt(1 + 2 * rho * rho)
    reach = beta + 2 * max_knot_step + 2 * math.atan(math.sqrt(2) * rho) + 1e-6
    tri = near_intervals(X, reach)
    free = free.copy()
    if len(tri):
        t_k, t_i, t_j = tri.T
        tri = tri[free[t_k, t_i] | free[t_k + 1, t_i] | free[t_k, t_j] | free[t_k + 1, t_j]]
    nrm = np.zeros((0, 3))
    if len(tri):
        # the plane of each (interval, pair): the bisector of the knots at its start (the
        # relax filter's plane, so the seed meets it); a pair whose knots do not meet it
        # with the c_ρ factor keeps its four knots fixed in this iteration
        k, i, j = tri.T
        nrm = _unit(X[k, i] - X[k, j])
        knots = ((k, i, 1.0), (k + 1, i, 1.0), (k, j, -1.0), (k + 1, j, -1.0))
        val = [sign * np.einsum("mi,mi->m", nrm, X[kd, who]) for kd, who, sign in knots]
        while True:  # until every row that v = 0 misses has only fixed knots
            short = np.zeros(len(tri), bool)
            for (kd, who, _), v in zip(knots, val, strict=True):
                short |= v < np.where(free[kd, who] & freeze_tight, s_b * c_rho, s_b)
            moving = np.zeros(len(tri), bool)
            for kd, who, _ in knots:
                moving |= free[kd, who]
            if not (short & moving).any():
                break
            for kd, who, _ in knots:
                free[kd[short], who[short]] = False
        keep = moving  # an interval whose four knots are fixed is the iterate's: safe
        tri, nrm = tri[keep], nrm[keep]
    varidx = np.full((K1, n), -1)
    varidx[free] = 2 * np.arange(int(free.sum()))
    nv = 2 * int(free.sum())

    def col(k: np.ndarray, i: np.ndarray) -> np.ndarray:
        """First variable of knot (k, i), -1 for a fixed knot."""
        return varidx[k, i]

    def lin_rows(rows: np.ndarray, k: np.ndarray, i: np.ndarray, g: np.ndarray, sign: float):
        """Entries of sign * gᵀ(E v) of knot (k, i) in the given rows: (r, c, val)."""
        c0 = col(k, i)
        keep = c0 >= 0
        r = np.concatenate([rows[keep]] * 2)
        c = np.concatenate([c0[keep], c0[keep] + 1])
        v = sign * np.concatenate([np.einsum("mi,mi->m", g[keep], e1[k[keep], i[keep]]),
                                   np.einsum("mi,mi->m", g[keep], e2[k[keep], i[keep]])])
        return r, c, v

    # objective: Σ |X_{k+1} - X_k|², X = X̄ + E v  ->  ½ zᵀPz + qᵀz
    kk, ii = np.nonzero(free[:-1] | free[1:])
    rr, cc, vv = [], [], []
    base = 3 * np.arange(kk.size)
    for ax in range(3):
        g = np.zeros((kk.size, 3))
        g[:, ax] = 1.0
        for kd, s in ((kk + 1, 1.0), (kk, -1.0)):
            r, c, v = lin_rows(base + ax, kd, ii, g, s)
            rr.append(r)
            cc.append(c)
            vv.append(v)
    D = sp.csr_matrix((np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))),
                      shape=(3 * kk.size, nv))
    cvec = (X[kk + 1, ii] - X[kk, ii]).reshape(-1)
    # pair rows (optionally with one slack per (interval, pair))
    ns = len(tri)
    R = 2 * math.sin(max_knot_step / 2)
    margin = QP_MARGIN * R
    A_r, A_c, A_v, lo, hi = [], [], [], [], []
    nrow = 0
    if ns:
        k, i, j = tri.T
        for kd, who, sign in ((k, i, 1.0), (k + 1, i, 1.0), (k, j, -1.0), (k + 1, j, -1.0)):
            rows = nrow + np.arange(ns)
            r, c, v = lin_rows(rows, kd, who, nrm, sign)
            A_r.append(r)
            A_c.append(c)
            A_v.append(v)
            if slack_weight > 0:
                A_r.append(rows)
                A_c.append(nv + np.arange(ns))
                A_v.append(np.ones(ns))
            const = sign * np.einsum("mi,mi->m", nrm, X[kd, who])
            fixed = col(kd, who) < 0
            need_lo = np.where(fixed, s_b, s_b * c_rho) - const
            # the margin only where v = 0 has it (v = 0 meets every row: the pairs whose
            # knots miss it, tight contacts included, are fixed above)
            lo.append(need_lo + margin if slack_weight > 0 else
                      np.minimum(need_lo + margin, np.maximum(need_lo, 0.0)))
            hi.append(np.full(ns, np.inf))
            nrow += ns
        if slack_weight <= 0:
            ns = 0
    # step rows: octagon + radial, only where the interval could exceed the chord
    R = 2 * math.sin(max_knot_step / 2)
    c_len = np.linalg.norm(X[kk + 1, ii] - X[kk, ii], axis=-1)
    need = np.flatnonzero(c_len + 2 * math.sqrt(2) * rho > R)
    if need.size:
        k, i = kk[need], ii[need]
        m = _unit(X[k, i] + X[k + 1, i])
        t1, t2 = tangent_basis(m)
        d0 = (X[k + 1, i] - X[k, i])
        Rt = R * math.sqrt(1 - _RADIAL ** 2) * math.cos(math.pi / 8)
        dirs = [math.cos(a) * t1 + math.sin(a) * t2 for a in _OCT] + [m]
        for g_idx, g in enumerate(dirs):
            rows = nrow + np.arange(need.size)
            for kd, s in ((k + 1, 1.0), (k, -1.0)):
                r, c, v = lin_rows(rows, kd, i, g, s)
                A_r.append(r)
                A_c.append(c)
                A_v.append(v)
            const = np.einsum("mi,mi->m", g, d0)
            if g_idx < len(_OCT):
                lo.append(np.full(need.size, -np.inf))
                hi.append(np.maximum(Rt - margin - const, 0.0))  # v = 0 stays feasible
            else:
                lo.append(-_RADIAL * R - const)
                hi.append(_RADIAL * R - const)
            nrow += need.size
    # trust region and slack bounds
    nz = nv + ns
    rows = nrow + np.arange(nz)
    A_r.append(rows)
    A_c.append(np.arange(nz))
    A_v.append(np.ones(nz))
    lo += [np.full(nv, -rho), np.zeros(ns)]
    hi += [np.full(nv, rho), np.full(ns, np.inf)]
    nrow += nz
    A = sp.csc_matrix((np.concatenate(A_v), (np.concatenate(A_r), np.concatenate(A_c))),
                      shape=(nrow, nz))
    P = 2 * (D.T @ D) + 2 * prox * sp.identity(nv)
    if ns:
        P = sp.block_diag([P, slack_quad * sp.identity(ns)], format="csc")
    q = np.concatenate([2 * (D.T @ cvec), np.full(ns, slack_weight)])
    # scaled so that the variables are in units of the knot chord R (z = R w): OSQP's
    # absolute tolerances then mean the same for 3° and for 5 nmi (1.5e-3 rad)
    data = {"P": sp.triu(P, format="csc"), "q": q / R, "A": A, "l": np.concatenate(lo) / R,
            "u": np.concatenate(hi) / R, "scale": R}
    return data, e1, e2, varidx


def apply(X: np.ndarray, z: np.ndarray, e1: np.ndarray, e2: np.ndarray, varidx: np.ndarray
          ) -> np.ndarray:
    """The normalised knots of a QP solution z."""
    Y = X.copy()
    k, i = np.nonzero(varidx >= 0)
    c = varidx[k, i]
    Y[k, i] = _unit(X[k, i] + z[c, None] * e1[k, i] + z[c + 1, None] * e2[k, i])
    return Y


def resample(X: np.ndarray, stride: int) -> np.ndarray:
    """Knots (N+1, n, 3) to samples (N stride + 1, n, 3): each knot interval cut into
    ``stride`` equal pieces of its great-circle arc (the same motion, sampled finer)."""
    from trajopt.maths.sphere_geometry import slerp

    s = np.arange(stride) / stride
    pieces = slerp(X[:-1, None], X[1:, None], s[None, :, None])   # (N, stride, n, 3)
    return np.concatenate([pieces.reshape(-1, *X.shape[1:]), X[-1:]], axis=0)
