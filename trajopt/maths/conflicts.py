"""Conflict handling between vehicles (thesis section 3.4.3), in NumPy.

Vocabulary: ``x`` a position (d,), ``v`` a unit motion ("attitude") vector (d,), d = 2 or 3;
``w_ij = (x_j - x_i) / |x_j - x_i|`` the obstacle vector of vehicle ``i`` towards ``j``
(the direction of the midpoint of the intersection of their safety regions);
``L^ij`` the line (2D) or vertical plane (3D) through ``x_i`` and ``x_j``.

- detection: ``D^ij = |x_i - x_j| <= r_i + r_j`` (+ margin) (3.4.3 intro, module (i));
- classification (module (ii)): *head-on* when the motion vectors are (nearly) opposite and
  the vehicles approach -- the thesis's "v^iT v^j ~ -pi rad" means the *angle* is near pi
  (SPEC item 5); *cross-path* when the motion lines meet in front of both vehicles (2D: a
  point p^ij; 3D: the line l^ij where the vertical planes PL^i, PL^j meet) and the motion
  vectors are on the same side of L^ij; *simple* otherwise;
- responses (module (iii)): head-on -> the one-step evasive rotation by psi (both vehicles
  turn the same way in their own frame, so they end on opposite sides of L^ij); cross-path
  -> the swap rule: the vehicle with the smaller angle theta = angle(v, w) must move onto or
  past L^ij (the thesis swaps v and v_obs in its LMI, which with the symmetric G means the
  mover rotates through w to the far side); three or more -> adjacent pairs with the
  counter-clockwise rule: every vehicle in several cross-path conflicts moves past its
  *left* bounding obstacle vector;
- left/right (module (iv)): the sign of the 2D cross product (an atan2 test, not the
  thesis's quarter-plane tan^-1, SPEC item 6); 3D uses horizontal projections.

The "in front" test d_v <= d_x of the thesis (distances from the tip x + l v and from x to
the intersection) is used in its scale-free limit l -> 0: ``v . (p - x) > 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from scipy.spatial import cKDTree

#: Default tolerance for "opposite" motion vectors in the head-on test, radians.
HEAD_ON_ANGLE = np.deg2rad(10.0)
#: Default evasive rotation psi of the head-on response, radians.
PSI = np.deg2rad(15.0)
#: A vehicle slower than this fraction of its partner is static to the classification.
SLOW_RATIO = 0.25
_EZ = np.array([0.0, 0.0, 1.0])
_EPS = 1e-12


class Conflict(StrEnum):
    """Configuration of a pair of vehicles in conflict."""

    SIMPLE = "simple"
    HEAD_ON = "head_on"
    CROSS_PATH = "cross_path"


def slow_pair(si: float | np.ndarray, sj: float | np.ndarray, ratio: float = SLOW_RATIO
              ) -> bool | np.ndarray:
    """True where one of two vehicles with step lengths ``si``, ``sj`` (metres, scalars or
    arrays) is slower than ``ratio`` times the other: a static partner."""
    si, sj = np.asarray(si, float), np.asarray(sj, float)
    out = (si < ratio * sj) | (sj < ratio * si)
    return bool(out) if out.ndim == 0 else out


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return None if n < _EPS else np.asarray(v, float) / n


def cross2(a: np.ndarray, b: np.ndarray) -> float:
    """z-component of the cross product of the first two coordinates of ``a`` and ``b``."""
    return float(a[0] * b[1] - a[1] * b[0])


# -- detection ----------------------------------------------------------------------------
def detect(x: np.ndarray, radii: np.ndarray, margin: float = 0.0
           ) -> list[tuple[int, int, float]]:
    """Pairs in conflict: ``D^ij <= r_i + r_j + margin``.

    Parameters
    ----------
    x
        Positions, shape (n, d), metres.
    radii
        Safety radii r = r* + E, shape (n,), metres.

    Returns
    -------
    ``[(i, j, D^ij), ...]`` with i < j, sorted.

    Candidates within the largest threshold ``2 max(r) + margin`` come from a k-d tree
    (:class:`scipy.spatial.cKDTree`, O(n log n) instead of all n(n-1)/2 pairs), queried with
    a relative slack of 1e-9; the test above is then applied to them exactly as written.
    """
    n = len(x)
    if n < 2:
        return []
    reach = 2.0 * float(np.max(radii)) + margin
    if reach < 0:
        return []
    cand = cKDTree(x).query_pairs(reach * (1 + 1e-9) + 1e-300, output_type="ndarray")
    if not len(cand):
        return []
    cand = cand[np.lexsort((cand[:, 1], cand[:, 0]))]
    iu, ju = cand[:, 0], cand[:, 1]
    dist = np.linalg.norm(x[iu] - x[ju], axis=1)
    hit = dist <= radii[iu] + radii[ju] + margin
    return [(int(i), int(j), float(d)) for i, j, d in zip(iu[hit], ju[hit], dist[hit],
                                                          strict=True)]


# -- intersections ------------------------------------------------------------------------
def line_intersection_2d(xi: np.ndarray, vi: np.ndarray, xj: np.ndarray, vj: np.ndarray,
                         parallel_tol: float = 1e-9) -> np.ndarray | None:
    """Point p^ij where the lines ``xi + s vi`` and ``xj + t vj`` meet (2D), or None
    when they are parallel (``|vi x vj| <= parallel_tol``)."""
    den = cross2(vi, vj)
    if abs(den) <= parallel_tol:
        return None
    s = cross2(np.asarray(xj) - xi, vj) / den
    return np.asarray(xi, float)[:2] + s * np.asarray(vi, float)[:2]


def plane_intersection_3d(xi: np.ndarray, vi: np.ndarray, xj: np.ndarray, vj: np.ndarray,
                          parallel_tol: float = 1e-9
                          ) -> tuple[np.ndarray, np.ndarray] | None:
    """Line l^ij where the vertical planes PL^i (through ``xi``, containing ``vi`` and the
    z axis) and PL^j meet (thesis figure 3.12).

    Both planes are vertical, so l^ij is vertical through the 2D intersection of the
    horizontal projections of the motion lines. Returns (point on the line at the height
    of ``xi``, unit direction = z) or None when the planes are parallel or undefined (a
    vertical motion vector).
    """
    p = line_intersection_2d(xi[:2], vi[:2], xj[:2], vj[:2], parallel_tol)
    if p is None:
        return None
    return np.array([p[0], p[1], xi[2]]), _EZ.copy()


def point_line_distance(q: np.ndarray, point: np.ndarray, direction: np.ndarray) -> float:
    """Distance from ``q`` to the line through ``point`` along unit ``direction``."""
    r = np.asarray(q, float) - point
    return float(np.linalg.norm(r - (r @ direction) * direction))


def in_front(x: np.ndarray, v: np.ndarray, p: np.ndarray) -> bool:
    """The thesis's ``d_v <= d_x`` in its scale-free limit: ``v . (p - x) > 0`` over the
    coordinates of ``p`` (2 for a point in the plane or the horizontal of a 3D line)."""
    k = len(p) if len(p) == 2 else 2
    return float(np.dot(v[:k], np.asarray(p)[:k] - np.asarray(x)[:k])) > 0.0


def side_normal(w: np.ndarray, v: np.ndarray) -> np.ndarray | None:
    """Unit normal of L^ij (2D: the line along ``w``; 3D: the vertical plane containing
    ``w``) on the side where ``v`` points; None when undefined (3D ``w`` vertical) or when
    ``v`` lies on L^ij."""
    if len(w) == 2:
        n = np.array([-w[1], w[0]])
    else:
        n = _unit(np.cross(w, _EZ))
        if n is None:
            return None
    s = float(n @ v)
    if abs(s) < 1e-12:
        return None
    return n if s > 0 else -n


def same_side(w: np.ndarray, vi: np.ndarray, vj: np.ndarray) -> bool:
    """True when ``vi`` and ``vj`` point to the same side of L^ij (strictly)."""
    ni = side_normal(w, vi)
    return ni is not None and float(ni @ vj) > 0.0


def is_left(xi: np.ndarray, vi: np.ndarray, xj: np.ndarray) -> bool:
    """True when ``xj`` is to the left of vehicle i moving along ``vi`` (2D cross product,
    i.e. an atan2 test over the full circle; 3D: horizontal projections)."""
    return cross2(vi, np.asarray(xj) - xi) > 0.0


def signed_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Counter-clockwise angle from ``a`` to ``b`` in (-pi, pi] (horizontal projections)."""
    return float(np.arctan2(cross2(a, b), float(np.dot(a[:2], b[:2]))))


# -- classification -----------------------------------------------------------------------
def classify(xi: np.ndarray, vi: np.ndarray | None, xj: np.ndarray, vj: np.ndarray | None,
             head_on_angle: float = HEAD_ON_ANGLE) -> Conflict:
    """Classify a pair in conflict (module (ii) of section 3.4.5.1).

    A vehicle without motion (``v`` None) is a static obstacle: the conflict is simple.
    """
    if vi is None or vj is None:
        return Conflict.SIMPLE
    w = _unit(np.asarray(xj, float) - xi)
    if w is None:
        return Conflict.SIMPLE
    approaching = float((vi - vj) @ w) > 0.0
    if float(vi @ vj) <= -np.cos(head_on_angle) and approaching:
        return Conflict.HEAD_ON
    if len(xi) == 2:
        p = line_intersection_2d(xi, vi, xj, vj)
    else:
        hit = plane_intersection_3d(xi, vi, xj, vj)
        p = None if hit is None else hit[0][:2]
    if p is not None and in_front(xi, vi, p) and in_front(xj, vj, p) and same_side(w, vi, vj):
        return Conflict.CROSS_PATH
    return Conflict.SIMPLE


# -- responses ----------------------------------------------------------------------------
def evasive_rotation(v: np.ndarray, psi: float = PSI) -> np.ndarray:
    """Rotate ``v`` counter-clockwise by ``psi`` (2D), or about the vertical axis (3D; about
    x when ``v`` is vertical): the one-step head-on evasion of section 3.4.3.2."""
    v = np.asarray(v, float)
    c, s = np.cos(psi), np.sin(psi)
    if len(v) == 2:
        return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])
    axis = _EZ if np.linalg.norm(v[:2]) > 1e-9 else np.array([1.0, 0.0, 0.0])
    return v * c + np.cross(axis, v) * s + axis * (axis @ v) * (1 - c)


def swap_mover(vi: np.ndarray, wi: np.ndarray, vj: np.ndarray, wj: np.ndarray) -> int:
    """Which vehicle of a two-vehicle cross-path pair moves past L^ij: 0 for i, 1 for j.

    The thesis: if theta^j < theta^i then v^j is moved (theta = angle between the motion
    vector and its obstacle vector); ties go to i.
    """
    ti = np.arccos(np.clip(vi @ wi, -1, 1))
    tj = np.arccos(np.clip(vj @ wj, -1, 1))
    return 1 if tj < ti else 0


def left_bounding(xi: np.ndarray, vi: np.ndarray, xs: list[np.ndarray]) -> int:
    """Index into ``xs`` of the left bounding obstacle of vehicle i: the one whose obstacle
    vector is furthest counter-clockwise from ``vi`` (counter-clockwise rule, 3.4.3.4)."""
    angles = [signed_angle(vi, np.asarray(x) - xi) for x in xs]
    return int(np.argmax(angles))


@dataclass
class Avoidance:
    """What one vehicle must respect this step.

    ``v`` is its (possibly psi-rotated) desired unit direction or None; ``ws`` (m, d) the
    unit vectors its motion must keep at least ``phis`` (m,) from -- obstacle vectors and,
    for a swap, the side normal with angle pi/2 (the half-space ``n . v <= 0``).
    """

    v: np.ndarray | None
    ws: list[np.ndarray] = field(default_factory=list)
    phis: list[float] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)

    def add(self, w: np.ndarray, phi: float, kind: str) -> None:
        """Append one cone."""
        self.ws.append(np.asarray(w, float))
        self.phis.append(float(phi))
        self.kinds.append(kind)


def resolve(x: np.ndarray, v: list[np.ndarray | None], pairs: list[tuple[int, int]],
            phi: float, *, psi: float = PSI, head_on_angle: float = HEAD_ON_ANGLE,
            swap: bool = True, speeds: np.ndarray | None = None,
            slow_ratio: float = SLOW_RATIO) -> tuple[list[Avoidance], dict[str, int]]:
    """Plan the responses to the conflicts of one step (centralized: from one stored state).

    Parameters
    ----------
    x
        Positions, shape (n, d).
    v
        Desired unit motion vectors (None for a vehicle that does not move).
    pairs
        Conflicting pairs (i, j) from :func:`detect` (or a look-ahead).
    phi
        Q-CAC angle for vehicle-vehicle cones, radians (>= pi/2 for the no-approach
        guarantee).
    speeds
        Desired step lengths (n,), metres, or None. A vehicle slower than ``slow_ratio``
        times its partner is a static obstacle to the pair's classification (the conflict
        is simple): the heading of a vehicle creeping to its goal, or drifting with the
        consensus coupling, says nothing about where it is going, and reading it as a
        motion makes the head-on / cross-path decisions flip from step to step (a
        two-step livelock of the faster vehicle). Both still get their cones.

    Returns
    -------
    (per-vehicle Avoidance, counts by Conflict kind).
    """
    n = len(x)
    out = [Avoidance(None if v[i] is None else np.array(v[i], float)) for i in range(n)]
    counts = {c.value: 0 for c in Conflict}
    cross: dict[int, list[int]] = {i: [] for i in range(n)}
    for i, j in pairs:
        vi, vj = v[i], v[j]
        if speeds is not None and slow_pair(speeds[i], speeds[j], slow_ratio):
            if speeds[i] < speeds[j]:
                vi = None
            else:
                vj = None
        kind = classify(x[i], vi, x[j], vj, head_on_angle)
        counts[kind.value] += 1
        if kind == Conflict.HEAD_ON:
            for k in (i, j):
                out[k].v = evasive_rotation(v[k], psi)
        elif kind == Conflict.CROSS_PATH:
            cross[i].append(j)
            cross[j].append(i)
    for i, j in pairs:
        w = _unit(x[j] - x[i])
        if w is None:
            continue
        out[i].add(w, phi, "vehicle")
        out[j].add(-w, phi, "vehicle")
    if swap:
        for i, j in _movers(x, v, cross):
            w = _unit(x[j] - x[i])
            n_side = None if w is None or out[i].v is None else side_normal(w, out[i].v)
            if n_side is not None:
                out[i].add(n_side, np.pi / 2, "swap")
    return out, counts


def _movers(x: np.ndarray, v: list[np.ndarray | None], cross: dict[int, list[int]]
            ) -> list[tuple[int, int]]:
    """(mover, partner) pairs: the counter-clockwise rule for vehicles in two or more
    cross-path conflicts, the smaller-theta rule for isolated pairs."""
    movers: list[tuple[int, int]] = []
    left: dict[int, int] = {}
    for i, js in cross.items():
        if len(js) >= 2:
            left[i] = js[left_bounding(x[i], v[i], [x[j] for j in js])]
            movers.append((i, left[i]))
    done = set()
    for i, js in cross.items():
        for j in js:
            if (j, i) in done or (i, j) in done:
                continue
            done.add((i, j))
            if left.get(i) == j or left.get(j) == i:
                continue  # the pair is handled by the counter-clockwise rule
            if i in left and j in left:
                continue
            wi = _unit(x[j] - x[i])
            if wi is None:
                continue
            k = swap_mover(v[i], wi, v[j], -wi)
            movers.append((i, j) if k == 0 else (j, i))
    return movers
