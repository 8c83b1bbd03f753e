"""Convex polytope obstacles with exact distances (2D polygons, 3D polyhedra).

A :class:`ConvexObstacle` is one convex polytope held in both representations: its
vertices (the convex hull of what the file gives) and its half-spaces ``A y <= c`` with
unit normals, plus the hull's edges. Oriented boxes, convex polyhedra given by vertices or
by half-spaces, in 2D and 3D, all become one.

Distances are exact (closed form, no sampling, no bounding spheres), in metres:

- point to polytope: 0 inside (every ``A p - c <= 0``); otherwise the nearest point lies in
  the relative interior of a face (the projection onto a facet plane that lands in the
  polytope), or on an edge (which includes the vertices). All candidates are points of
  the polytope and the true nearest point is among them, so the minimum is exact.
- segment to polytope: 0 when the segment meets the polytope (Cyrus-Beck clipping against
  the half-spaces); otherwise the closest pair has an end point of the segment (point to
  polytope) or lies on the segment and an edge of the polytope (segment-segment closest
  points, in closed form). A closest pair with the segment's interior point opposite a
  facet's interior would need the segment parallel to that facet, and then the same
  distance is also reached at a segment end or on the facet's boundary.

Axis-aligned boxes (:class:`trajopt.models.problem.BoxObstacle`) use the same code through
:func:`box_polytope`.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

#: Feasibility tolerance of the face-projection test, metres.
_TOL = 1e-10
#: Points per chunk in the vectorised distances (bounds memory).
_CHUNK = 4096


@dataclass(frozen=True, kw_only=True, eq=False)
class ConvexObstacle:
    """A static convex polytope in 2D (polygon) or 3D (polyhedron), metres.

    Attributes
    ----------
    name
        Its name in the file.
    vertices
        Hull vertices, shape (m, d).
    normals, offsets
        The half-spaces ``normals @ y <= offsets`` (unit normals (f, d), offsets (f,))
        whose intersection is the polytope.
    edges
        Index pairs (e, 2) into ``vertices``: the hull's edges (in 3D the edges of its
        triangulated facets, some of which are facet diagonals -- points of the surface,
        harmless as distance candidates).
    kind
        What the file gave: ``"oriented_box"``, ``"polyhedron"`` or ``"polygon"``.
    """

    name: str
    vertices: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray
    edges: np.ndarray
    kind: str = "polyhedron"

    @property
    def dim(self) -> int:
        """2 or 3."""
        return int(self.vertices.shape[1])

    @property
    def center(self) -> np.ndarray:
        """Mean of the vertices, metres (a point inside)."""
        return self.vertices.mean(axis=0)

    @property
    def bounding_radius(self) -> float:
        """Largest distance from :attr:`center` to a vertex, metres."""
        return float(np.linalg.norm(self.vertices - self.center, axis=1).max())

    @property
    def lo(self) -> np.ndarray:
        """Lower corner of the axis-aligned bounding box, metres."""
        return self.vertices.min(axis=0)

    @property
    def hi(self) -> np.ndarray:
        """Upper corner of the axis-aligned bounding box, metres."""
        return self.vertices.max(axis=0)

    # -- the obstacle protocol (trajopt.models.problem.Obstacle) ---------------------------
    def distance(self, p: np.ndarray) -> float:
        """Distance from point ``p`` (d,) to the polytope (0 inside), metres."""
        return float(point_nearest(np.asarray(p, float)[None], self)[0][0])

    def segments_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Distance (m,) from each segment ``a[k]``-``b[k]`` (m, d) to it (0 where they
        meet), metres."""
        return segment_nearest(np.asarray(a, float), np.asarray(b, float), self)[0]

    def nearest(self, p: np.ndarray) -> tuple[np.ndarray, float]:
        """Nearest point of the polytope to ``p`` and its distance, metres."""
        d, q = point_nearest(np.asarray(p, float)[None], self)
        return q[0], float(d[0])

    def pieces(self) -> list[np.ndarray]:
        """Vertex arrays of the convex pieces whose union it is: itself."""
        return [np.asarray(self.vertices, float)]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Corners (lo, hi) (d,) of its axis-aligned bounding box, metres."""
        return self.lo, self.hi

    def as_box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """None: a polytope is measured as a polytope (even an axis-aligned one)."""
        return None

    def convex_parts(self) -> list[ConvexObstacle]:
        """Convex obstacles whose union it is: itself."""
        return [self]

    def segments_separation(self, a: np.ndarray, b: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A plane separating each segment ``a[k]``-``b[k]`` (m, d) from the polytope,
        through its point nearest the segment: distances along the normal (m,) (0 where
        they meet), unit normals (m, d) from the nearest polytope point towards the
        segment (where they meet: from the centre towards the segment's midpoint) and
        the polytope's nearest points (m, d), metres."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        _, p, q = segment_nearest(a, b, self)
        nrm = unit_or(p - q, 0.5 * (a + b) - self.center)
        return np.einsum("md,md->m", nrm, p - q), nrm, q

    def nearest_on_pieces(self, x: np.ndarray) -> np.ndarray:
        """Nearest points (n, 1, d) of the polytope to each position of ``x`` (n, d)
        (the position itself inside), metres."""
        return point_nearest(x, self)[1][:, None, :]


def _frozen(a: np.ndarray, dtype: type = float) -> np.ndarray:
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


def from_vertices(name: str, points: np.ndarray, kind: str = "polyhedron"
                  ) -> ConvexObstacle:
    """The convex hull of ``points`` (m, d), d = 2 or 3, as a :class:`ConvexObstacle`.

    Raises ValueError when the points span less than d dimensions (no interior)."""
    from scipy.spatial import ConvexHull, QhullError

    pts = np.asarray(points, float)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3) or pts.shape[0] < pts.shape[1] + 1:
        raise ValueError(f"need at least {pts.shape[-1] + 1} points in 2D or 3D")
    try:
        hull = ConvexHull(pts)
    except QhullError as e:
        raise ValueError("the points are flat (they span no area or volume)") from e
    if hull.volume <= 1e-15:
        raise ValueError("the points are flat (they span no area or volume)")
    keep = np.asarray(hull.vertices)
    index = {int(v): k for k, v in enumerate(keep)}
    V = pts[keep]
    eq = hull.equations  # n . y + e <= 0, unit n
    rounded = np.round(eq, 9)
    _, first = np.unique(rounded, axis=0, return_index=True)
    eq = eq[np.sort(first)]
    edges = set()
    for simplex in hull.simplices:
        s = [index[int(v)] for v in simplex]
        for i in range(len(s)):
            for j in range(i + 1, len(s)):
                edges.add((min(s[i], s[j]), max(s[i], s[j])))
    return ConvexObstacle(name=name, vertices=_frozen(V), normals=_frozen(eq[:, :-1]),
                          offsets=_frozen(-eq[:, -1]),
                          edges=_frozen(sorted(edges), int).reshape(-1, 2), kind=kind)


def from_halfspaces(name: str, A: np.ndarray, c: np.ndarray) -> ConvexObstacle:
    """The bounded polytope ``A y <= c`` (A (f, d), c (f,)) as a :class:`ConvexObstacle`.

    An interior point comes from a linear program (the Chebyshev centre); raises
    ValueError when the set is empty, flat or unbounded."""
    from scipy.optimize import linprog
    from scipy.spatial import HalfspaceIntersection

    A = np.asarray(A, float)
    c = np.asarray(c, float)
    norms = np.linalg.norm(A, axis=1)
    if (norms <= 0).any():
        raise ValueError("a half-space has a zero normal")
    d = A.shape[1]
    # maximise t: A y + t |a| <= c, bounded box to detect unboundedness separately
    res = linprog(np.r_[np.zeros(d), -1.0], A_ub=np.c_[A, norms], b_ub=c,
                  bounds=[(None, None)] * d + [(0, None)], method="highs")
    if res.status == 3:
        raise ValueError("the half-spaces do not bound a finite region")
    if res.status != 0 or res.x[-1] <= 1e-12:
        raise ValueError("the half-spaces have no common interior (empty or flat)")
    interior = res.x[:d]
    for k in range(d):  # bounded: every coordinate has a finite min and max
        for sgn in (1.0, -1.0):
            r = linprog(sgn * np.eye(d)[k], A_ub=A, b_ub=c, bounds=[(None, None)] * d,
                        method="highs")
            if r.status == 3:
                raise ValueError("the half-spaces do not bound a finite region")
    hs = HalfspaceIntersection(np.c_[A, -c], interior)
    return from_vertices(name, hs.intersections, kind="polyhedron")


def rotation_2d(angle: float) -> np.ndarray:
    """Rotation matrix (2, 2) by ``angle`` radians (counter-clockwise)."""
    ca, sa = np.cos(angle), np.sin(angle)
    return np.array([[ca, -sa], [sa, ca]])


def oriented_box(name: str, center: np.ndarray, half: np.ndarray, R: np.ndarray
                 ) -> ConvexObstacle:
    """A box of half side lengths ``half`` (d,) along the columns of the rotation ``R``
    (d, d) about ``center`` (d,), metres."""
    center = np.asarray(center, float)
    half = np.asarray(half, float)
    d = center.size
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * d, indexing="ij")).reshape(d, -1).T
    return from_vertices(name, center + (signs * half) @ np.asarray(R, float).T,
                         kind="oriented_box")


_BOXES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def box_polytope(box: object) -> ConvexObstacle:
    """An axis-aligned box (anything with ``lo``, ``hi``) as a :class:`ConvexObstacle`
    (cached per box object)."""
    try:
        return _BOXES[box]
    except (KeyError, TypeError):
        pass
    lo, hi = np.asarray(box.lo, float), np.asarray(box.hi, float)
    out = oriented_box(getattr(box, "name", "box"), (lo + hi) / 2, (hi - lo) / 2,
                       np.eye(lo.size))
    try:
        _BOXES[box] = out
    except TypeError:
        pass
    return out


# -- exact distances --------------------------------------------------------------------
def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def min_norm_on_segments(d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """Minimum of ``|d0 + s (d1 - d0)|`` over ``s`` in [0, 1], for stacked vectors.

    Parameters
    ----------
    d0, d1
        Shape (..., d): the relative position of two linearly moving points at the start
        and the end of an interval (or of a fixed point from a segment's two ends).

    Returns
    -------
    ndarray, shape (...): the closest approach during the interval.
    """
    e = d1 - d0
    ee = np.einsum("...i,...i->...", e, e)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(ee > 0, -np.einsum("...i,...i->...", d0, e) / ee, 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(d0 + s[..., None] * e, axis=-1)


def closest_on_segments(d0: np.ndarray, d1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Point of each segment ``d0``-``d1`` (..., d) nearest the origin and its norm, metres
    (the minimiser of :func:`min_norm_on_segments`)."""
    e = d1 - d0
    ee = np.einsum("...i,...i->...", e, e)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(ee > 0, -np.einsum("...i,...i->...", d0, e) / ee, 0.0)
    s = np.clip(s, 0.0, 1.0)
    c = d0 + s[..., None] * e
    return c, np.linalg.norm(c, axis=-1)


#: Vectors shorter than this have no direction of their own (:func:`unit_or`), metres.
SHORT_VECTOR = 1e-9
#: Fallback vectors shorter than this are replaced by the first axis, metres.
SHORT_FALLBACK = 1e-12


def unit_or(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rows of ``v`` (m, d) normalised; rows shorter than :data:`SHORT_VECTOR` take the
    direction of ``fallback`` (m, d), and where that is shorter than
    :data:`SHORT_FALLBACK` too, the first axis (deterministic)."""
    nv = np.linalg.norm(v, axis=1, keepdims=True)
    nf = np.linalg.norm(fallback, axis=1, keepdims=True)
    f = np.where(nf > SHORT_FALLBACK, fallback / np.maximum(nf, 1e-300), 0.0)
    f[nf[:, 0] <= SHORT_FALLBACK, 0] = 1.0
    return np.where(nv > SHORT_VECTOR, v / np.maximum(nv, 1e-300), f)


def closest_segment_segment(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of segments ``p1 q1`` and ``p2 q2`` (broadcast shapes (..., d)), in
    closed form (the clamped solution of the 2x2 normal equations, Ericson 2005, 5.1.9):
    returns (point on the first, point on the second)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    c, b = _dot(d1, r), _dot(d1, d2)
    eps = 1e-300
    denom = a * e - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(denom > 1e-14 * np.maximum(a * e, eps),
                     np.clip((b * f - c * e) / np.where(denom > 0, denom, 1.0), 0, 1), 0.0)
        t = np.where(e > eps, (b * s + f) / np.where(e > eps, e, 1.0), 0.0)
        s_lo = np.where(a > eps, np.clip(-c / np.where(a > eps, a, 1.0), 0, 1), 0.0)
        s_hi = np.where(a > eps, np.clip((b - c) / np.where(a > eps, a, 1.0), 0, 1), 0.0)
    s = np.where(t < 0, s_lo, np.where(t > 1, s_hi, s))
    s = np.where(e <= eps, s_lo, s)  # second segment a point: project onto the first
    t = np.clip(t, 0.0, 1.0)
    # first segment a point: t from the projection alone
    t = np.where(a <= eps, np.where(e > eps, np.clip(f / np.where(e > eps, e, 1.0), 0, 1),
                                    0.0), t)
    return p1 + s[..., None] * d1, p2 + t[..., None] * d2


def point_nearest(P: np.ndarray, poly: ConvexObstacle) -> tuple[np.ndarray, np.ndarray]:
    """Exact distances (N,) from points ``P`` (N, d) to the polytope (0 inside) and the
    nearest points of the polytope (N, d), metres (module docstring)."""
    P = np.atleast_2d(np.asarray(P, float))
    dist = np.empty(P.shape[0])
    near = np.empty_like(P)
    for s0 in range(0, P.shape[0], _CHUNK):
        sl = slice(s0, s0 + _CHUNK)
        dist[sl], near[sl] = _point_nearest(P[sl], poly)
    return dist, near


def _point_nearest(P: np.ndarray, poly: ConvexObstacle) -> tuple[np.ndarray, np.ndarray]:
    A, c, V, E = poly.normals, poly.offsets, poly.vertices, poly.edges
    h = P @ A.T - c  # (N, f) signed facet distances
    cands = [P[:, None, :]]
    ok = [(h <= 0).all(axis=1)[:, None]]
    if poly.dim == 3:  # facet interiors (in 2D the facets are the edges)
        q = P[:, None, :] - h[..., None] * A[None]  # (N, f, d)
        inside = (np.einsum("nfd,gd->nfg", q, A) - c <= _TOL).all(axis=-1)
        cands.append(q)
        ok.append(inside & (h > 0))
    e0, e1 = V[E[:, 0]], V[E[:, 1]]
    ev = e1 - e0
    t = np.clip(_dot(P[:, None, :] - e0[None], ev[None]) / _dot(ev, ev)[None], 0.0, 1.0)
    cands.append(e0[None] + t[..., None] * ev[None])
    ok.append(np.ones(t.shape, bool))
    Q = np.concatenate(cands, axis=1)
    D = np.where(np.concatenate(ok, axis=1), np.linalg.norm(Q - P[:, None, :], axis=-1),
                 np.inf)
    k = np.argmin(D, axis=1)
    rows = np.arange(P.shape[0])
    return D[rows, k], Q[rows, k]


def segment_nearest(a: np.ndarray, b: np.ndarray, poly: ConvexObstacle
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact distances (N,) from the segments ``a[k] b[k]`` (N, d) to the polytope (0 where
    they meet), with the closest points on the segments and on the polytope (N, d) each,
    metres (module docstring)."""
    a = np.atleast_2d(np.asarray(a, float))
    b = np.atleast_2d(np.asarray(b, float))
    dist = np.empty(a.shape[0])
    ps, qs = np.empty_like(a), np.empty_like(a)
    for s0 in range(0, a.shape[0], _CHUNK):
        sl = slice(s0, s0 + _CHUNK)
        dist[sl], ps[sl], qs[sl] = _segment_nearest(a[sl], b[sl], poly)
    return dist, ps, qs


def _segment_nearest(a: np.ndarray, b: np.ndarray, poly: ConvexObstacle
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A, c, V, E = poly.normals, poly.offsets, poly.vertices, poly.edges
    sa, sb = a @ A.T - c, b @ A.T - c  # (N, f)
    den = sb - sa
    with np.errstate(invalid="ignore", divide="ignore"):
        tstar = np.where(den != 0, -sa / np.where(den != 0, den, 1.0), 0.0)
    lo = np.maximum(0.0, np.where(den < 0, tstar, -np.inf).max(axis=1))
    hi = np.minimum(1.0, np.where(den > 0, tstar, np.inf).min(axis=1))
    hit = (lo <= hi) & ~((den == 0) & (sa > 0)).any(axis=1)
    da, qa = _point_nearest(a, poly)
    db, qb = _point_nearest(b, poly)
    e0, e1 = V[E[:, 0]], V[E[:, 1]]
    p_s, q_e = closest_segment_segment(a[:, None, :], b[:, None, :], e0[None], e1[None])
    de = np.linalg.norm(p_s - q_e, axis=-1)  # (N, e)
    k = np.argmin(de, axis=1)
    rows = np.arange(a.shape[0])
    D = np.stack([da, db, de[rows, k]], axis=1)
    P = np.stack([a, b, p_s[rows, k]], axis=1)
    Q = np.stack([qa, qb, q_e[rows, k]], axis=1)
    j = np.argmin(D, axis=1)
    dist, p, q = D[rows, j], P[rows, j], Q[rows, j]
    meet = a + np.clip(lo, 0, 1)[:, None] * (b - a)
    return (np.where(hit, 0.0, dist), np.where(hit[:, None], meet, p),
            np.where(hit[:, None], meet, q))


# -- walls with windows -------------------------------------------------------------------
def wall_boxes(lo: np.ndarray, hi: np.ndarray, windows: list[tuple[np.ndarray, np.ndarray]]
               ) -> list[tuple[np.ndarray, np.ndarray]]:
    """A wall (the axis-aligned slab ``lo``-``hi``, d = 2 or 3) with rectangular windows
    cut through it, as axis-aligned boxes (corner pairs) whose union is the wall minus the
    windows.

    The wall's normal is its thinnest axis; each window ``(wlo, whi)`` is a box whose
    extent along the normal is ignored (a window goes through the wall). The wall plane is
    cut into the grid of every window's edges, the free cells are joined into runs along
    the first in-plane axis, and equal runs of neighbouring rows are merged.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    d = lo.size
    normal = int(np.argmin(hi - lo))
    plane = [k for k in range(d) if k != normal]
    cuts = []
    for k in plane:
        c = {lo[k], hi[k]}
        for wlo, whi in windows:
            c |= {min(max(wlo[k], lo[k]), hi[k]), min(max(whi[k], lo[k]), hi[k])}
        cuts.append(np.array(sorted(c)))
    shape = [len(c) - 1 for c in cuts]
    free = np.ones(shape, bool)
    mids = [0.5 * (c[:-1] + c[1:]) for c in cuts]
    for wlo, whi in windows:
        inside = [(m > wlo[k]) & (m < whi[k]) for m, k in zip(mids, plane, strict=True)]
        if d == 2:
            free &= ~inside[0]
        else:
            free &= ~(inside[0][:, None] & inside[1][None, :])
    rects: list[tuple[list[float], list[float]]] = []  # in-plane (lo, hi) lists
    if d == 2:
        runs = _runs(free)
        rects = [([cuts[0][i]], [cuts[0][j]]) for i, j in runs]
    else:
        rows = [_runs(free[:, v]) for v in range(shape[1])]  # runs along plane[0]
        open_: dict[tuple[int, int], int] = {}  # run -> starting row
        for v in range(shape[1] + 1):
            cur = set(rows[v]) if v < shape[1] else set()
            for run in list(open_):
                if run not in cur:
                    v0 = open_.pop(run)
                    rects.append(([cuts[0][run[0]], cuts[1][v0]],
                                  [cuts[0][run[1]], cuts[1][v]]))
            for run in cur:
                open_.setdefault(run, v)
    out = []
    for rlo, rhi in rects:
        blo, bhi = lo.copy(), hi.copy()
        for k, a, b in zip(plane, rlo, rhi, strict=True):
            blo[k], bhi[k] = a, b
        out.append((blo, bhi))
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs [i, j) of True in a 1D mask."""
    out, i = [], None
    for k, m in enumerate(list(mask) + [False]):
        if m and i is None:
            i = k
        elif not m and i is not None:
            out.append((i, k))
            i = None
    return out


def segment_box_distance(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray
                         ) -> np.ndarray:
    """Exact distance from segments ``a``-``b`` to axis-aligned boxes ``lo``-``hi``
    (all broadcast to (..., d)), metres, in closed form.

    Along the segment ``p(s) = a + s (b - a)`` the squared distance is
    ``sum_k max(0, lo_k - p_k, p_k - hi_k)^2``: piecewise quadratic in s with knots where a
    coordinate crosses a face plane. On every piece the quadratic's minimiser (clipped to
    the piece) and the knots are the candidates; the least of them is the minimum.
    """
    a, b, lo, hi = np.broadcast_arrays(*(np.asarray(v, float) for v in (a, b, lo, hi)))
    e = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        knots = np.concatenate([(lo - a) / e, (hi - a) / e], axis=-1)
    knots = np.where(np.isfinite(knots), np.clip(knots, 0.0, 1.0), 0.0)
    zero = np.zeros(knots.shape[:-1] + (1,))
    knots = np.sort(np.concatenate([zero, zero + 1.0, knots], axis=-1), axis=-1)  # (..., K)
    mid = 0.5 * (knots[..., :-1] + knots[..., 1:])  # (..., K-1)
    p = a[..., None, :] + mid[..., None] * e[..., None, :]
    below, above = p < lo[..., None, :], p > hi[..., None, :]
    bound = np.where(below, lo[..., None, :], hi[..., None, :])
    act = below | above
    ea = np.where(act, e[..., None, :], 0.0)
    num = -np.einsum("...kd,...kd->...k", ea, np.where(act, a[..., None, :] - bound, 0.0))
    den = np.einsum("...kd,...kd->...k", ea, ea)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_star = np.where(den > 0, num / np.where(den > 0, den, 1.0), mid)
    s_star = np.clip(s_star, knots[..., :-1], knots[..., 1:])
    cand = np.concatenate([knots, s_star], axis=-1)  # (..., C)
    q = a[..., None, :] + cand[..., None] * e[..., None, :]
    gap = np.maximum(0.0, np.maximum(lo[..., None, :] - q, q - hi[..., None, :]))
    return np.sqrt(np.einsum("...cd,...cd->...c", gap, gap).min(axis=-1))
