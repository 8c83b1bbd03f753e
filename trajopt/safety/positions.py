"""A safety layer for vehicles that move on straight segments: given the desired steps
of a team, the nearest steps that keep every pair of vehicles, and every vehicle and
static obstacle, at least the sum of their physical radii apart on the whole segment.

Separating half-spaces (docs/positions.md, "The safety layer", has the proof). For a
pair at distance ``d = |x_i - x_j|`` with unit ``n = (x_i - x_j) / d`` the constraint::

    n . (x_i - x_j + u_i - u_j) >= R~,   R~ = min(r_i + r_j + margin, d)

is linear in the steps; along the segment the left side is affine in the fraction
``s`` in [0, 1] and at least ``R~`` at both ends, hence everywhere, and
``|x_i - x_j + s (u_i - u_j)| >= n . (...)``. So the distance never drops below
``R~ >= r_i + r_j`` (given that it starts there). ``u = 0`` satisfies every constraint.
A convex obstacle piece (circle or ball, box, an edge of a polygon) with nearest point
``q`` to ``x_i`` gives ``n . (x_i + u_i - q) >= min(r_i + margin, |x_i - q|)`` with
``n = (x_i - q) / |x_i - q|``: the piece lies in the half-space ``n . (y - q) <= 0``.

Only pairs that can meet this step (``d <= r_i + r_j + s_i + s_j``, found with a k-d
tree) and pieces within ``r_i + s_i`` get a constraint: the others cannot close the gap
with ``|u_i| <= s_i``. The step bound is kept with a polytope inscribed in the ball of
radius ``s_i`` (2D: a regular polygon; 3D: an icosahedron), turned so that one vertex
points along the desired step (a full desired step stays feasible).

Modes. ``centralized``: one sparse QP ``min sum |u_i - u_des,i|^2`` over all vehicles
in a constraint (OSQP, kept across steps, warm-started). ``decentralized``: each vehicle
takes half of every pair constraint (``n . u_i >= (R~ - d) / 2`` and
``-n . u_j >= (R~ - d) / 2``, which add up to the pair's), so it needs only the
neighbours' current positions; the per-vehicle QPs are independent (solved together, in
one vectorised call). With ``slide`` > 0 a vehicle whose nearest step is shorter than
``slide`` times its desired step p takes the step of most progress ``p . u`` within the
same program instead (at contact the halves forbid any approach, so the nearest step is
zero whenever p lies in the cone of the contact normals).

OSQP is approximate; the answer is made exact afterwards: steps longer than ``s_i`` are
shortened onto the ball; then every group of vehicles coupled by constraints (centralized:
a connected component; decentralized: one vehicle) whose constraints are not all met is
scaled back along its segment to the largest feasible fraction (the constraints are
affine in that fraction and hold at 0); last, every candidate pair and piece is checked
on the new positions exactly as the judge measures it, and a group that still fails
(rounding) does not move.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache

import numpy as np
import scipy.sparse as sp

from trajopt.backends import SolveStatus, open_session
from trajopt.models.geometry import close_pairs, min_norm_on_segments
from trajopt.models.problem import Obstacle
from trajopt.safety.local import (
    ICO_NORMALS,
    POLYGON_SIDES,
    Pieces,
    clip,
    project,
    step_polytope,
)

#: Extra clearance the QP asks for, in step bounds, beyond ``margin`` (covers OSQP's
#: tolerance so that the exact repair seldom has anything to do).
QP_BUFFER = 2e-3

#: Vehicles whose desired step is at least this fraction of the bound get their step
#: polytope in the QP's first round (the others only if their answer leaves the ball),
#: by dimension: in 3D the 20-facet polytopes double the QP, and few answers leave it.
BOX_FROM = {2: 0.5, 3: 0.5}

#: A vehicle with its cap in the QP whose answer leaves the ball by less than this
#: (relative; OSQP's tolerance) is clipped by the repair, not given its whole polytope.
CAP_SLACK = 1e-3

#: The step polytope's facets at the vertex along the desired step (its cap), by
#: dimension: the QP's first round bounds the step with these only (an answer near the
#: desired step is held by them; one that leaves the ball gets the whole polytope).
CAP_FACETS = {2: np.array([0, POLYGON_SIDES - 1]),
              3: np.argsort(-ICO_NORMALS[:, 2], kind="stable")[:5]}

#: Decentralized sliding (``slide``): the step of most progress is found as the projection
#: of the desired step times this factor (dimensionless; the nearest feasible point of a
#: far point maximises the progress, within |p|^2 / (2 SLIDE_FAR) of the best, metres^2).
SLIDE_FAR = 100.0

#: The backend of the layer's QP (one with the registry's session capability).
QP_BACKEND = "osqp"

#: OSQP settings of the layer's QP (its answer is repaired exactly afterwards, so a
#: moderate accuracy with a clearance buffer 7 times the tolerance is enough).
#: The convergence check every 5 iterations (OSQP's default 25) ends most solves 10 to 20
#: iterations earlier.
QP_SETTINGS = {"eps_abs": 3e-4, "eps_rel": 3e-4, "max_iter": 4000, "rho": 1.0,
               "check_termination": 5}


def reach_of(radii: np.ndarray, max_step: np.ndarray, margin: float = 1e-9) -> float:
    """The distance (metres) within which a safety layer of these radii r* (n,) and step
    bounds (n,) must see a neighbour: two vehicles farther apart cannot meet this step
    (twice the largest radius and step, the margin and the QP's buffer; 0 for a team of
    points). :meth:`SafetyFilter.reach` of such a layer."""
    r = np.asarray(radii, float)
    s = np.asarray(max_step, float)
    rmax = 2 * float(r.max(initial=0.0)) + 2 * float(s.max(initial=0.0))
    buffer = QP_BUFFER * float(s.max(initial=0.0))
    return rmax * (1 + 1e-9) + margin + buffer if rmax > 0 else 0.0


class SafetyFilter:
    """The safety layer (module docstring) for a team of ``n`` vehicles in 2D or 3D.

    Parameters
    ----------
    radii
        Physical radii r*, shape (n,), metres. A vehicle of radius 0 has no extent and is
        not constrained against obstacles; a pair with zero radii sum is not constrained.
    max_step
        Step bounds, shape (n,), metres per step; every returned step has
        ``|u_i| <= max_step_i``.
    obstacles
        Static obstacles (:mod:`trajopt.models.problem`).
    margin
        Clearance kept beyond the radii sum, metres (a pair already closer than that may
        not approach).
    mode
        ``"centralized"`` or ``"decentralized"`` (module docstring).
    lateral_weight
        Centralized: a sidestep costs ``1 + lateral_weight`` times a slow-down of the same
        size in the QP's objective (0: the nearest steps).
    qp_settings
        OSQP settings that replace those of :data:`QP_SETTINGS` (the answer is made exact
        afterwards whatever they are: they change the steps' quality and cost, never their
        safety).
    slide
        Decentralized: the fraction of its desired step below which a vehicle's nearest
        step makes it slide (module docstring; 0: never).
    """

    def __init__(self, radii: np.ndarray, max_step: np.ndarray,
                 obstacles: Sequence[Obstacle] = (), margin: float = 1e-9,
                 mode: str = "centralized", lateral_weight: float = 0.0,
                 qp_settings: dict | None = None, slide: float = 0.0) -> None:
        if mode not in ("centralized", "decentralized"):
            raise ValueError(f"mode '{mode}': centralized or decentralized")
        self.r = np.asarray(radii, float).copy()
        self.s = np.asarray(max_step, float).copy()
        if self.r.shape != self.s.shape or self.r.ndim != 1 or (self.s <= 0).any():
            raise ValueError("radii and max_step must be (n,) arrays, max_step > 0")
        self.pieces = Pieces(obstacles)
        self.margin = float(margin)
        self.mode = mode
        self.lateral = float(lateral_weight)
        self.slide = float(slide)
        self.scale = float(self.s.max())
        self.buffer = QP_BUFFER * self.scale
        #: the QP kept across steps (the registry's OSQP session: vetted, counted,
        #: stoppable and fault-injectable like every solver call)
        self.session = open_session(QP_BACKEND, {**QP_SETTINGS, **(qp_settings or {})},
                                    keep_unconverged=True)
        self._last = np.zeros((len(self.r), 0))  # last QP answer of each vehicle, metres
        self._warm_ok = np.zeros(len(self.r), bool)
        self._eye: sp.csc_matrix | None = None  # the QP's P when W = I, kept per size
        self._weights: np.ndarray | None = None  # the objective's weights of this call
        self._tri_pattern: tuple | None = None  # P's pattern with a lateral weight
        self.stats = {"qp_solves": 0, "qp_failed": 0, "qp_fallbacks": 0,
                      "scaled_groups": 0, "stopped_groups": 0, "pairs": 0, "slid": 0}
        #: every QP's outcome (:class:`~trajopt.backends.SolveStatus` value -> count);
        #: ``infeasible`` with the buffer is re-solved without it (docs/positions.md)
        self.outcomes: dict[str, int] = {}
        self._reach = reach_of(self.r, self.s, self.margin)
        #: the pair test's constant part: margin and twice the buffer, metres
        self._pair_slack = self.margin + 2 * self.buffer

    # -- constraints --------------------------------------------------------------------
    def reach(self) -> float:
        """The distance (metres) within which :meth:`pairs` looks for candidate pairs: a
        superset of them is any list of the pairs closer than this (``filter``'s
        ``near``)."""
        return self._reach

    def pairs(self, x: np.ndarray, near: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Candidate pairs (P, 2) that can meet this step, their unit normals (P, d)
        (from j to i) and distances (P,). ``near`` (Q, 2): the pairs (i < j) closer than
        :meth:`reach` or more, from the caller's own neighbour search (else a k-d tree)."""
        ij, diff, d, _ = self._pairs(x, near)
        return ij, diff / np.where(d > 0, d, 1.0)[:, None], d

    def _pairs(self, x: np.ndarray, near: np.ndarray | None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`pairs` with the differences ``x_i - x_j`` (P, d) in place of the unit
        normals, and the radii sums (P,)."""
        rq = self._reach
        if len(x) < 2 or rq <= 0:
            return np.zeros((0, 2), int), np.zeros((0, x.shape[1])), np.zeros(0), np.zeros(0)
        ij = close_pairs(x, rq) if near is None else near
        if not len(ij):
            return np.zeros((0, 2), int), np.zeros((0, x.shape[1])), np.zeros(0), np.zeros(0)
        # (take and compress: NumPy's row gathers and masks of 2-D arrays, several times
        # faster than fancy indexing, same values)
        i, j = ij[:, 0], ij[:, 1]
        R = self.r[i] + self.r[j]
        diff = x.take(i, axis=0) - x.take(j, axis=0)
        d = np.linalg.norm(diff, axis=1)
        keep = (R > 0) & (d <= R + self.s[i] + self.s[j] + self._pair_slack)
        if near is not None:
            keep &= d <= rq   # exactly the pairs a search of its own would give
        if keep.all():
            return ij, diff, d, R
        return (np.compress(keep, ij, axis=0), np.compress(keep, diff, axis=0), d[keep],
                R[keep])

    def obstacle_rows(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vehicle index (Q,), unit normals away from the piece (Q, d) and distances (Q,)
        of the vehicle-piece pairs within reach this step."""
        d = x.shape[1]
        if not self.pieces.count:
            return np.zeros(0, int), np.zeros((0, d)), np.zeros(0)
        q, dist = self.pieces.nearest(x)
        reach = (self.r + self.s + self.margin + 2 * self.buffer)[:, None]
        veh, piece = np.nonzero((dist <= reach) & (self.r[:, None] > 0) & (dist > 0))
        nrm = (x[veh] - q[veh, piece]) / dist[veh, piece][:, None]
        return veh, nrm, dist[veh, piece]

    # -- the filter ---------------------------------------------------------------------
    def filter(self, x: np.ndarray, u_des: np.ndarray, near: np.ndarray | None = None,
               weights: np.ndarray | None = None) -> np.ndarray:
        """Safe steps (n, d), metres, nearest to ``u_des`` (n, d) from positions ``x``
        (n, d): every pair and obstacle keeps its distance at least its radii sum (or, if
        already closer than radii sum + margin, does not approach) on the whole segment,
        and ``|u_i| <= max_step_i``. A desired step that meets every constraint is
        returned as it is (clipped to the bound); only the groups of vehicles with a
        violated constraint go through the QP. ``near``: every pair (i, j), i < j,
        closer than :meth:`reach` (and any others), when the caller has searched them
        already (one k-d tree a step). ``weights`` (n,), > 0: centralized, vehicle i's
        term of the QP's objective is weighted by ``weights[i]`` (the QP moves a vehicle
        of small weight aside rather than one of large weight; default all 1)."""
        self._weights = None if weights is None else np.asarray(weights, float)
        x = np.asarray(x, float)
        u = clip(np.asarray(u_des, float), self.s)
        rows = self._rows(x, near)
        if rows is None:
            return u
        self.stats["pairs"] += rows.pairs
        bad = rows.slope(u) < rows.b
        if not bad.any():
            return u
        active_groups = np.zeros(len(x), bool)
        active_groups[rows.group[bad]] = True
        active = np.flatnonzero(active_groups[rows.vehicle_group])
        if self.mode == "decentralized":
            sol = self._solve_local(u, active, rows)
        else:
            sol = self._solve_qp(u, active, rows, active_groups[rows.group])
            if sol is None:
                # the documented fallback (docs/positions.md): OSQP gave no usable point,
                # so the group's vehicles take the decentralized programs (half of every
                # pair's room each, solved exactly), which meet the pair rows together
                self.stats["qp_fallbacks"] += 1
                sol = self._solve_local(u, active, rows.shares(), count=False)
        u[active] = sol
        return self._repair(x, u, rows)

    def _rows(self, x: np.ndarray, near: np.ndarray | None = None) -> _Rows | None:
        """The constraints of this step (None when there are none)."""
        n, dim = x.shape
        ij, diff, pd, R = self._pairs(x, near)
        pn = diff / np.where(pd > 0, pd, 1.0)[:, None]
        veh, on, od = self.obstacle_rows(x)
        if not len(ij) and not len(veh):
            return None
        # exact rows: R~ - d <= 0; the QP asks for R + margin + buffer - d (which opens a
        # gap closer than that by up to the buffer; if that is infeasible, R~ - d again)
        pb, pbb = self._rhs(R, pd, 0.0), R + self.margin + self.buffer - pd
        seg = (R, pd, diff)  # for the judge's check of the new positions
        if self.mode == "centralized":
            group = _components(ij, n)
            if not len(veh):  # pairs only (no padding rows to concatenate)
                return _Rows(ij[:, 0], ij[:, 1], pn, -pn, pb, pbb, group, ij, seg)
        else:
            group = np.arange(n)
        ob = self._rhs(self.r[veh], od, 0.0)
        obb = self.r[veh] + self.margin + self.buffer - od
        none = np.full(len(veh), -1)
        zero = np.zeros_like(on)
        cat = np.concatenate
        if self.mode == "centralized":
            va, vb = cat([ij[:, 0], veh]), cat([ij[:, 1], none])
            ca, cb = cat([pn, on]), cat([-pn, zero])
            b, bb = cat([pb, ob]), cat([pbb, obb])
        else:  # each vehicle's share of every pair: half the pair's room
            va = cat([ij[:, 0], ij[:, 1], veh])
            vb = np.full(2 * len(ij) + len(veh), -1)
            ca, cb = cat([pn, -pn, on]), np.zeros((2 * len(ij) + len(veh), dim))
            b, bb = cat([pb / 2, pb / 2, ob]), cat([pbb / 2, pbb / 2, obb])
        return _Rows(va, vb, ca, cb, b, bb, group, ij, seg)

    def _rhs(self, R: np.ndarray, d: np.ndarray, extra: float) -> np.ndarray:
        """``R~ - d`` (<= 0) of each constraint, with ``extra`` clearance asked for."""
        return np.minimum(R + self.margin + extra, d) - d

    def _solve_qp(self, u0: np.ndarray, active: np.ndarray, rows: _Rows, use: np.ndarray
                  ) -> np.ndarray | None:
        """min sum |u_i - u0_i|^2 over the ``active`` vehicles, subject to the rows
        ``use`` (mask) and step polytopes; None when OSQP gives no point.

        The step polytopes are generated as needed: first only the facets at the vertex
        along the desired step (its cap: 2 of the 8 sides in 2D, 5 of the 20 facets in 3D)
        of the vehicles that want at least :data:`BOX_FROM` of a step, then the whole
        polytope of the vehicles whose answer leaves the ball (at most three rounds; the
        repair clips the rest)."""
        n, dim = u0.shape
        na, S = len(active), self.scale
        if self._last.shape != u0.shape:
            self._last = np.zeros_like(u0)
        col = np.full(n + 1, -1)
        col[active] = np.arange(na)
        va, vb = rows.va[use], rows.vb[use]
        ca, cb = np.compress(use, rows.ca, axis=0), np.compress(use, rows.cb, axis=0)
        nr = len(va)
        ua = u0.take(active, axis=0)
        nrm = np.linalg.norm(ua, axis=1)
        e = ua / np.where(nrm > 0, nrm, 1.0)[:, None]
        cap = CAP_FACETS[dim]
        capped = np.flatnonzero(nrm >= BOX_FROM[dim] * self.s[active])
        C_cap, h = step_polytope(e.take(capped, axis=0), cap)  # the cap's facets only
        boxed = np.zeros(na, bool)
        slack = np.full(na, 1e-9)
        slack[capped] = CAP_SLACK
        warm = np.where(self._warm_ok[active, None], self._last.take(active, axis=0), ua)
        Pm, q = self._objective(ua, e)
        if self._weights is not None:  # vehicle i's block of P and q times its weight
            wa = np.repeat(self._weights.take(active), dim)
            Pm = self._weighted(Pm, wa)
            q = q * wa
        sa = self.s[active] / S
        build = _ConstraintMatrix(col[va], col[vb], ca, cb, na, dim)
        lo_pairs = (rows.bb[use] / S, np.minimum(rows.bb[use], rows.b[use]) / S)
        lo_exact = rows.b[use] / S  # what the layer needs: the exact rows (no buffer)
        res = None
        for _ in range(3):
            part = ~boxed[capped]
            full = np.flatnonzero(boxed)
            pc = np.compress(part, C_cap, axis=0).reshape(-1, dim)
            owner = np.repeat(capped[part], len(cap))
            rank = np.tile(np.arange(len(cap)), len(owner) // len(cap))
            if len(full):
                C_full = step_polytope(e.take(full, axis=0))[0]
                m = C_full.shape[1]
                pc = np.concatenate([pc, C_full.reshape(-1, dim)])
                owner = np.concatenate([owner, np.repeat(full, m)])
                rank = np.concatenate([rank, np.tile(np.arange(m), len(full))])
            A = build.matrix(pc, owner, rank)
            hi = np.concatenate([np.full(nr, np.inf), h * sa[owner]])
            no_lo = np.full(len(owner), -np.inf)
            for lo_p in lo_pairs:
                lo = np.concatenate([lo_p, no_lo])
                # an inaccurate answer is usable when it meets the exact rows and leaves
                # its polytope by no more than the repair clips (CAP_SLACK)
                vet = (np.concatenate([lo_exact, no_lo]),
                       np.concatenate([np.full(nr, np.inf), h * sa[owner] * (1 + CAP_SLACK)]))
                res = self.session.solve_qp(Pm, q, A, lo, hi, x0=(warm / S).ravel(),
                                            vet=vet)
                self.stats["qp_solves"] += 1
                key = str(res.status)
                self.outcomes[key] = self.outcomes.get(key, 0) + 1
                if res.status != SolveStatus.INFEASIBLE:
                    break
            if res.x is None:
                break
            z = res.x.reshape(na, dim) * S
            # a capped answer within OSQP's tolerance of the ball is the repair's to clip
            out = (np.linalg.norm(z, axis=1) > self.s[active] * (1 + slack)) & ~boxed
            if not out.any():
                break
            boxed |= out
            warm = z
        self._warm_ok[:] = False
        if res is None or res.x is None:
            self.stats["qp_failed"] += 1
            return None
        z = res.x.reshape(na, dim) * S
        self._last[active] = z
        self._warm_ok[active] = True
        return z

    @staticmethod
    def _weighted(P: sp.csc_matrix, w: np.ndarray) -> sp.csc_matrix:
        """P (block diagonal, CSC, one d x d block per vehicle) with column k scaled by
        ``w[k]`` (equal within a block, so it is each block times its weight: still
        symmetric, same pattern)."""
        cols = np.repeat(np.arange(P.shape[1]), np.diff(P.indptr))
        return sp.csc_matrix((P.data * w[cols], P.indices, P.indptr), shape=P.shape)

    def _objective(self, ua: np.ndarray, g: np.ndarray | None = None
                   ) -> tuple[sp.csc_matrix, np.ndarray]:
        """P and q of ``sum (u - ua)^T W (u - ua)`` in step-bound units: ``W = I``, or with
        a lateral weight w, ``I + w (I - g g^T)`` for the unit desired direction g (a
        sidestep costs 1 + w times a slow-down of the same size). The sparsity pattern
        depends on the size only: it is built once per size and kept (``W = I``: the
        whole matrix). ``g``: the unit desired directions (zero rows for zero steps), when
        the caller has them."""
        na, dim = ua.shape
        if not self.lateral:
            if self._eye is None or self._eye.shape[0] != na * dim:
                k = np.arange(na * dim + 1, dtype=np.int32)
                self._eye = sp.csc_matrix((np.ones(na * dim), k[:-1], k),
                                          shape=(na * dim, na * dim))
            return self._eye, -(ua / self.scale).ravel()
        if g is None:
            nrm = np.linalg.norm(ua, axis=1)
            g = ua / np.where(nrm > 0, nrm, 1.0)[:, None]
        # its upper triangle in CSC, block by block: column j of block b holds rows b d..b d+j
        iu, ju = _upper_pattern(dim)
        if self._tri_pattern is None or self._tri_pattern[0] != na:
            rows = (np.arange(na)[:, None] * dim + iu).ravel().astype(np.int32)
            indptr = np.zeros(na * dim + 1, dtype=np.int32)
            np.cumsum(np.tile(np.bincount(ju, minlength=dim), na), out=indptr[1:])
            self._tri_pattern = (na, rows, indptr)
        _, rows, indptr = self._tri_pattern
        w, ub = self.lateral, ua / self.scale
        if dim == 2:  # the 2 x 2 blocks written out (the same numbers as the general case)
            g0, g1 = g[:, 0], g[:, 1]
            wg0, wg1 = w * g0, w * g1
            w00, w11 = (1 + w) - wg0 * g0, (1 + w) - wg1 * g1
            w01, w10 = 0.0 - wg0 * g1, 0.0 - wg1 * g0
            data = np.stack([w00, w01, w11], axis=1).ravel()
            q = -np.stack([w00 * ub[:, 0] + w01 * ub[:, 1],
                           w10 * ub[:, 0] + w11 * ub[:, 1]], axis=1).ravel()
        else:
            W = (1 + w) * np.eye(dim)[None] - w * g[:, :, None] * g[:, None]
            data = W[:, iu, ju].ravel()
            q = -np.einsum("nij,nj->ni", W, ub).ravel()
        return sp.csc_matrix((data, rows, indptr), shape=(na * dim, na * dim)), q

    def _solve_local(self, u0: np.ndarray, active: np.ndarray, rows: _Rows,
                     count: bool = True) -> np.ndarray:
        """Decentralized: each active vehicle's own program (its shares of the pairs, its
        obstacles, the ball |u| <= s), solved exactly by :func:`trajopt.safety.local.project`
        -- first asking for the buffer, then (where that is infeasible) without it.
        ``count``: add the programs to ``qp_solves`` (not for the centralized fallback)."""
        n, dim = u0.shape
        col = np.full(n, -1)
        col[active] = np.arange(len(active))
        use = np.flatnonzero(col[rows.va] >= 0)
        use = use[np.argsort(rows.va[use], kind="stable")]
        owner = col[rows.va[use]]
        start = np.searchsorted(owner, np.arange(len(active)))
        slot = np.arange(len(use)) - start[owner]
        m = int(slot.max(initial=-1)) + 1
        s = self.s[active]
        A = np.zeros((len(active), m, dim))
        A[..., 0] = 1.0
        valid = np.zeros((len(active), m), bool)
        A[owner, slot] = rows.ca[use]
        valid[owner, slot] = True
        p = u0[active]
        out = np.zeros_like(p)
        todo = np.ones(len(active), bool)
        B = np.zeros((len(active), m))  # the bounds each vehicle's answer met
        for bounds in (rows.bb[use], np.minimum(rows.bb[use], rows.b[use])):
            b = np.repeat(-1e3 * s[:, None], m, axis=1)
            b[owner, slot] = bounds
            idx = np.flatnonzero(todo)
            sol, ok = project(p[idx], A[idx], b[idx], valid[idx], s[idx])
            out[idx[ok]] = sol[ok]
            B[idx[ok]] = b[idx[ok]]
            todo[idx[ok]] = False
            if count:
                self.stats["qp_solves"] += len(idx)
            if not todo.any():
                break
        if self.slide and count:
            out = self._slide(p, out, A, B, valid, ~todo)
        return out

    def _slide(self, p: np.ndarray, out: np.ndarray, A: np.ndarray, B: np.ndarray,
               valid: np.ndarray, solved: np.ndarray) -> np.ndarray:
        """Decentralized sliding: a vehicle whose nearest step ``out`` is shorter than
        ``slide`` times its desired step ``p`` takes instead the step of most
        progress along ``p`` within the same program (no longer than ``p``): the
        projection of a far point ``SLIDE_FAR p`` (for a far point the nearest feasible
        point maximises the progress ``p . u``, ties broken by nearness)."""
        lp = np.linalg.norm(p, axis=1)
        lo = np.linalg.norm(out, axis=1)
        idx = np.flatnonzero(solved & (lp > 0) & (lo < self.slide * lp))
        if not len(idx):
            return out
        sol, ok = project(SLIDE_FAR * p[idx], A[idx], B[idx], valid[idx], lp[idx])
        better = ok & (np.einsum("kd,kd->k", sol, p[idx]) > np.einsum(
            "kd,kd->k", out[idx], p[idx]))
        self.stats["slid"] += int(better.sum())
        out[idx[better]] = sol[better]
        return out

    # -- exactness ----------------------------------------------------------------------
    def _repair(self, x: np.ndarray, u: np.ndarray, rows: _Rows) -> np.ndarray:
        """Make ``u`` exactly safe: onto the ball, then each group with a violated row
        scaled to the largest feasible fraction of its steps, then the judge's check."""
        nu = np.linalg.norm(u, axis=1)
        tiny = nu <= 1e-12 * self.s  # the QP's round-off
        u[tiny] = 0.0
        nu[tiny] = 0.0
        u = clip(u, self.s, nu)
        slope = rows.slope(u)
        bad = slope < rows.b
        if bad.any():
            # row k at fraction a: a * slope_k >= b_k, b_k <= 0: holds for a <= b/slope
            frac = np.ones(len(x))
            alpha = np.clip(rows.b[bad] / slope[bad] * (1 - 1e-9), 0.0, 1.0)
            np.minimum.at(frac, rows.group[bad], alpha)
            self.stats["scaled_groups"] += int((frac < 1).sum())
            u *= frac[rows.vehicle_group][:, None]
        return self._verify(x, u, rows)

    def _verify(self, x: np.ndarray, u: np.ndarray, rows: _Rows) -> np.ndarray:
        """Check the new positions as the judge does; a failing group holds still."""
        ij = rows.ij
        i, j = ij[:, 0], ij[:, 1]
        d0 = rows.diff  # x_i - x_j
        need = np.minimum(rows.R, rows.d)
        d_obs0 = self.pieces.nearest(x)[1] if self.pieces.count else None
        for _ in range(len(x) + 1):
            xn = x + u
            fail_p = min_norm_on_segments(d0, xn.take(i, axis=0) - xn.take(j, axis=0)) < need
            if d_obs0 is None and not fail_p.any():
                return u
            fail = np.zeros(len(x), bool)
            fail[ij[fail_p].ravel()] = True
            if d_obs0 is not None:
                # the distance to a convex piece is convex along the segment; the half-space
                # (kept above) holds between the ends: check the ends
                d1 = self.pieces.nearest(xn)[1]
                fail |= ((d1 < np.minimum(self.r[:, None], d_obs0)) &
                         (self.r[:, None] > 0)).any(axis=1)
            if not fail.any():
                return u
            stop = np.isin(rows.vehicle_group, rows.vehicle_group[fail])
            if not (u[stop] != 0).any():
                return u
            u[stop] = 0.0
            self.stats["stopped_groups"] += int(len(np.unique(rows.vehicle_group[fail])))
        return u


def _components(ij: np.ndarray, n: int) -> np.ndarray:
    """Connected component of each of ``n`` vehicles (n,) in the graph of the pairs ``ij``
    (P, 2): the label of a component is its smallest vehicle index.

    Union by pointer jumping (NumPy, vectorised): every round hooks the root of each
    pair's larger root onto the smaller one, then shortcuts every vehicle to its root; a
    component with r roots has at most r / 2 after a round (each root hooks or is hooked
    onto), so O(log n) rounds of O(P) work, without building a sparse graph."""
    p = np.arange(n)
    if not len(ij):
        return p
    i, j = ij[:, 0], ij[:, 1]
    while True:
        pi, pj = p[i], p[j]
        differ = pi != pj
        if not differ.any():
            return p
        pi, pj = pi[differ], pj[differ]
        np.minimum.at(p, np.maximum(pi, pj), np.minimum(pi, pj))
        while True:  # shortcut to the roots (labels only decrease: this ends)
            pp = p[p]
            if np.array_equal(pp, p):
                break
            p = pp


@cache
def _upper_pattern(dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of a dim x dim block's upper triangle, column by column."""
    iu, ju = np.triu_indices(dim)
    order = np.lexsort((iu, ju))  # column-major
    return iu[order], ju[order]


class _ConstraintMatrix:
    """The QP's A (CSC), built straight in CSC (no COO or CSR detour): row k < P has
    ``ca[k]`` at vehicle ``ca_col[k]``'s columns and, when ``cb_col[k] >= 0``, ``cb[k]`` at
    ``cb_col[k]``'s; then the step-polytope rows (:meth:`matrix`). The pair rows' entries
    are sorted by vehicle once, for every round of the QP."""

    def __init__(self, ca_col: np.ndarray, cb_col: np.ndarray, ca: np.ndarray,
                 cb: np.ndarray, na: int, dim: int) -> None:
        two = np.flatnonzero(cb_col >= 0)
        self.nr, self.na, self.dim = len(ca_col), na, dim
        veh = np.concatenate([ca_col, cb_col[two]])
        row = np.concatenate([np.arange(len(ca_col)), two])
        order = np.argsort(veh * max(len(ca_col), 1) + row)  # by vehicle, then row
        self.veh, self.row = veh[order], row[order]
        self.coef = np.concatenate([ca, cb.take(two, axis=0)]).take(order, axis=0)
        self.cnt = np.bincount(self.veh, minlength=na)  # pair entries of each vehicle
        first = np.zeros(na, dtype=np.int64)
        np.cumsum(self.cnt[:-1], out=first[1:])
        self.within = np.arange(len(self.veh)) - first[self.veh]  # rank in its vehicle

    def matrix(self, C: np.ndarray, owner: np.ndarray, rank: np.ndarray) -> sp.csc_matrix:
        """A with the step-polytope rows ``C`` (nc, dim) appended, row k on vehicle
        ``owner[k]``'s columns, each vehicle's rows consecutive (``rank``: the place of row
        k among its vehicle's); every column lists its rows in increasing order, as scipy's
        own conversion gives them (explicit zeros kept)."""
        na, dim, nr = self.na, self.dim, self.nr
        cnt_poly = np.bincount(owner, minlength=na)
        cnt = self.cnt + cnt_poly  # entries in each of the vehicle's dim columns
        indptr = np.zeros(na * dim + 1, dtype=np.int32)
        np.cumsum(np.repeat(cnt, dim), out=indptr[1:])
        start = indptr[:-1:dim]  # the vehicle's first column
        k = np.arange(dim)[None, :]
        pos_p = (start[self.veh] + self.within)[:, None] + k * cnt[self.veh][:, None]
        pos_c = (start[owner] + self.cnt[owner] + rank)[:, None] + k * cnt[owner][:, None]
        indices = np.empty(indptr[-1], dtype=np.int32)
        data = np.empty(indptr[-1])
        indices[pos_p] = self.row[:, None]
        data[pos_p] = self.coef
        indices[pos_c] = (nr + np.arange(len(owner)))[:, None]
        data[pos_c] = C
        return sp.csc_matrix((data, indices, indptr), shape=(nr + len(owner), na * dim))


class _Rows:
    """The linear constraints of one step: row k is
    ``ca_k . u[va_k] + cb_k . u[vb_k] >= b_k`` (``vb_k = -1``: no second vehicle); ``bb``
    the QP's bounds (with the buffer); ``group`` of each row and ``vehicle_group`` of each
    vehicle (centralized: connected components of the pairs; decentralized: the vehicle
    itself); ``ij`` the candidate pairs."""

    def __init__(self, va, vb, ca, cb, b, bb, vehicle_group, ij, seg) -> None:
        self.va, self.vb, self.ca, self.cb, self.b, self.bb = va, vb, ca, cb, b, bb
        self.vehicle_group = vehicle_group
        self.group = vehicle_group[va]
        self.pairs, self.ij = len(ij), ij
        #: radii sums, distances and differences x_i - x_j of the pairs ``ij``
        self.R, self.d, self.diff = seg
        self._one = bool((vb < 0).any())  # rows with one vehicle (obstacles, shares)

    def shares(self) -> _Rows:
        """The decentralized programs' rows of these (centralized) rows: each pair row
        split into one row per vehicle with half of its bound, ``c_a . u_a >= b / 2`` and
        ``c_b . u_b >= b / 2`` (which add up to the pair row); one-vehicle rows as they
        are. Grouped by vehicle; ``ij`` and the segments are these rows'."""
        two = self.vb >= 0
        half = np.where(two, 0.5, 1.0)
        cat = np.concatenate
        va = cat([self.va, self.vb[two]])
        ca = cat([self.ca, np.compress(two, self.cb, axis=0)])
        b, bb = cat([self.b * half, self.b[two] / 2]), cat([self.bb * half, self.bb[two] / 2])
        n = len(self.vehicle_group)
        return _Rows(va, np.full(len(va), -1), ca, np.zeros_like(ca), b, bb, np.arange(n),
                     self.ij, (self.R, self.d, self.diff))

    def slope(self, u: np.ndarray) -> np.ndarray:
        """Left sides of the rows at steps ``u`` (n, d)."""
        if self._one:
            ub = np.vstack([u, np.zeros((1, u.shape[1]))]).take(self.vb, axis=0)  # -1: 0
        else:
            ub = u.take(self.vb, axis=0)
        return (np.einsum("kd,kd->k", self.ca, u.take(self.va, axis=0))
                + np.einsum("kd,kd->k", self.cb, ub))


def safe_replay(x: np.ndarray, radii: np.ndarray, max_step: np.ndarray,
                obstacles: Sequence[Obstacle] = (), margin: float = 1e-9,
                max_steps: int | None = None, tol: float | None = None,
                mode: str = "centralized") -> np.ndarray:
    """Replay a reference trajectory through the safety layer.

    Parameters
    ----------
    x
        Reference samples (K, n, d), metres; ``x[0]`` must be collision-free.
    radii, max_step, obstacles, margin
        As for :class:`SafetyFilter`.
    max_steps
        Step budget (default ``4 K``): the replay steps toward reference sample ``k`` while
        it lags, then toward ``k + 1``, and stops when every vehicle is at the last one.
    tol
        Distance at which a vehicle has reached a reference sample, metres (default
        ``1e-3 max(max_step)``: the QP's answers are accurate to about 1e-4 of a step).
    mode
        The filter's mode (``centralized`` or ``decentralized``).

    Returns
    -------
    (K', n, d): the replayed samples, ``[0]`` = ``x[0]``; collision-free on every segment
    by construction; the desired step of each vehicle is toward the next reference sample
    it has not reached.
    """
    x = np.asarray(x, float)
    K = x.shape[0]
    f = SafetyFilter(radii, max_step, obstacles, margin, mode=mode)
    out = [x[0].copy()]
    cur = x[0].copy()
    tol = 1e-3 * f.scale if tol is None else tol
    target = np.minimum(np.arange(1, K + 1), K - 1)
    idx = np.minimum(1, K - 1) * np.ones(len(cur), int)
    budget = max_steps if max_steps is not None else 4 * K
    for _ in range(budget):
        goal = x[idx, np.arange(len(cur))]
        u_des = goal - cur
        u = f.filter(cur, u_des)
        cur = cur + u
        out.append(cur.copy())
        reached = np.linalg.norm(x[idx, np.arange(len(cur))] - cur, axis=1) <= tol
        idx = np.where(reached, target[idx], idx)
        if (idx == K - 1).all() and np.linalg.norm(cur - x[-1], axis=1).max() <= tol:
            break
    return np.array(out)
