"""The positions family's horizon problem as a sequence of convex QPs (SCP, Clarabel).

Notation as in :mod:`trajopt.formulations.positions_nlp`: n vehicles in d = 2 or 3
dimensions, knots k = 0..M a stride S of dt steps apart, x_k^i (d,) metres, x_0 the starts,
x_M = x* the targets (fixed), x_1..x_{M-1} the decision variables, s_i the step bound per
dt, L_i = max(|x_0^i - x*^i|, s_i), sigma_ij = r_i + r_j the wanted separation (safety
radii r = r* + E). Given the previous iterate xbar, one iteration solves::

    minimise    w_eff  sum_{k,i} |x_{k+1}^i - x_k^i|^2 / (S s_i)           (effort)
              + w_time sum_{k,i} S |x_k^i - x*^i|^2 / L_i                   (time to goal)
              + w_len  sum_{k,i} |x_{k+1}^i - x_k^i| / s_i                     (path length)
              + mu sum_{(k,i,j) violated} t_kij                              (l1 penalty)
    subject to  ubar_k^i . (x_{k+1}^i - x_k^i) <= S s_i                  (step, linearised)
                n_kij . (x_m^i - x_m^j) >= sigma_ij + margin - t_kij,  m = k, k+1
                                              (pairs within reach, one normal per interval)
                nu_kio . x_m^i >= nu_kio . b_kio + rho_i + margin - t_kio,  m = k, k+1
                                              (obstacles: b the nearest obstacle point)
                |x_k^i - xbar_k^i| <= tr                                    (trust region)
                t >= 0 (slacks only on the constraints xbar misses or meets within SLACK_BAND)

with ubar the unit direction of xbar's knot segment and n_kij the unit direction from the
point of the relative segment r(tau) = (1 - tau) rbar_k + tau rbar_{k+1} nearest the origin
(the normal of the separating half-space). **Lemma (per-interval half-space).** If
n . r_k >= sigma and n . r_{k+1} >= sigma for a unit n, then n . r(tau) = (1 - tau) n . r_k
+ tau n . r_{k+1} >= sigma for all tau in [0, 1], so |r(tau)| >= sigma on the whole
segment: the constraint is exact on the continuous motion, at any stride. Conversely the
previous iterate satisfies its own linearisation whenever it is clear: the nearest point c
of a segment to the origin is its projection, so the segment lies in n . r >= |c| with
n = c / |c| (likewise for a convex obstacle and the nearest-point pair). Hence once an
iterate is feasible every later QP is feasible at the previous iterate and the (exact,
convex) objective never increases. Pairs outside the candidate list cannot collide either:
with the trust region tr every knot moves by at most tr, so relative positions on a
segment change by at most 2 tr (:func:`reach`), and only pairs that came closer
than sigma plus that reach are constrained.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from trajopt.backends import ConicProgram
from trajopt.maths.obstacles import unit_or
from trajopt.models.geometry import (
    box_gaps,
    closest_on_segments,
    convex_parts,
    swept_pairs,
)
from trajopt.models.geometry import segment_collisions as _segment_collisions
from trajopt.models.problem import Obstacle

#: Step cones use S s_i (1 - STEP_MARGIN), so that a solver's tolerance stays within the
#: metrics' relative tolerance on the step bound.
STEP_MARGIN = 1e-7
#: Cuts that the previous iterate meets by less than this (metres; more than the planning
#: margin of the callers) get an l1 slack in the QP, so that the QP is feasible there.
SLACK_BAND = 1e-3


def reach(trust: float, d: int) -> float:
    """Largest change of a relative position on a segment when every knot moves within
    the trust region |x - xbar| <= ``trust`` (Euclidean), metres (``d`` is unused: the
    bound is the same in 2D and 3D)."""
    return 2.0 * trust


@dataclass
class Cuts:
    """Separating half-spaces of one iteration, one per (interval k, agent i, partner):
    pairs ``(k, i, j)`` with normal ``normal`` (m, d) and ``rhs`` (m, 2) the wanted value
    of n . (x^i - x^j) at knots k and k+1; one-sided cuts (j = -1: an obstacle, or a
    partner held fixed) n . x^i >= ``rhs``. ``dist`` is the current value n . r at the
    nearest point (the distance to the origin / obstacle), ``want`` the distance wanted."""

    k: np.ndarray
    i: np.ndarray
    j: np.ndarray      # partner agent, -1 for a one-sided cut
    normal: np.ndarray
    rhs: np.ndarray
    dist: np.ndarray
    want: np.ndarray   # wanted distance (sigma, or obstacle clearance rho)

    @property
    def violated(self) -> np.ndarray:
        return self.dist < self.want

    @classmethod
    def empty(cls, d: int) -> Cuts:
        z = np.zeros(0, int)
        return cls(z, z, z, np.zeros((0, d)), np.zeros((0, 2)), np.zeros(0), np.zeros(0))

    def take(self, sel: np.ndarray) -> Cuts:
        return Cuts(self.k[sel], self.i[sel], self.j[sel], self.normal[sel], self.rhs[sel],
                    self.dist[sel], self.want[sel])

    def localise(self, block: np.ndarray, n: int, knots: np.ndarray) -> Cuts:
        """These cuts (every one with ``i`` in ``block``) for a QP over the agents of
        ``block`` alone: indices local to the block, partners outside it held at their
        ``knots`` (M+1, n, d), i.e. one-sided cuts n . x^i >= rhs + n . x^j."""
        loc = np.full(n, -1)
        loc[block] = np.arange(block.size)
        j = np.where(self.j >= 0, loc[np.maximum(self.j, 0)], -1)
        out = self.take(np.ones(self.k.size, bool))
        out.i, out.j = loc[self.i], j
        fixed = (self.j >= 0) & (j < 0)
        for e in (0, 1):
            xj = knots[self.k[fixed] + e, self.j[fixed]]
            out.rhs[fixed, e] += np.einsum("md,md->m", self.normal[fixed], xj)
        return out

    @classmethod
    def concat(cls, parts: list[Cuts]) -> Cuts:
        f = [np.concatenate([getattr(p, a) for p in parts])
             for a in ("k", "i", "j", "normal", "rhs", "dist", "want")]
        return cls(*f)


def pair_cuts(knots: np.ndarray, sigma: np.ndarray, extra: float, margin: float,
              subset: np.ndarray | None = None) -> Cuts:
    """Pair half-spaces for every interval and pair of ``knots`` (M+1, n, d) whose relative
    segment comes closer than ``sigma`` (n, n) plus ``extra`` (the candidates from the
    swept-segment k-d tree search, :func:`trajopt.models.geometry.swept_pairs`, which
    misses no such pair; then the exact closest approach); the wanted value is sigma +
    margin. With ``subset`` (ascending) only the pairs with an agent in it, listed with that
    agent as ``i``. Cuts come in (k, i, j) order."""
    M1, n, d = knots.shape
    smax = float(sigma.max()) if n > 1 else 0.0
    ks, iis, js = [], [], []
    inside = np.zeros(n, bool)
    if subset is not None:
        inside[subset] = True
    for k in range(M1 - 1):
        pr = swept_pairs(knots[k:k + 2], 0.5 * (smax + extra))
        if subset is not None and len(pr):
            a, b = pr[:, 0], pr[:, 1]
            pr = pr[inside[a] | inside[b]]
            flip = ~inside[pr[:, 0]]             # the agent in the subset first
            pr[flip] = pr[flip][:, ::-1]
            pr = pr[np.lexsort((pr[:, 1], pr[:, 0]))]
        if len(pr):
            ks.append(np.full(len(pr), k))
            iis.append(pr[:, 0])
            js.append(pr[:, 1])
    if not ks:
        return Cuts.empty(d)
    k, i, j = np.concatenate(ks), np.concatenate(iis), np.concatenate(js)
    r0, r1 = knots[k, i] - knots[k, j], knots[k + 1, i] - knots[k + 1, j]
    c, dist = closest_on_segments(r0, r1)
    want = sigma[i, j]
    keep = dist < want + extra
    k, i, j, c, dist, want = k[keep], i[keep], j[keep], c[keep], dist[keep], want[keep]
    r0, r1 = r0[keep], r1[keep]
    # degenerate (the segment passes through the origin): the start-side relative
    # position, else the end side, else a fixed axis (deterministic)
    nrm = unit_or(c, np.where(np.linalg.norm(r0, axis=1, keepdims=True) > 1e-9, r0, r1))
    rhs = np.repeat((want + margin)[:, None], 2, axis=1)
    return Cuts(k, i, j, nrm, rhs, np.einsum("md,md->m", nrm, c), want)


def obstacle_cuts(knots: np.ndarray, rho: np.ndarray, pieces: list,
                  extra: float, margin: float) -> Cuts:
    """Half-spaces keeping every agent's knot segments at least ``rho`` (n,) from each
    convex obstacle part (``pieces``: :func:`obstacle_pieces`) whose bounding box comes
    within ``extra`` of the segment's: the plane through the part's nearest point, as the
    part answers it (``segments_separation``: balls and exact polytopes alike)."""
    M1, n, d = knots.shape
    a, b = knots[:-1].reshape(-1, d), knots[1:].reshape(-1, d)
    kk, ii = np.divmod(np.arange(a.shape[0]), n)
    lo_all = np.min(np.stack([a, b]), axis=0)
    hi_all = np.max(np.stack([a, b]), axis=0)
    parts = []
    for part in pieces:
        plo, phi = part.bounds()
        sel = box_gaps(lo_all, hi_all, plo, phi) < rho[ii] + extra
        if not sel.any():
            continue
        dist, nrm, q = part.segments_separation(a[sel], b[sel])
        want = rho[ii[sel]]
        rhs = np.einsum("md,md->m", nrm, q) + want + margin
        parts.append(Cuts(kk[sel], ii[sel], np.full(sel.sum(), -1), nrm,
                          np.repeat(rhs[:, None], 2, axis=1), dist, want))
    return Cuts.concat(parts) if parts else Cuts.empty(d)


def obstacle_pieces(obstacles: tuple[Obstacle, ...]) -> list:
    """The convex parts (balls and exact polytopes; a polygon's convex pieces) of every
    obstacle, in order (:func:`trajopt.models.geometry.convex_parts`)."""
    return convex_parts(obstacles)


@dataclass
class HorizonQP:
    """The constant part of every iteration's QP: the objective over the free knots
    x_1..x_{M-1} (variables z = vec(x_1..x_{M-1}), row-major (k, i, c)), with the fixed
    ends ``starts`` and ``targets`` (n, d). Knot segment k spans ``strides[k]`` steps of
    dt (default: every one ``stride``; a shorter last segment lets the horizon end on
    any step): its step cone is strides[k] s_i, its effort weight w_effort / (strides[k]
    s_i), and knot k's time weight w_time (strides[k-1] + strides[k]) / 2 / L_i."""

    M: int
    starts: np.ndarray
    targets: np.ndarray
    stride: int
    step: np.ndarray        # s_i (n,)
    L: np.ndarray           # L_i (n,)
    w_effort: float
    w_time: float
    w_length: float = 0.0   # path length sum_{k,i} |x_{k+1}^i - x_k^i| / s_i (SOC epigraph)
    strides: np.ndarray | None = None   # steps of each knot segment (M,); None: stride

    def __post_init__(self) -> None:
        n, d = self.starts.shape
        self.n, self.d = n, d
        self.nv = (self.M - 1) * n * d
        seg = np.full(self.M, float(self.stride)) if self.strides is None else \
            np.asarray(self.strides, float)
        if seg.shape != (self.M,) or (seg <= 0).any():
            raise ValueError(f"strides must be {self.M} positive step counts, not {seg}")
        self.seg = seg
        inv = np.repeat(1.0 / self.step, d)                               # per (i, c)
        a = self.w_effort * inv[None] / seg[:, None]                      # (M, n d)
        bt = self.w_time * np.repeat(1.0 / self.L, d)[None] * (
            0.5 * (seg[:-1] + seg[1:]))[:, None]                          # (M-1, n d)
        nd = n * d
        diag = (a[:-1] + a[1:] + bt).ravel()
        q = (-2 * bt * self.targets.ravel()[None]).ravel()
        q[:nd] += -2 * a[0] * self.starts.ravel()
        q[-nd:] += -2 * a[-1] * self.targets.ravel()
        off = (-a[1:-1]).ravel()
        rows = np.concatenate([np.arange(self.nv), np.arange(self.nv - nd)])
        cols = np.concatenate([np.arange(self.nv), np.arange(nd, self.nv)])
        vals = 2 * np.concatenate([diag, off])  # the conic form's P = 2 H, upper triangle
        self.P = sp.csc_matrix((vals, (rows, cols)), shape=(self.nv, self.nv))
        self.q = q
        self.const = float(a[0] @ self.starts.ravel() ** 2 + a[-1] @ self.targets.ravel() ** 2
                           + (bt @ self.targets.ravel() ** 2).sum())

    def pack(self, knots: np.ndarray) -> np.ndarray:
        return np.asarray(knots[1:-1], float).ravel()

    def unpack(self, z: np.ndarray) -> np.ndarray:
        inner = z[:self.nv].reshape(self.M - 1, self.n, self.d)
        return np.concatenate([self.starts[None], inner, self.targets[None]])

    def objective(self, knots: np.ndarray) -> float:
        """The objective's smooth part (effort + time) at ``knots`` (M+1, n, d)."""
        z = self.pack(knots)
        out = float(0.5 * z @ (self.P @ z + sp.triu(self.P, 1).T @ z) + self.q @ z
                    + self.const)
        if self.w_length:
            seg = np.linalg.norm(np.diff(np.asarray(knots, float), axis=0), axis=-1)
            out += self.w_length * float((seg / self.step[None]).sum())
        return out

    def _var(self, k: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Index of coordinate 0 of knot k agent i (-1 where the knot is fixed)."""
        free = (k >= 1) & (k <= self.M - 1)
        return np.where(free, ((k - 1) * self.n + i) * self.d, -1)

    def _fixed(self, k: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Value (m, d) of a fixed knot (zeros where free)."""
        out = np.zeros((k.size, self.d))
        out[k == 0] = self.starts[i[k == 0]]
        out[k == self.M] = self.targets[i[k == self.M]]
        return out

    def assemble(self, knots: np.ndarray, cuts: Cuts, trust: float, mu: float
                 ) -> tuple[ConicProgram, int]:
        """The QP about ``knots`` (M+1, n, d) in the backends' conic form (A z + s = b;
        nonnegative rows, then one second-order cone (S s_i (1 - STEP_MARGIN), x_{k+1}^i -
        x_k^i) per agent and knot segment), and the number of slacks. Variables z: the free
        knots, then one slack per cut that ``knots`` violates, then (``w_length`` > 0) one
        length l_k^i per agent and knot segment: the step cone is (l, x_{k+1}^i - x_k^i)
        with the nonnegative row l <= S s_i (1 - STEP_MARGIN), and w_length l / s_i joins
        the objective."""
        n, d, M, nv = self.n, self.d, self.M, self.nv
        R, C, V, B = [], [], [], []
        row = 0

        def put(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray) -> None:
            R.append(rows)
            C.append(cols)
            V.append(vals)

        # separations at both ends of each cut's interval:
        # -n . (x^i - x^j) - t <= -(rhs - fixed part)
        # a slack on every cut that ``knots`` does not meet with its margin (rhs is the
        # wanted value plus the planning margin): a cut met only within the margin would
        # otherwise make the QP infeasible at the previous iterate (dense crowds sit at
        # the separation)
        viol = cuts.dist < cuts.want + SLACK_BAND
        ns = int(viol.sum())
        slack = np.full(cuts.k.size, -1)
        slack[viol] = nv + np.arange(ns)
        m = cuts.k.size
        for end in (0, 1):
            kn = cuts.k + end
            cst = np.zeros(m)
            for ag, sgn in ((cuts.i, 1.0), (cuts.j, -1.0)):
                real = ag >= 0
                a0 = np.maximum(ag, 0)
                var = np.where(real, self._var(kn, a0), -1)
                f = var >= 0
                cst += sgn * np.einsum("md,md->m", cuts.normal, self._fixed(kn, a0)) * (
                    ~f & real)
                for c in range(d):
                    put(row + np.nonzero(f)[0], var[f] + c, -sgn * cuts.normal[f, c])
            put(row + np.nonzero(viol)[0], slack[viol], -np.ones(ns))
            B.append(-(cuts.rhs[:, end] - cst))
            row += m
        # slacks >= 0
        put(row + np.arange(ns), nv + np.arange(ns), -np.ones(ns))
        B.append(np.zeros(ns))
        row += ns
        kk, ii = np.divmod(np.arange(M * n), n)
        bound = self.seg[kk] * self.step[ii] * (1 - STEP_MARGIN)
        ell = nv + ns + np.arange(kk.size) if self.w_length else None
        if ell is not None:   # l <= S s_i (1 - STEP_MARGIN)
            put(row + np.arange(kk.size), ell, np.ones(kk.size))
            B.append(bound)
            row += kk.size
        n_nonneg = row
        # trust region: one cone (tr, x_k^i - xbar_k^i) per free knot and agent
        zb = self.pack(knots)
        nk = nv // d
        tb = row + (d + 1) * np.arange(nk)
        bt = np.zeros((nk, d + 1))
        bt[:, 0] = trust
        bt[:, 1:] = -zb.reshape(nk, d)
        for c in range(d):
            put(tb + 1 + c, d * np.arange(nk) + c, -np.ones(nk))
        B.append(bt.ravel())
        row += (d + 1) * nk
        # step cones: s = (S s_i or l, x_{k+1} - x_k) = b - A z
        base = row + (d + 1) * np.arange(kk.size)
        bc = np.zeros((kk.size, d + 1))
        if ell is None:
            bc[:, 0] = bound
        else:
            put(base, ell, -np.ones(kk.size))
        for kn, sgn in ((kk + 1, 1.0), (kk, -1.0)):
            var = self._var(kn, ii)
            f = var >= 0
            bc[:, 1:] += sgn * self._fixed(kn, ii)
            for c in range(d):
                put(base[f] + 1 + c, var[f] + c, -sgn * np.ones(int(f.sum())))
        B.append(bc.ravel())
        row += (d + 1) * kk.size
        nl = 0 if ell is None else kk.size
        nz = nv + ns + nl
        A = sp.csc_matrix((np.concatenate(V), (np.concatenate(R), np.concatenate(C))),
                          shape=(row, nz))
        P = sp.block_diag([self.P, sp.csc_matrix((ns + nl, ns + nl))], format="csc")
        q = np.concatenate([self.q, np.full(ns, mu),
                            self.w_length / self.step[ii] if nl else np.zeros(0)])
        cones = [("nonneg", n_nonneg)] + [("soc", d + 1)] * (nk + kk.size)
        return ConicProgram(P=P, q=q, A=A, b=np.concatenate(B), cones=cones), ns


def retime(knots: np.ndarray, stride: int, step: np.ndarray, shortest: bool = False
           ) -> np.ndarray:
    """Knots (M+1, n, d) on the dt grid: knot segment k split into max(stride, the fewest
    sub-steps that keep every agent within its step bound ``step`` (n,)) equal parts, or
    (``shortest``) into just the fewest (at least one): the segment is then flown as fast
    as its fastest agent may. Every agent is split at the same fractions, so the relative
    segments are unchanged (the separation guarantee carries over) and every sub-step is
    within its bound."""
    knots = np.asarray(knots, float)
    if knots.shape[0] < 2:
        return knots
    out = []
    for k in range(knots.shape[0] - 1):
        a, b = knots[k], knots[k + 1]
        ratio = (np.linalg.norm(b - a, axis=1) / step).max()
        fewest = int(np.ceil(ratio / (1 + 5e-7)))
        m = max(1, fewest) if shortest else max(stride, fewest)
        tau = (np.arange(m) / m)[:, None, None]
        out.append((1 - tau) * a[None] + tau * b[None])
    out.append(knots[-1:])
    return np.concatenate(out)


def segment_collisions(x: np.ndarray, radii: np.ndarray, obstacles: tuple[Obstacle, ...] = ()
                       ) -> tuple[int, float]:
    """(pair and obstacle intervals closer than ``radii`` (n,), the smallest clearance in
    metres) on the straight segments between the samples of ``x`` (K, n, d), every agent
    moving at constant speed on each: the judge's geometry
    (:func:`trajopt.models.geometry.segment_collisions`)."""
    return _segment_collisions(x, radii, obstacles)
