"""A safety layer for vehicles on a sphere: one small QP per vehicle on its tangent plane.

Each vehicle ``i`` at the unit vector ``x`` moves by a tangent step ``u`` (``xᵀu = 0``,
``|u| <= r = tan δ``) to ``x' = (x + u)/|x + u|``, then along the shorter great-circle arc
``x -> x'`` (:func:`trajopt.maths.sphere_geometry.slerp`). The layer replaces a nominal step
``u_nom`` by the closest step that keeps every separation on the **whole arcs**, whatever
the other vehicles do within their own constraints. Why it is safe (proved here, tested
in tests/test_airspace_safety.py):

**Lemma 1 (caps are convex).** For a unit ``n`` and ``c >= 0``, if unit ``a, b`` (not
antipodal) satisfy ``nᵀa >= c`` and ``nᵀb >= c``, every point of the shorter arc between
them does. *Proof.* With ``ω = angle(a, b) < π``, the arc is
``x(θ) = (sin(ω-θ) a + sin θ b) / sin ω``, θ ∈ [0, ω]; both coefficients are >= 0 and
``sin(ω-θ) + sin θ = 2 sin(ω/2) cos(ω/2 - θ) >= 2 sin(ω/2) cos(ω/2) = sin ω``, so
``nᵀx(θ) >= c (sin(ω-θ) + sin θ)/sin ω >= c``. ∎

**Lemma 2 (separated caps).** If unit ``p, q`` satisfy ``nᵀp >= sin(β/2)`` and
``nᵀq <= -sin(β/2)``, then ``angle(p, q) >= β``. *Proof.* The angular distance of a unit
``z`` from the great circle ``nᵀz = 0`` is ``asin|nᵀz|``; the geodesic from p to q crosses
that circle (the signs differ) at some ``m``, so ``angle(p, q) = angle(p, m) + angle(m, q)
>= asin(nᵀp) + asin(-nᵀq) >= β``. ∎

Hence a pair (i, j) with the **bisector** ``n = (x^i - x^j)/|x^i - x^j|`` keeps its
separation β on the arcs of the step when ``nᵀx'^i >= sin(β/2)`` and
``-nᵀx'^j >= sin(β/2)``: by Lemma 1 each vehicle's whole arc stays in its own cap (its
start is there: ``nᵀx^i = sin(θ/2) >= sin(β/2)`` when the current angle θ >= β), and by
Lemma 2 the caps are β apart, at every instant, independently of the two speeds. The
conditions are each vehicle's own (decentralised, as the buffered Voronoi cells of
Zhou et al. 2017, here on the sphere), and holding still (``u = 0``) always meets them.

**Lemma 3 (linear on the tangent plane).** ``x' = (x + u)/sqrt(1 + |u|²)``, so
``nᵀx' >= s`` is ``nᵀu >= s sqrt(1 + |u|²) - nᵀx``, and with ``|u| <= r`` the *linear*
``nᵀu >= s sqrt(1 + r²) - nᵀx`` implies it (for ``s = 0``, a hemisphere, the linear form is
exact: ``nᵀx' >= 0 ⟺ nᵀ(x + u) >= 0``). In the 2-D tangent coordinates of x this is a
half-plane ``a·v <= b``: the program below is a 2-variable QP.

**Keep-out cones** (axis c, half-angle α, vehicle at angle φ >= α from c): the hemisphere
``mᵀz >= 0`` with ``m = -sin α c + cos α t`` (t the unit tangent at c towards x) contains x
(``mᵀx = sin(φ - α) >= 0``) and touches the cone only on its rim, so by Lemma 1 an arc
with both ends in it keeps angle >= α from c; by Lemma 3 the constraint is linear and exact.

**Pairs and cones out of reach** are left out: with steps of at most δ the angle of a
pair changes by at most 2δ over a step (at every instant, by the triangle inequality), and
a vehicle's angle to a cone axis by at most δ, so pairs with θ >= β + 2δ and cones with
φ >= α + δ cannot be violated during the step. Pairs in reach are found with a k-d tree
on the unit vectors (chord radius ``2 sin((β + 2δ)/2)``).

**The QP** ``min |v - v_nom|²  s.t.  A v <= b, |v| <= r`` in two variables is solved
exactly and vectorised over the team by enumerating its KKT candidates: the unconstrained
point, the projections on each line, the vertices of two lines, and the intersections of
each line with the circle ``|v| = r`` (a single active constraint is the closed-form
projection). The chosen step is then re-checked exactly on the normalised positions;
a vehicle whose step fails (rounding, an empty polygon) holds still, which is always safe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

#: Added by the planners to every separation they pass to this layer, rad (0.25 m on the
#: Earth): the layer's contacts are exact, and the metrics' certified bound (accurate to
#: ~1e-8 rad) must not report them below β.
PAIR_PAD = 4e-8
#: Added to every sin(β/2) in the exact re-check, dimensionless (floating-point margin).
CHECK_MARGIN = 1e-13
#: Feasibility tolerance of a KKT candidate in the 2-D program (tangent-plane units).
QP_TOL = 1e-12


def tangent_basis(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal tangent vectors (e1, e2), each (n, 3), at unit x (n, 3) with
    ``e1 × e2 = x`` (so (e1, e2) is "east, north" when e1 is east): right of a 2-D heading
    (h1, h2) is (h2, -h1)."""
    ref = np.where(np.abs(x[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(ref, x)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(x, e1)
    return e1, e2


def pairs_in_reach(x: np.ndarray, reach: float) -> np.ndarray:
    """Index pairs (P, 2), i < j, of unit vectors x (n, 3) less than ``reach`` rad apart
    (a superset by 1e-9 rad, via a k-d tree on the chords)."""
    if x.shape[0] < 2:
        return np.zeros((0, 2), int)
    chord = 2.0 * np.sin(min(reach + 1e-9, np.pi) / 2.0)
    pairs = cKDTree(x).query_pairs(chord, output_type="ndarray")
    return pairs.reshape(-1, 2).astype(int)


@dataclass
class Constraints:
    """Half-planes on the tangent steps: vehicle ``owner[k]`` must keep
    ``normal[k]ᵀ x' >= level[k]`` (unit normals (K, 3), levels (K,)); ``exact[k]`` marks
    the hemispheres (level 0), whose linear form needs no step-size term."""

    owner: np.ndarray
    normal: np.ndarray
    level: np.ndarray
    exact: np.ndarray

    @property
    def size(self) -> int:
        return int(self.owner.size)


def build_constraints(x: np.ndarray, pairs: np.ndarray, pair_beta: np.ndarray,
                      cones: list[tuple[np.ndarray, float]], reach: float) -> Constraints:
    """The bisector caps of the pairs (two rows each) and the tangent hemispheres of the
    cones within ``reach`` (rad) of their rim, for unit positions x (n, 3)."""
    owner, normal, level, exact = [], [], [], []
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        d = x[i] - x[j]
        nrm = d / np.linalg.norm(d, axis=1, keepdims=True)
        s = np.sin(pair_beta / 2.0)
        owner += [i, j]
        normal += [nrm, -nrm]
        level += [s, s]
        exact += [np.zeros(len(i), bool)] * 2
    for axis, half in cones:
        cos_phi = x @ axis
        phi = np.arccos(np.clip(cos_phi, -1.0, 1.0))
        near = np.flatnonzero(phi < half + reach + 1e-9)
        if near.size == 0:
            continue
        t = x[near] - cos_phi[near, None] * axis[None]
        tn = np.linalg.norm(t, axis=1, keepdims=True)
        t = t / np.maximum(tn, 1e-300)
        owner.append(near)
        normal.append(-np.sin(half) * axis[None] + np.cos(half) * t)
        level.append(np.zeros(near.size))
        exact.append(np.ones(near.size, bool))
    if not owner:
        return Constraints(np.zeros(0, int), np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool))
    return Constraints(np.concatenate(owner), np.concatenate(normal), np.concatenate(level),
                       np.concatenate(exact))


def _pad(c: Constraints, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row indices of each vehicle's constraints, padded: (idx (n, M), valid (n, M), M)."""
    counts = np.bincount(c.owner, minlength=n)
    M = int(counts.max(initial=0))
    order = np.argsort(c.owner, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(c.size) - starts[c.owner[order]]
    idx = np.zeros((n, max(M, 1)), int)
    valid = np.zeros((n, max(M, 1)), bool)
    idx[c.owner[order], slot] = order
    valid[c.owner[order], slot] = True
    return idx, valid, M


def solve_qp2(vn: np.ndarray, A: np.ndarray, b: np.ndarray, valid: np.ndarray,
              r: float) -> tuple[np.ndarray, np.ndarray]:
    """``min |v - vn|² s.t. A v <= b (where valid), |v| <= r`` for each of n vehicles.

    Parameters
    ----------
    vn : (n, 2) nominal steps; A : (n, M, 2), b : (n, M) half-planes; valid : (n, M);
    r : radius of the step disc.

    Returns
    -------
    (v (n, 2), found (n,)): the exact minimiser among the KKT candidates, and whether a
    feasible candidate existed (otherwise v = 0).
    """
    n, M = b.shape
    A = np.where(valid[..., None], A, 0.0)
    b = np.where(valid, b, 1.0)
    aa = np.einsum("nmk,nmk->nm", A, A)
    ok_line = valid & (aa > 1e-30)
    aa_s = np.where(ok_line, aa, 1.0)
    cands = [vn[:, None], np.zeros((n, 1, 2))]
    masks = [np.ones((n, 1), bool), np.ones((n, 1), bool)]
    # projections on each line
    viol = np.einsum("nmk,nk->nm", A, vn) - b
    cands.append(vn[:, None] - (viol / aa_s)[..., None] * A)
    masks.append(ok_line)
    # line ∩ circle
    p0 = (b / aa_s)[..., None] * A
    d2 = b * b / aa_s
    h = np.sqrt(np.maximum(r * r - d2, 0.0) / aa_s)
    t = np.stack([-A[..., 1], A[..., 0]], -1) * h[..., None]
    on = ok_line & (d2 <= r * r)
    cands += [p0 + t, p0 - t]
    masks += [on, on]
    # vertices of two lines
    if M >= 2:
        k, m = np.triu_indices(M, 1)
        ak, am, bk, bm = A[:, k], A[:, m], b[:, k], b[:, m]
        det = ak[..., 0] * am[..., 1] - ak[..., 1] * am[..., 0]
        good = ok_line[:, k] & ok_line[:, m] & (np.abs(det) > 1e-12 * np.sqrt(aa_s[:, k]
                                                                             * aa_s[:, m]))
        det_s = np.where(good, det, 1.0)
        vx = (bk * am[..., 1] - bm * ak[..., 1]) / det_s
        vy = (ak[..., 0] * bm - am[..., 0] * bk) / det_s
        cands.append(np.stack([vx, vy], -1))
        masks.append(good)
    C = np.concatenate(cands, axis=1)
    mask = np.concatenate(masks, axis=1)
    lhs = np.einsum("nmk,nck->ncm", A, C)
    feas = mask & (lhs <= b[:, None, :] + QP_TOL).all(axis=2)
    feas &= np.einsum("nck,nck->nc", C, C) <= r * r * (1 + 1e-12)
    cost = np.where(feas, np.einsum("nck,nck->nc", C - vn[:, None], C - vn[:, None]), np.inf)
    best = np.argmin(cost, axis=1)
    found = np.isfinite(cost[np.arange(n), best])
    v = np.where(found[:, None], C[np.arange(n), best], 0.0)
    return v, found


@dataclass
class FilterStats:
    """Per call: vehicles with at least one constraint, holding vehicles (no feasible
    or no exactly safe step), largest number of constraints of one vehicle."""

    constrained: int = 0
    holds: int = 0
    max_rows: int = 0


class TangentProgram:
    """One step's programs for the whole team, built once: tangent bases, the half-planes
    ``A v <= b`` of every vehicle (padded) and the step disc ``|v| <= tan δ``.

    Parameters
    ----------
    x : (n, 3) unit positions; cons : :func:`build_constraints`; max_step : δ, rad.
    """

    def __init__(self, x: np.ndarray, cons: Constraints, max_step: float) -> None:
        n = x.shape[0]
        self.x, self.cons, self.r = x, cons, float(np.tan(max_step))
        self.e1, self.e2 = tangent_basis(x)
        idx, valid, self.max_rows = _pad(cons, n)
        if cons.size == 0:  # one always-true dummy row keeps the shapes
            cons = Constraints(np.zeros(1, int), x[:1].copy(), np.full(1, -2.0),
                               np.ones(1, bool))
        nrm = cons.normal[idx]                                          # (n, M, 3)
        self.A = -np.stack([np.einsum("nmi,ni->nm", nrm, self.e1),
                            np.einsum("nmi,ni->nm", nrm, self.e2)], -1)
        lev = cons.level[idx] * np.where(cons.exact[idx], 1.0, np.sqrt(1.0 + self.r ** 2))
        self.b = np.einsum("nmi,ni->nm", nrm, x) - lev
        self.valid = valid & (cons.size > 0)
        self.pair_rows = self.valid & ~cons.exact[idx]
        self.has = self.valid.any(axis=1)

    def to2d(self, u: np.ndarray) -> np.ndarray:
        """Tangent vectors (n, 3) in the 2-D coordinates (n, 2)."""
        return np.stack([np.einsum("ni,ni->n", u, self.e1),
                         np.einsum("ni,ni->n", u, self.e2)], 1)

    def solve(self, vn: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """The QP's minimisers (len(rows), 2) for nominal steps ``vn`` of the vehicles
        ``rows`` (default all); unconstrained vehicles keep their nominal step."""
        rows = np.arange(self.x.shape[0]) if rows is None else rows
        v = vn.copy()
        h = self.has[rows]
        if h.any():
            sel = rows[h]
            v[h], _ = solve_qp2(vn[h], self.A[sel], self.b[sel], self.valid[sel], self.r)
        return v

    def ahead(self, vn: np.ndarray, cos_limit: float = 0.5) -> np.ndarray:
        """(n,) whether a pair constraint lies within acos(cos_limit) of the heading."""
        speed = np.linalg.norm(vn, axis=1)
        head = vn / np.maximum(speed, 1e-300)[:, None]
        adir = self.A / np.maximum(np.linalg.norm(self.A, axis=-1, keepdims=True), 1e-300)
        near = self.pair_rows & (np.einsum("nmk,nk->nm", adir, head) > cos_limit)
        return near.any(axis=1) & (speed > 0)

    def step(self, v: np.ndarray) -> tuple[np.ndarray, FilterStats]:
        """Next unit positions (n, 3) for 2-D steps v (n, 2), re-checked exactly on the
        normalised positions (Lemmas 1-3) and against the step bound (the pairs out of
        reach rely on it): a vehicle whose step fails holds still."""
        x_next = _normalize(self.x + v[:, :1] * self.e1 + v[:, 1:] * self.e2)
        c = self.cons
        bad = np.einsum("nk,nk->n", v, v) > (self.r * (1 + 1e-9)) ** 2  # the step bound δ
        if c.size:
            ok = (np.einsum("ki,ki->k", c.normal, x_next[c.owner])
                  >= c.level + np.where(c.exact, 0.0, CHECK_MARGIN))
            bad[c.owner[~ok]] = True
        x_next[bad] = self.x[bad]
        return x_next, FilterStats(int(self.has.sum()), int(bad.sum()), self.max_rows)


def rotate_right(v: np.ndarray, turn: np.ndarray | float) -> np.ndarray:
    """2-D vectors (n, 2) turned clockwise (to the right) by ``turn`` rad."""
    c, s = np.cos(turn), np.sin(turn)
    return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], 1)


def filter_steps(x: np.ndarray, u_nom: np.ndarray, cons: Constraints, max_step: float,
                 turn: np.ndarray | float | None = None
                 ) -> tuple[np.ndarray, FilterStats, np.ndarray]:
    """The safe next positions of the module docstring.

    Parameters
    ----------
    x : (n, 3) unit positions; u_nom : (n, 3) nominal tangent steps (norm <= tan δ);
    cons : the constraints (:func:`build_constraints`); max_step : δ, rad;
    turn : angle(s) (rad) by which a vehicle turns its nominal step to the right when a
        pair constraint lies ahead (:meth:`TangentProgram.ahead`): the right-hand rule
        that lets head-on and crossing encounters pass (None: no turn).

    Returns
    -------
    (x_next (n, 3) unit, stats, turned (n,) bool).
    """
    prog = TangentProgram(x, cons, max_step)
    vn = prog.to2d(u_nom)
    turned = np.zeros(x.shape[0], bool)
    if turn is not None:
        turned = prog.ahead(vn)
        vn = np.where(turned[:, None], rotate_right(vn, turn), vn)
    x_next, stats = prog.step(prog.solve(vn))
    return x_next, stats, turned


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)
