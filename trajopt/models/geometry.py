"""The clearance geometry: distances between vehicles moving on straight segments and to
static obstacles, and the candidate pairs that can come close (NumPy, vectorised).

This is the one place that measures clearance: the judge (:mod:`trajopt.metrics.positions`),
the safety layer's candidate search (:mod:`trajopt.safety.positions`), the SCP's cuts and
guard (:mod:`trajopt.formulations.positions_scp`), the sampling and corridor front ends,
the relax planner's obstacle cones and the recordings all call it.

Every distance is exact, in closed form:

- **pairs**: two vehicles moving linearly during an interval, from ``a_i`` to ``b_i`` and
  ``a_j`` to ``b_j``, have the relative position ``r(s) = (a_i - a_j) + s ((b_i - b_j) -
  (a_i - a_j))``, s in [0, 1]; its smallest norm is the projection of the origin on that
  segment, clipped (:func:`min_norm_on_segments`). The pair's clearance is that closest
  approach less the two radii.
- **obstacles**: each obstacle answers for itself (``segments_distance``,
  ``segments_separation``, ``nearest``: :data:`trajopt.models.problem.Obstacle`); there is
  no ``isinstance`` chain here.

**Candidate pairs** (:func:`ball_pairs`, :func:`swept_pairs`). A big team never measures
all n(n-1)/2 pairs: for a window of consecutive samples, every vehicle's positions on its
segments lie in the axis-aligned box of its samples (a box is convex and holds the
samples, hence the segments between them), so within the ball of centre ``c_i`` (the
box's centre) and radius ``h_i`` (half its diagonal). Two vehicles are then never closer
during the window than ``|c_i - c_j| - h_i - h_j``: a pair whose centres are farther apart
than ``h_i + h_j + reach_i + reach_j`` cannot come within ``reach_i + reach_j`` of each
other on any segment of the window. Those bounds are what the k-d tree
(:class:`scipy.spatial.cKDTree`) is queried with, so a pair left out provably cannot be
closer than the radius asked for; the exact closed form decides the pairs it returns.

All lengths in metres. "Segment" means the straight path a vehicle follows between two
consecutive samples; clearances are checked on these continuous segments, not only at
the samples.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from trajopt.maths import obstacles as _poly
from trajopt.models.problem import Obstacle

#: Closest approach of two linearly moving points over an interval (closed form):
#: :func:`trajopt.maths.obstacles.min_norm_on_segments`, the one implementation.
min_norm_on_segments = _poly.min_norm_on_segments
#: Point of a relative segment nearest the origin, and its norm (closed form).
closest_on_segments = _poly.closest_on_segments

#: Relative slack on the radii the k-d tree is queried with and the bound it is filtered
#: by, dimensionless: the rounding of a distance between centres (a few ulp) stays far
#: inside it, so a pair within the bound is never lost to rounding.
TREE_SLACK_REL = 1e-9
#: Absolute slack on the same radii, metres (a bound of 0: points that coincide).
TREE_SLACK_ABS = 1e-12
#: Intervals whose segments share one candidate search (one k-d tree per window).
WINDOW = 8
#: A vehicle whose swept ball (plus reach) is more than this multiple of the team's median
#: is queried on its own, so that one fast vehicle does not widen every vehicle's search.
FAST_FACTOR = 2.0
#: Starting threshold of the exact-minimum search, as a multiple of the largest radius
#: (:func:`pair_clearance_stats`): most runs have their closest pair within it.
START_RADII = 1.0
#: Fallback starting threshold for radius-free teams, metres.
START_ABS = 1e-3
#: Pair-intervals per chunk of :func:`all_pair_clearances` (its intermediate arrays stay
#: near 100 MB).
CHUNK_PAIRS = 2_000_000


def _slack(r: np.ndarray | float) -> np.ndarray | float:
    return r * (1.0 + TREE_SLACK_REL) + TREE_SLACK_ABS


_NO_PAIRS = np.zeros((0, 2), int)


# -- candidate pairs ---------------------------------------------------------------------
def close_pairs(points: np.ndarray, r: float) -> np.ndarray:
    """Pairs (P, 2) (i < j) of ``points`` (n, d) at most ``r`` metres apart, in the k-d
    tree's order (:meth:`scipy.spatial.cKDTree.query_pairs`)."""
    if len(points) < 2:
        return _NO_PAIRS
    return cKDTree(points).query_pairs(r, output_type="ndarray").reshape(-1, 2)


def ball_pairs(centres: np.ndarray, ext: np.ndarray) -> np.ndarray:
    """Every pair (i < j) of balls (centres (n, d), radii ``ext`` (n,), metres) that
    touch or overlap, ``|c_i - c_j| <= ext_i + ext_j`` (up to :data:`TREE_SLACK_REL`), sorted
    lexicographically, shape (P, 2); never all pairs unless they all meet.

    The slow balls (radius at most :data:`FAST_FACTOR` times the median) are paired by one
    k-d tree query at twice their largest radius; each fast ball queries the whole tree
    at its own radius plus the largest one. A meeting pair is found either way: two slow
    balls meet within twice the larger slow radius, a fast one within its radius plus
    its partner's. Balls with a non-finite centre or radius are paired with every ball
    (their distances are not numbers)."""
    c = np.asarray(centres, float)
    ext = np.asarray(ext, float)
    n = len(c)
    if n < 2:
        return _NO_PAIRS
    bad = ~(np.isfinite(c).all(axis=1) & np.isfinite(ext))
    good = np.flatnonzero(~bad)
    parts = []
    if good.size >= 2:
        cg, eg = c[good], ext[good]
        fast = eg > FAST_FACTOR * np.median(eg)
        slow = np.flatnonzero(~fast)
        if slow.size >= 2:
            pr = cKDTree(cg[slow]).query_pairs(_slack(2.0 * float(eg[slow].max())),
                                               output_type="ndarray")
            parts.append(good[slow[pr.reshape(-1, 2)]])
        if fast.any():
            fi = np.flatnonzero(fast)
            lists = cKDTree(cg).query_ball_point(cg[fi], _slack(eg[fi] + eg.max()),
                                                 return_sorted=False)
            cnt = np.fromiter((len(x) for x in lists), int, len(lists))
            pi = np.repeat(fi, cnt)
            pj = np.fromiter((y for x in lists for y in x), int, int(cnt.sum()))
            parts.append(good[np.stack([pi, pj], axis=1)[pi != pj]])
    if bad.any():
        bi = np.flatnonzero(bad)
        pi = np.repeat(bi, n)
        pj = np.tile(np.arange(n), bi.size)
        parts.append(np.stack([pi, pj], axis=1)[pi != pj])
    if not parts:
        return _NO_PAIRS
    pr = np.sort(np.concatenate(parts), axis=1)
    pr = np.unique(pr, axis=0)
    if not len(pr):
        return _NO_PAIRS
    i, j = pr[:, 0], pr[:, 1]
    with np.errstate(invalid="ignore"):
        gap = np.linalg.norm(c[i] - c[j], axis=1)
        keep = ~(gap > _slack(ext[i] + ext[j]))  # NaN (a non-finite ball) is kept
    return pr[keep]


def swept_balls(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ball holding each vehicle's positions on the segments between the samples
    ``x`` (w+1, n, d) metres: the centres (n, d) and radii (n,) of the boxes of its
    samples (centre and half diagonal)."""
    lo, hi = x.min(axis=0), x.max(axis=0)
    return 0.5 * (lo + hi), 0.5 * np.linalg.norm(hi - lo, axis=1)


def swept_pairs(x: np.ndarray, reach: np.ndarray | float) -> np.ndarray:
    """Candidate pairs (P, 2) (i < j, sorted) for the segments between the samples ``x``
    (w+1, n, d) of a window, metres: every pair that can come within ``reach_i +
    reach_j`` (``reach`` (n,) or a scalar, metres) of each other at some time on them is
    listed (module docstring: the swept balls); pairs farther apart are not, so at most
    the pairs that come near are ever measured."""
    c, h = swept_balls(np.asarray(x, float))
    return ball_pairs(c, h + np.broadcast_to(np.asarray(reach, float), h.shape))


# -- pair clearance on the segments ------------------------------------------------------
def pair_approach(x: np.ndarray, k: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Closest approach (m,) of vehicles ``i`` and ``j`` (m,) on interval ``k`` (m,)
    (from sample k to k + 1) of ``x`` (K, n, d), metres, in closed form; with K = 1 the
    distance at the one sample."""
    if x.shape[0] == 1:
        return np.linalg.norm(x[0, i] - x[0, j], axis=-1)
    d0 = x[k, i] - x[k, j]
    d1 = x[k + 1, i] - x[k + 1, j]
    return min_norm_on_segments(d0, d1)


def _windows(n_intervals: int, intervals: np.ndarray | None) -> Iterator[tuple[int, int,
                                                                            np.ndarray]]:
    """(first sample, last sample, the intervals of the window to measure)."""
    sel = None
    if intervals is not None:
        sel = np.zeros(n_intervals, bool)
        sel[intervals] = True
    for s in range(0, n_intervals, WINDOW):
        e = min(n_intervals, s + WINDOW)
        ks = np.arange(s, e) if sel is None else s + np.flatnonzero(sel[s:e])
        if ks.size:
            yield int(ks[0]), int(ks[-1]) + 1, ks


def close_pair_intervals(x: np.ndarray, radii: np.ndarray, within: float,
                         intervals: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every (interval, pair) of ``x`` (K, n, d) whose clearance (closest approach on the
    segment less ``radii[i] + radii[j]``, ``radii`` (n,)) is at most ``within`` metres,
    found by the swept-ball candidate search and measured in closed form.

    Returns ``(k, i, j, approach)``, each (m,): the interval (from sample k to k + 1;
    k = 0 for the single sample when K = 1), the pair (i < j) and the closest approach in
    metres (not less the radii), sorted by (k, i, j). A pair-interval left out has a
    clearance above ``within``; ``intervals`` limits the search to those intervals."""
    x = np.asarray(x, float)
    radii = np.asarray(radii, float)
    K, n, _ = x.shape
    empty = np.zeros(0, int)
    if n < 2:
        return empty, empty, empty, np.zeros(0)
    reach = radii + 0.5 * max(float(within), 0.0)
    ks, iis, js, ds = [], [], [], []
    for s, e, kk in _windows(max(K - 1, 1), intervals):
        pr = swept_pairs(x[s:min(e, K - 1) + 1], reach)
        if not len(pr):
            continue
        k = np.repeat(kk, len(pr))
        i = np.tile(pr[:, 0], kk.size)
        j = np.tile(pr[:, 1], kk.size)
        d = pair_approach(x, k, i, j)
        with np.errstate(invalid="ignore"):
            keep = ~(d - (radii[i] + radii[j]) > within)  # NaN kept: not a number
        ks.append(k[keep])
        iis.append(i[keep])
        js.append(j[keep])
        ds.append(d[keep])
    if not ks:
        return empty, empty, empty, np.zeros(0)
    return np.concatenate(ks), np.concatenate(iis), np.concatenate(js), np.concatenate(ds)


def _span(x: np.ndarray) -> float:
    """Diagonal of the box of every finite sample, metres: no pair is farther apart."""
    f = x[np.isfinite(x).all(axis=-1)]
    return float(np.linalg.norm(f.max(axis=0) - f.min(axis=0))) if f.size else 0.0


def _start(radii: np.ndarray) -> float:
    return max(START_RADII * float(np.max(radii, initial=0.0)), START_ABS)


def pair_clearance_stats(x: np.ndarray, radii: np.ndarray, kept: np.ndarray
                         ) -> dict[str, Any]:
    """The smallest pair clearances of a trajectory on its continuous segments, exact,
    without measuring every pair.

    Parameters
    ----------
    x
        Shape (K, n, d), metres (K = 1: the one sample).
    radii, kept
        Shape (n,), metres: the physical radii and the radii to keep (safety radii).

    Returns
    -------
    dict with ``min_clearance`` (smallest closest approach less ``radii[i] + radii[j]``),
    ``collisions`` (pair-intervals where that is negative), ``min_safety_clearance``
    (the same less the kept radii; computed as ``clearance + (r_i + r_j) - (k_i +
    k_j)``), and ``worst_safety`` ((k, i, j) of the smallest safety clearance, the first
    in (k, i, j) order), metres; inf and None for fewer than two vehicles.

    The search widens a threshold tau from :data:`START_RADII` radii: every pair-interval
    within tau of the larger of the two radii is found (:func:`close_pair_intervals`), and
    one left out is farther than tau from both, so once the smallest found is at most
    tau it is the minimum; tau doubles otherwise (at most until it spans the team).
    """
    x = np.asarray(x, float)
    radii = np.asarray(radii, float)
    kept = np.asarray(kept, float)
    out: dict[str, Any] = {"min_clearance": np.inf, "collisions": 0,
                           "min_safety_clearance": np.inf, "worst_safety": None}
    if x.shape[1] < 2:
        return out
    big = np.maximum(radii, kept)
    tau, span = _start(big), _span(x)
    while True:
        k, i, j, d = close_pair_intervals(x, big, tau)
        if k.size:
            c = d - (radii[i] + radii[j])
            cs = c + ((radii[i] + radii[j]) - (kept[i] + kept[j]))
            done = (c.min() <= tau and cs.min() <= tau) or np.isnan(c).any()
            if done or tau >= span:
                w = int(np.argmin(cs))
                out.update(min_clearance=float(c.min()), collisions=int((c < 0).sum()),
                           min_safety_clearance=float(cs.min()),
                           worst_safety=(int(k[w]), int(i[w]), int(j[w])))
                return out
        if tau >= span:  # cannot happen with two vehicles (kept for safety)
            return out
        tau *= 2.0


def pair_clearance_minima(x: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """The smallest pair clearance of every interval of ``x`` (K, n, d), shape (K-1,)
    (K = 1: (1,), the one sample), metres, exact on the segments (NaN for fewer than two
    vehicles); the search widens per interval as in :func:`pair_clearance_stats`."""
    x = np.asarray(x, float)
    radii = np.asarray(radii, float)
    m = max(x.shape[0] - 1, 1)
    out = np.full(m, np.nan)
    if x.shape[1] < 2:
        return out
    todo = np.arange(m)
    tau, span = _start(radii), _span(x)
    while todo.size:
        k, i, j, d = close_pair_intervals(x, radii, tau, intervals=todo)
        best = np.full(m, np.inf)
        np.minimum.at(best, k, d - (radii[i] + radii[j]))
        nan = np.zeros(m, bool)
        nan[k[np.isnan(d)]] = True
        best[nan] = np.nan
        done = (best[todo] <= tau) | nan[todo] | (tau >= span)
        out[todo[done]] = best[todo[done]]
        todo = todo[~done]
        tau *= 2.0
    return out


def all_pair_clearances(x: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach minus the radii sum for every pair and interval -- all of them:
    for small teams and for checking the candidate search (the judge uses
    :func:`pair_clearance_stats`).

    Returns ``(clearance (K-1, P), pairs (P, 2))``, metres, for the P = n(n-1)/2 pairs
    (i < j); at K = 1 the single sample is used."""
    x = np.asarray(x, float)
    K, n, _ = x.shape
    iu, ju = np.triu_indices(n, 1)
    rsum = radii[iu] + radii[ju]
    if K == 1:
        return np.linalg.norm(x[0, iu] - x[0, ju], axis=-1)[None, :] - rsum, np.stack(
            [iu, ju], 1)
    out = np.empty((K - 1, iu.size))
    step = max(1, CHUNK_PAIRS // max(iu.size, 1))  # bounded intermediate arrays
    for s in range(0, K - 1, step):
        e = min(K - 1, s + step)
        d0 = x[s:e, iu] - x[s:e, ju]
        d1 = x[s + 1:e + 1, iu] - x[s + 1:e + 1, ju]
        out[s:e] = min_norm_on_segments(d0, d1) - rsum
    return out, np.stack([iu, ju], 1)


# -- obstacles ---------------------------------------------------------------------------
def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from fixed point(s) ``p`` to segments ``a``-``b`` (broadcast, shape (..., d))."""
    return min_norm_on_segments(a - p, b - p)


def point_obstacle_distance(p: np.ndarray, ob: Obstacle) -> float:
    """Distance from point ``p`` to the obstacle's surface (0 inside), metres
    (``ob.distance(p)``)."""
    return ob.distance(p)


def segments_obstacle_distance(a: np.ndarray, b: np.ndarray, ob: Obstacle) -> np.ndarray:
    """Distance from each segment ``a[k]``-``b[k]`` to the obstacle (0 where they meet)
    (``ob.segments_distance(a, b)``).

    Parameters
    ----------
    a, b
        Shape (m, d): segment end points, metres.

    Returns
    -------
    ndarray, shape (m,), metres.
    """
    return ob.segments_distance(a, b)


def obstacle_clearances(x: np.ndarray, radii: np.ndarray, obstacles: Sequence[Obstacle]
                        ) -> np.ndarray:
    """Distance from every vehicle segment of ``x`` (K, n, d) to every obstacle minus the
    vehicle radius (``radii`` (n,)), exact on the segments.

    Returns shape (K-1, n, m) (or (1, n, m) for a single sample), metres.
    """
    K, n, d = x.shape
    a = x[:-1] if K > 1 else x
    b = x[1:] if K > 1 else x
    out = np.empty((a.shape[0], n, len(obstacles)))
    for j, ob in enumerate(obstacles):
        dist = segments_obstacle_distance(a.reshape(-1, d), b.reshape(-1, d), ob)
        out[:, :, j] = dist.reshape(a.shape[0], n) - radii[None, :]
    return out


def obstacle_bounds(obstacles: Sequence[Obstacle], d: int) -> tuple[np.ndarray, np.ndarray]:
    """Corners (lo, hi), each (m, d), of every obstacle's axis-aligned bounding box
    (``ob.bounds()``), metres."""
    b = [ob.bounds() for ob in obstacles]
    return (np.array([lo for lo, _ in b], float).reshape(-1, d),
            np.array([hi for _, hi in b], float).reshape(-1, d))


def box_gaps(lo: np.ndarray, hi: np.ndarray, blo: np.ndarray, bhi: np.ndarray) -> np.ndarray:
    """Distance between axis-aligned boxes ``lo``-``hi`` and ``blo``-``bhi`` (broadcast,
    (..., d)), metres (0 where they overlap): a lower bound on the distance between
    anything inside them."""
    g = np.maximum(0.0, np.maximum(blo - hi, lo - bhi))
    return np.sqrt(np.einsum("...d,...d->...", g, g))


def segment_collisions(x: np.ndarray, radii: np.ndarray, obstacles: Sequence[Obstacle] = ()
                       ) -> tuple[int, float]:
    """(pair and vehicle-obstacle intervals closer than ``radii`` (n,), the smallest
    clearance in metres, inf for a lone vehicle without obstacles) on the straight
    segments between the samples of ``x`` (K, n, d) (K = 1: the one sample), exact:
    the guard a planner keeps before it calls a trajectory a plan."""
    x = np.asarray(x, float)
    rho = np.asarray(radii, float)
    st = pair_clearance_stats(x, rho, rho)
    bad, low = st["collisions"], st["min_clearance"]
    if len(obstacles):
        c = obstacle_clearances(x, rho, obstacles)
        bad += int((c < 0).sum())
        low = min(low, float(c.min()))
    return bad, low


def convex_parts(obstacles: Sequence[Obstacle]) -> list[Any]:
    """Convex obstacles (balls and exact polytopes) whose union is ``obstacles``, in order
    (``ob.convex_parts()``): each answers ``bounds()`` and ``segments_separation(a, b)``."""
    return [part for ob in obstacles for part in ob.convex_parts()]


def convex_pieces(ob: Obstacle) -> list[np.ndarray]:
    """Vertex arrays (m, d) of convex pieces whose union is the polygon or box ``ob``
    (``ob.pieces()``): a convex polygon or polytope is one piece; a non-convex polygon is
    split into the triangles of its constrained Delaunay triangulation; a box is the
    piece of its 2^d corners. A ball raises ``TypeError``."""
    return ob.pieces()


def path_length(x: np.ndarray) -> np.ndarray:
    """Polyline length of each agent's samples ``x`` (K, n, d) -> (n,), metres."""
    if x.shape[0] < 2:
        return np.zeros(x.shape[1])
    return np.linalg.norm(np.diff(x, axis=0), axis=-1).sum(axis=0)


def nearest_point(p: np.ndarray, ob: Obstacle) -> tuple[np.ndarray, float]:
    """Nearest point of a convex obstacle region to ``p`` and its distance, metres
    (``ob.nearest(p)``).

    Spheres, boxes and convex polytopes are convex; a polygon is replaced by its convex
    hull (which holds it, so avoiding the hull avoids the polygon). For a convex region
    the half-space beyond the nearest point holds the whole obstacle, so moving with
    ``v . (q - p) <= 0`` cannot bring ``p`` closer (the Q-CAC obstacle vector).
    """
    return ob.nearest(p)
