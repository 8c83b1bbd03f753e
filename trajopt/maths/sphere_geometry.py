"""Geometry on the unit sphere: angles, great-circle arcs, latitude/longitude, cone tests.

Positions are unit vectors in R^3 (shape (..., 3)); angles are radians. The path of a
vehicle between two consecutive samples ``a`` and ``b`` is the shorter great-circle arc
from ``a`` to ``b`` traversed at constant angular speed (spherical linear interpolation,
:func:`slerp`). Cone ("keep-out") tests are done on these continuous arcs:

- a vehicle against a static cone (no-fly zone, obstacle) in closed form
  (:func:`arc_min_angle_to`);
- two vehicles moving at the same time by a certified lower bound with adaptive
  subdivision (:func:`pair_arc_min_angles`), since the angle between two points moving
  along two great circles has no closed-form minimum.

Earth: spherical, radius :data:`EARTH_RADIUS_M` (the IUGG mean radius R1); latitude and
longitude are geocentric, ``x = [cos(lat) cos(lon), cos(lat) sin(lon), sin(lat)]``
(Earth-centred, Earth-fixed axes: x through (0°, 0°), z through the North pole).
"""

from __future__ import annotations

import numpy as np

#: Mean Earth radius R1 = (2a + b)/3 of the IUGG (WGS 84 ellipsoid), metres.
EARTH_RADIUS_M = 6_371_008.8

#: Steps shorter than this (rad) are treated as no motion.
_TINY = 1e-15
#: Default accuracy of the certified pair bound, on the cosine of the angle.
PAIR_DOT_TOL = 1e-8
#: Most subdivisions of one interval in the pair bound.
_MAX_SUB = 4096
#: Interval x subdivision evaluations done at once (bounds memory).
_CHUNK_EVALS = 2_000_000


def normalize(v: np.ndarray) -> np.ndarray:
    """``v / |v|`` along the last axis, shape (..., 3). Raises on a zero vector."""
    v = np.asarray(v, float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n < _TINY):
        raise ValueError("cannot normalise a zero vector")
    return v / n


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors (..., 3), radians in [0, π]; accurate near 0 and π
    (``atan2(|a x b|, a . b)``)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("...i,...i", a, b))


def tangent_toward(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unit tangent at unit ``a`` pointing along the shorter great circle towards ``b``
    (zero where ``b`` is ``a`` or antipodal), shape (..., 3)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    t = b - np.einsum("...i,...i", a, b)[..., None] * a
    n = np.linalg.norm(t, axis=-1, keepdims=True)
    return np.where(n > _TINY, t / np.maximum(n, _TINY), 0.0)


def slerp(a: np.ndarray, b: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """Point at fraction ``s`` of the shorter arc from unit ``a`` to unit ``b``.

    ``a``, ``b`` broadcast to (..., 3); ``s`` broadcasts against the leading shape.
    Returns unit vectors (..., 3). The point moves at constant angular speed.
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    s = np.asarray(s, float)
    w = angle(a, b)
    u = tangent_toward(a, b)
    th = (s * w)[..., None]
    return a * np.cos(th) + u * np.sin(th)


def arc_length(x: np.ndarray) -> np.ndarray:
    """Great-circle length of each path (K, n, 3) of unit vectors -> (n,), radians."""
    if x.shape[0] < 2:
        return np.zeros(x.shape[1])
    return angle(x[:-1], x[1:]).sum(axis=0)


# -- latitude / longitude -----------------------------------------------------------------
def latlon_to_unit(lat: np.ndarray | float, lon: np.ndarray | float) -> np.ndarray:
    """Unit vector (..., 3) of geocentric latitude/longitude in radians."""
    lat = np.asarray(lat, float)
    lon = np.asarray(lon, float)
    c = np.cos(lat)
    return np.stack([c * np.cos(lon), c * np.sin(lon), np.sin(lat)], axis=-1)


def unit_to_latlon(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(latitude, longitude) in radians of unit vectors (..., 3); longitude in (-π, π]."""
    x = normalize(x)
    lat = np.arctan2(x[..., 2], np.hypot(x[..., 0], x[..., 1]))
    lon = np.arctan2(x[..., 1], x[..., 0])
    return lat, lon


def great_circle_distance(a: np.ndarray, b: np.ndarray, radius: float = EARTH_RADIUS_M
                          ) -> np.ndarray:
    """Distance along the sphere of ``radius`` (metres) between directions (..., 3)."""
    return radius * angle(a, b)


def separation_angle(distance: float, radius: float = EARTH_RADIUS_M) -> float:
    """Central angle (rad) of a great-circle ``distance`` on a sphere of ``radius``
    (both metres): the thesis's β^ij from d_d^ij (section 5.5)."""
    return float(distance / radius)


# -- cones on arcs ------------------------------------------------------------------------
def arc_min_angle_to(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Smallest angle between a fixed unit direction ``c`` and the arc ``a`` -> ``b``.

    Closed form: on the arc ``x(θ) = a cos θ + u sin θ``, ``θ ∈ [0, ω]`` (``u`` the
    tangent at ``a`` towards ``b``, ``ω`` the arc's angle), ``x·c = p cos θ + q sin θ``
    with ``p = a·c``, ``q = u·c`` is largest at ``θ* = atan2(q, p)`` with value
    ``hypot(p, q)``; when ``θ*`` lies outside ``[0, ω]`` the largest value is at an end.

    Parameters
    ----------
    a, b
        Arc ends, unit vectors of shape (m, 3) (or broadcastable).
    c
        Cone axis, unit vector (3,) or (m, 3).

    Returns
    -------
    ndarray, shape (m,), radians.
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    c = np.asarray(c, float)
    w = angle(a, b)
    u = tangent_toward(a, b)
    p = np.einsum("...i,...i", a, c)
    q = np.einsum("...i,...i", u, c)
    th = np.arctan2(q, p)
    inside = (th >= 0) & (th <= w) & (w > _TINY)
    # angle from c to the interior maximiser: the point of the circle nearest to c
    perp = np.linalg.norm(c - p[..., None] * a - q[..., None] * u, axis=-1)  # off-plane part
    interior = np.arctan2(perp, np.hypot(p, q))
    ends = np.minimum(angle(a, c), angle(b, c))
    return np.where(inside, np.minimum(interior, ends), ends)


def _pair_dots(a0, u0, w0, b0, v0, z0, s):
    """x_i(s) . x_j(s) for arcs (a0, u0, w0) and (b0, v0, z0); s of shape (m, S)."""
    ta = w0[:, None] * s
    tb = z0[:, None] * s
    xa = a0[:, None] * np.cos(ta)[..., None] + u0[:, None] * np.sin(ta)[..., None]
    xb = b0[:, None] * np.cos(tb)[..., None] + v0[:, None] * np.sin(tb)[..., None]
    return np.einsum("msi,msi->ms", xa, xb)


def pair_arc_min_angles(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray,
                        dot_tol: float = PAIR_DOT_TOL, refine_below: float | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Certified bounds on the smallest angle between two vehicles during an interval.

    Vehicle ``i`` moves along the arc ``a0 -> a1`` and vehicle ``j`` along ``b0 -> b1``,
    both at constant angular speed over the same interval ``s ∈ [0, 1]``. With
    ``f(s) = x_i(s)·x_j(s)``, ``|f''| <= (ω_i + ω_j)²`` (each point has acceleration
    ω² and speed ω), so on a piece of length ``h`` ``f`` exceeds the larger end value by at
    most ``(ω_i + ω_j)² h² / 8``. Each interval is cut into ``m`` pieces with
    ``(ω_i + ω_j)² / (8 m²) <= dot_tol``.

    Parameters
    ----------
    a0, a1, b0, b1
        Unit vectors, shape (P, 3): the ends of the two arcs for P intervals.
    dot_tol
        Accuracy of the bound on the cosine of the angle.
    refine_below
        Only intervals whose one-piece lower bound is below this angle (rad) are
        subdivided (the others keep the coarse, still certified, bound). ``None``
        refines every interval.

    Returns
    -------
    (lower, sampled): shape (P,) each, radians. ``lower`` is a certified lower bound on
    the minimum angle over the interval (up to floating-point rounding: the arccos of a
    cosine near 1 resolves about sqrt(2 eps) = 2e-8 rad); ``sampled`` the smallest angle seen at the
    sample points, an upper bound. ``sampled - lower`` is ~``dot_tol / sin(angle)``
    where refined.
    """
    a0, a1, b0, b1 = (np.asarray(v, float).reshape(-1, 3) for v in (a0, a1, b0, b1))
    w0, z0 = angle(a0, a1), angle(b0, b1)
    u0, v0 = tangent_toward(a0, a1), tangent_toward(b0, b1)
    d0 = np.einsum("mi,mi->m", a0, b0)
    d1 = np.einsum("mi,mi->m", a1, b1)
    M = (w0 + z0) ** 2
    lower_dot = np.maximum(d0, d1) + M / 8.0
    lower = np.arccos(np.clip(lower_dot, -1.0, 1.0))
    sampled = np.minimum(angle(a0, b0), angle(a1, b1))
    need = np.ones(a0.shape[0], bool) if refine_below is None else lower < refine_below
    need &= M > 0
    idx = np.flatnonzero(need)
    if idx.size == 0:
        return lower, sampled
    m = np.clip(np.ceil(np.sqrt(M[idx] / (8.0 * dot_tol))), 1, _MAX_SUB).astype(int)
    order = np.argsort(m)
    idx, m = idx[order], m[order]
    start = 0
    while start < idx.size:
        guess = min(idx.size, start + max(1, _CHUNK_EVALS // (int(m[start]) + 1)))
        stop = start + max(1, _CHUNK_EVALS // (int(m[guess - 1]) + 1))
        sel = idx[start:stop]
        mm = int(m[min(stop, idx.size) - 1])
        s = np.broadcast_to(np.linspace(0.0, 1.0, mm + 1), (sel.size, mm + 1))
        f = _pair_dots(a0[sel], u0[sel], w0[sel], b0[sel], v0[sel], z0[sel], s)
        ub = np.maximum(f[:, :-1], f[:, 1:]).max(axis=1) + M[sel] / (8.0 * mm * mm)
        lower[sel] = np.arccos(np.clip(ub, -1.0, 1.0))
        sampled[sel] = np.arccos(np.clip(f.max(axis=1), -1.0, 1.0))
        start = stop
    return lower, sampled


def pairwise_angles(x: np.ndarray) -> np.ndarray:
    """Angles between every two of the unit vectors x (n, 3) -> (n, n), radians."""
    return angle(x[:, None, :], x[None, :, :])
