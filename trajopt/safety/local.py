"""Building blocks of the safety layer (:mod:`trajopt.safety.positions`): static obstacles as convex
pieces, the step polytopes, and many tiny QPs at once solved exactly (the per-vehicle
programs of the decentralized mode).

Each problem ``k`` of a batch is::

    minimise |u - p_k|^2   subject to   a_kj . u >= b_kj (j valid),   |u| <= s_k

in 2D or 3D, with unit normals ``a_kj``. The feasible set is convex, so the answer is the
projection of ``p_k`` onto it, which satisfies the KKT conditions with some active set of
at most ``d`` constraints (the ball counts as one). The answer is therefore among the
nearest points of ``p_k`` on the intersections of at most ``d`` constraint boundaries:
``p`` itself; ``p`` on the sphere; on one plane; on one plane and the sphere; on two
planes (2D: their vertex); 3D: on two planes and the sphere, on three planes (a vertex).
All these candidates are formed at once (NumPy, padded to the largest number of
constraints in the batch); the feasible one nearest to ``p_k`` is the optimum. A problem
with no feasible candidate (an empty feasible set) is reported, not solved.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache
from itertools import combinations

import numpy as np

from trajopt.models.problem import Obstacle

#: Sides of the 2D step polygon (worst direction keeps cos(pi/m) of the step bound).
POLYGON_SIDES = 8
#: Feasibility tolerance of a candidate (relative to the ball radius).
TOL = 1e-12


@cache
def _combos(m: int, k: int) -> np.ndarray:
    """All k-subsets of range(m) as an (C, k) int array."""
    return np.array(list(combinations(range(m), k)), int).reshape(-1, k)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...d,...d->...", a, b)


def project(p: np.ndarray, A: np.ndarray, b: np.ndarray, valid: np.ndarray, s: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Solve the batch (module docstring).

    Parameters
    ----------
    p
        Points to project, shape (B, d), d = 2 or 3.
    A, b, valid
        Unit normals (B, m, d), bounds (B, m) and a mask (B, m) of the rows that exist.
    s
        Ball radii (B,), > 0.

    Returns
    -------
    (u, ok): the projections (B, d) (zeros where not ok) and whether a feasible
    candidate was found (B,).
    """
    B, m, d = A.shape
    cands = [p[:, None, :], (p * np.minimum(1.0, s / np.maximum(
        np.linalg.norm(p, axis=1), 1e-300))[:, None])[:, None, :]]
    if m:
        ap = _dot(A, p[:, None, :])  # (B, m)
        on_plane = p[:, None, :] + (b - ap)[..., None] * A
        cands.append(on_plane)
        # plane and sphere: the (d-2)-sphere of centre b a, radius sqrt(s^2 - b^2)
        rho = np.sqrt(np.maximum(s[:, None] ** 2 - b ** 2, 0.0))
        w = p[:, None, :] - ap[..., None] * A
        nw = np.linalg.norm(w, axis=-1, keepdims=True)
        w = np.where(nw > 1e-300, w / np.maximum(nw, 1e-300), _perpendicular(A))
        centre = b[..., None] * A
        cands += [centre + rho[..., None] * w, centre - rho[..., None] * w]
        cands += _pairs(p, A, b, s)
        if d == 3 and m >= 3:
            cands.append(_triples(A, b))
    U = np.concatenate(cands, axis=1)  # (B, C, d)
    finite = np.isfinite(U).all(axis=-1)
    U = np.where(finite[..., None], U, 0.0)
    slack = np.einsum("bcd,bmd->bcm", U, A) - b[:, None, :]
    tol = TOL * s[:, None]
    feas = finite & (np.where(valid[:, None, :], slack, 0.0) >= -tol[..., None]).all(-1)
    feas &= np.linalg.norm(U, axis=-1) <= s[:, None] * (1 + TOL)
    dist = np.where(feas, np.linalg.norm(U - p[:, None, :], axis=-1), np.inf)
    best = np.argmin(dist, axis=1)
    ok = np.isfinite(dist[np.arange(B), best])
    u = np.where(ok[:, None], U[np.arange(B), best], 0.0)
    return u, ok


def _perpendicular(A: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each row of ``A`` (..., d)."""
    if A.shape[-1] == 2:
        return np.stack([-A[..., 1], A[..., 0]], axis=-1)
    e = np.where((np.abs(A[..., :1]) < 0.9), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    c = np.cross(A, e)
    return c / np.maximum(np.linalg.norm(c, axis=-1, keepdims=True), 1e-300)


def _pairs(p: np.ndarray, A: np.ndarray, b: np.ndarray, s: np.ndarray) -> list[np.ndarray]:
    """Candidates on two planes: the nearest point of their intersection (2D: the vertex)
    and, in 3D, the two points where that line meets the sphere."""
    B, m, d = A.shape
    if m < 2:
        return []
    ij = _combos(m, 2)
    a1, a2 = A[:, ij[:, 0]], A[:, ij[:, 1]]
    b1, b2 = b[:, ij[:, 0]], b[:, ij[:, 1]]
    g = _dot(a1, a2)
    det = 1.0 - g ** 2
    bad = det < 1e-12
    det = np.where(bad, 1.0, det)

    def onto(q: np.ndarray) -> np.ndarray:  # nearest point of the line/vertex to q
        r1, r2 = b1 - _dot(a1, q), b2 - _dot(a2, q)
        l1, l2 = (r1 - g * r2) / det, (r2 - g * r1) / det
        out = q + l1[..., None] * a1 + l2[..., None] * a2
        return np.where(bad[..., None], np.nan, out)

    out = [onto(p[:, None, :])]
    if d == 3:
        q = onto(np.zeros_like(p)[:, None, :])  # closest point of the line to 0
        e = np.cross(a1, a2)
        e /= np.maximum(np.linalg.norm(e, axis=-1, keepdims=True), 1e-300)
        with np.errstate(invalid="ignore"):
            t = np.sqrt(s[:, None] ** 2 - _dot(q, q))  # nan when the line misses the ball
        out += [q + t[..., None] * e, q - t[..., None] * e]
    return out


def _triples(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3D vertices: the points on three planes (nan where they do not meet in a point)."""
    ijk = _combos(A.shape[1], 3)
    M = A[:, ijk]  # (B, C, 3, 3): rows are the normals
    rhs = b[:, ijk]
    det = np.linalg.det(M)
    ok = np.abs(det) > 1e-12
    M = np.where(ok[..., None, None], M, np.eye(3))
    u = np.linalg.solve(M, rhs[..., None])[..., 0]
    return np.where(ok[..., None], u, np.nan)


def _icosahedron() -> tuple[np.ndarray, float]:
    """Unit facet normals (20, 3) of an icosahedron with a vertex at +z, and the facet
    offset (its inradius over its circumradius)."""
    from scipy.spatial import ConvexHull

    g = (1 + 5 ** 0.5) / 2
    v = np.array([[0, s1, s2 * g] for s1 in (-1, 1) for s2 in (-1, 1)], float)
    v = np.vstack([v, np.roll(v, 1, axis=1), np.roll(v, 2, axis=1)])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    a = v[0]  # rotate vertex a onto +z (Householder reflection)
    w = a - np.array([0.0, 0.0, 1.0])
    v = v - 2 * np.outer(v @ w, w) / (w @ w)
    eq = ConvexHull(v).equations  # normal . y + offset <= 0
    return eq[:, :3], float(-eq[0, 3])


_ICO_N, _ICO_H = _icosahedron()
#: Facet normals of the 3D step polytope before it is turned (its vertex on +z).
ICO_NORMALS = _ICO_N


def step_polytope(directions: np.ndarray, facets: np.ndarray | None = None
                  ) -> tuple[np.ndarray, float]:
    """Facet normals of the step polytope of each vehicle, one vertex along its row of
    ``directions`` (n, d) (unit, or zero for any orientation).

    Returns (normals (n, m, d), h): vehicle ``i``'s polytope is ``c . u <= h s_i`` for its
    m normals ``c``; its vertices lie on the sphere of radius ``s_i``. ``facets``: only
    these facets (indices into the m), the same numbers as ``[:, facets]`` of the whole.
    """
    n, d = directions.shape
    if d == 2:
        m = POLYGON_SIDES
        k = np.arange(m) if facets is None else np.asarray(facets)
        base = np.arctan2(directions[:, 1], directions[:, 0])
        ang = base[:, None] + (2 * k + 1) * np.pi / m
        return np.stack([np.cos(ang), np.sin(ang)], axis=-1), float(np.cos(np.pi / m))
    normals = _ICO_N if facets is None else _ICO_N[np.asarray(facets)]
    e = directions.copy()
    e[np.linalg.norm(e, axis=1) < 0.5] = [0.0, 0.0, 1.0]
    w = np.array([0.0, 0.0, 1.0])[None, :] - e  # reflection taking +z to e
    ww = np.einsum("ij,ij->i", w, w)
    flip = ww > 1e-24
    cw = np.einsum("kj,ij->ik", normals, w)
    if flip.all():  # (every direction but +z itself; the same numbers as below)
        return normals[None] - 2 * cw[:, :, None] * w[:, None, :] / ww[:, None, None], _ICO_H
    c = np.broadcast_to(normals, (n, *normals.shape)).copy()
    c[flip] -= 2 * cw[flip, :, None] * w[flip, None, :] / ww[flip, None, None]
    return c, _ICO_H


def clip(u: np.ndarray, s: np.ndarray, nu: np.ndarray | None = None) -> np.ndarray:
    """Rows of ``u`` (n, d) longer than ``s`` (n,) shortened radially to just within it;
    ``nu``: the rows' lengths, when the caller has them (``norm(u, axis=1)``)."""
    nu = np.linalg.norm(u, axis=1) if nu is None else nu
    f = np.where(nu > s, s / np.where(nu > 0, nu, 1.0) * (1 - 1e-12), 1.0)
    return u * f[:, None]


class Pieces:
    """Static obstacles as convex pieces (circles/balls, boxes, polygon edges, convex
    polytopes), each obstacle answering for its own pieces
    (``nearest_on_pieces``, :data:`trajopt.models.problem.Obstacle`), in the obstacles'
    order."""

    def __init__(self, obstacles: Sequence[Obstacle]) -> None:
        self.obstacles = tuple(obstacles)
        #: how many obstacles there are (0: nothing to keep away from)
        self.count = len(self.obstacles)

    def nearest(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest points (n, m, d) of the m pieces to each position of ``x`` (n, d) and
        their distances (n, m), metres (0 on or inside a piece)."""
        qs = [o.nearest_on_pieces(x) for o in self.obstacles]
        q = np.concatenate(qs, axis=1) if qs else np.zeros((len(x), 0, x.shape[1]))
        return q, np.linalg.norm(x[:, None, :] - q, axis=-1)
