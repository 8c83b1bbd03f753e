"""The geometry of a retimed reference: thinning and splines held to a deviation budget.

:func:`trajopt.tracking.retime.retime` flies a plan's joint polyline (the team's stacked
positions, n*d coordinates, one path parameter) along cubic splines. This module decides
*which* polyline and *which* knots, and certifies how far the result strays from the plan:

- :func:`thin_path` drops plan samples by Ramer-Douglas-Peucker with a tolerance per
  vehicle, measured at the joint projection on the kept chord;
- :func:`spline_offsets` bounds, per knot interval and vehicle, the distance of a cubic
  spline from the polyline of its knots (a rigorous upper bound, not a sampled estimate);
- :func:`fit_piece` inserts knots where that bound exceeds a per-vehicle tolerance.

Why the bounds compose into a clearance guarantee (docs/tracking.md, "the deviation
budget"): every point of the kept polyline lies, vehicle by vehicle, within the thinning
deviation of *one* joint configuration of the plan's continuous (linearly interpolated)
path, and every point of the spline within the spline bound of one point of the kept
polyline at the same path parameter. So each reference configuration q has a plan
configuration p with |q_i - p_i| <= delta_i for every vehicle i at once, and a plan that
keeps every pair r*_i + E_i + r*_j + E_j apart gives a reference that keeps them
r*_i + r*_j + (E_i - delta_i) + (E_j - delta_j) apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

#: Longest knot interval where a piece's spline strayed from its polyline, metres (joint
#: chord): such intervals get evenly spaced points of their chord as extra knots (see
#: :func:`fit_piece`).
MAX_KNOT_GAP = 0.2
#: How far a spline may stray from its polyline before its knots there are refined, metres
#: (per vehicle); a deviation budget can only make this tighter.
FIT_TOL = 0.02
#: Refinement rounds of :func:`fit_piece` without a deviation budget (best effort).
MAX_REFINE = 3
#: Refinement rounds of :func:`fit_piece` held to a budget; each round at least halves the
#: knot intervals that stray (a spline's swing at a kink is proportional to the knot
#: spacing there), so 10 rounds shrink a 0.2 m interval to 0.2 mm. A piece that still
#: strays is split into two rest-to-rest pieces by the caller.
MAX_BUDGET_REFINE = 10
#: Subintervals per knot interval of the spline bound (:func:`spline_offsets`): at this
#: resolution the bound over-estimates the true largest distance by 7 % typically and
#: 22 % at worst (random splines, tests/test_retime_budget.py).
BOUND_SUBINTERVALS = 16
#: Most knots a piece may get by refinement (memory: the knots and the bound hold a few
#: arrays of knots x n*d floats); a piece that needs more is split by the caller instead.
MAX_KNOTS = 20000
#: Absolute slack on a deviation tolerance, metres: round-off of the spline evaluation
#: (a straight piece's bound is ~1e-17 m, not 0).
DEVIATION_TOL = 1e-9


def chord_offsets(P: np.ndarray, i: int, j: int, n: int, d: int) -> np.ndarray:
    """Per-vehicle offsets of the samples ``P[i+1:j]`` (m, n*d) from the chord P[i]P[j],
    at each sample's joint projection on the chord (clipped to it), shape (j-i-1, n),
    metres."""
    c = P[j] - P[i]
    q = P[i + 1:j] - P[i]
    cc = float(c @ c)
    lam = np.clip(q @ c / cc, 0.0, 1.0) if cc > 0 else np.zeros(len(q))
    return np.linalg.norm((q - lam[:, None] * c).reshape(-1, n, d), axis=-1)


def thin_path(P: np.ndarray, n: int, d: int, tol: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Ramer-Douglas-Peucker on a joint path with a tolerance per vehicle.

    A sample between two kept ones is dropped when every vehicle's offset from the chord,
    at the sample's joint projection, is within that vehicle's tolerance; a vehicle with
    tolerance 0 lets a sample go only where it lies exactly on the chord (a vehicle at
    rest does).

    Parameters
    ----------
    P
        Joint samples, shape (m, n*d), metres.
    n, d
        Vehicles and axes.
    tol
        Per-vehicle tolerance, shape (n,), metres (nonnegative).

    Returns
    -------
    kept, deviation
        Indices of the kept samples (first and last always kept), shape (k,); and per
        vehicle the largest offset of a dropped sample, shape (n,), metres (at most
        ``tol``). Every point of the kept polyline lies within ``deviation`` (per vehicle,
        at one joint point) of the polyline of ``P``.
    """
    keep = np.zeros(len(P), bool)
    keep[[0, -1]] = True
    deviation = np.zeros(n)
    stack = [(0, len(P) - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        off = chord_offsets(P, i, j, n, d)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            ratio = np.where(off > tol, off / tol, 0.0).max(axis=1)  # > 1 where it strays
        k = int(np.argmax(ratio))
        if ratio[k] > 0.0:
            keep[i + 1 + k] = True
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
        else:
            deviation = np.maximum(deviation, off.max(axis=0))
    return np.nonzero(keep)[0], deviation


def _subinterval_envelope() -> np.ndarray:
    """max of t (1 - t) on each of :data:`BOUND_SUBINTERVALS` equal parts of [0, 1]."""
    t = np.linspace(0.0, 1.0, BOUND_SUBINTERVALS + 1)
    ends = np.maximum(t[:-1] * (1 - t[:-1]), t[1:] * (1 - t[1:]))
    return np.where((t[:-1] <= 0.5) & (t[1:] >= 0.5), 0.25, ends)


def spline_offsets(geo: Any, knots: np.ndarray, ss: np.ndarray, n: int, d: int
                   ) -> np.ndarray:
    """Upper bound of each vehicle's distance from its polyline, per knot interval.

    On the knot interval [a, b] (h = b - a) the spline ``geo`` minus the chord at the same
    path parameter is a cubic vector f(s) that vanishes at both ends, so with t = (s-a)/h

        f = t (1 - t) (U + t W),   U = h f'(a),   W = -h (f'(a) + f'(b)),

    and for each vehicle |f_i| <= max over each of :data:`BOUND_SUBINTERVALS` parts of
    [0, 1] of (max t (1 - t) on the part) x (max |U_i + t W_i| at the part's ends; the norm
    of a linear function is convex). This is an upper bound, not a sample.

    Parameters
    ----------
    geo
        A cubic spline through ``knots`` at parameters ``ss`` (toppra's
        ``SplineInterpolator``: ``geo(s, 1)`` is its derivative).
    knots
        Shape (m, n*d), metres.
    ss
        Increasing path parameters of the knots, shape (m,), metres of joint chord.

    Returns
    -------
    np.ndarray
        Shape (m-1, n), metres.
    """
    h = np.diff(ss)[:, None]
    slope = np.diff(knots, axis=0) / h
    fa = np.asarray(geo(ss[:-1], 1)).reshape(slope.shape) - slope
    fb = np.asarray(geo(ss[1:], 1)).reshape(slope.shape) - slope
    U = (h * fa).reshape(-1, n, d)
    W = (-h * (fa + fb)).reshape(-1, n, d)
    t = np.linspace(0.0, 1.0, BOUND_SUBINTERVALS + 1)
    bound = np.zeros(U.shape[:2])
    left = np.linalg.norm(U, axis=-1)  # |U + t W| at the part's left end, (m-1, n)
    for envelope, t1 in zip(_subinterval_envelope(), t[1:], strict=True):
        right = np.linalg.norm(U + t1 * W, axis=-1)
        bound = np.maximum(bound, envelope * np.maximum(left, right))
        left = right
    return bound


@dataclass(frozen=True)
class Fit:
    """A piece's spline and how far it strays from its polyline.

    Attributes
    ----------
    geo
        toppra ``SplineInterpolator`` through ``knots`` at ``ss``.
    ss
        Path parameters of the knots, shape (k,), metres of joint chord.
    knots
        Shape (k, n*d), metres: the piece's samples and the points added on their chords.
    original
        Which knots are the piece's samples (indices into ``ss``), shape (m,).
    offsets
        Per vehicle, the bound on the spline's distance from the polyline, shape (n,), m.
    ok
        Whether ``offsets`` is within the tolerance asked for.
    """

    geo: Any
    ss: np.ndarray
    knots: np.ndarray
    original: np.ndarray
    offsets: np.ndarray
    ok: bool


def fit_piece(pts: np.ndarray, n: int, d: int, tol: np.ndarray | None = None) -> Fit:
    """A cubic spline through ``pts`` (m, n*d) that keeps close to their polyline.

    A spline through sparse knots (long straight runs kept by the simplification) can swing
    off the polyline where it turns, proportionally to the length of the runs: 0.26 m
    into an obstacle of ``polygons_2d`` that the plan passed 0.16 m away from. Wherever
    the spline's bound (:func:`spline_offsets`) exceeds the tolerance on an interval, that
    interval and its neighbours get evenly spaced points of their chords as extra knots,
    at most :data:`MAX_KNOT_GAP` apart and, held to a budget, at least halving them (on
    the polyline, so within the thinning tolerance of the plan); evenly, so that no knot
    interval is short, which would concentrate the curvature, and with it the
    acceleration, between toppra's grid points. Intervals where the spline keeps close are
    left as they are.

    Parameters
    ----------
    pts
        The piece's samples, shape (m, n*d), metres.
    n, d
        Vehicles and axes.
    tol
        Per-vehicle tolerance of the spline's distance from the polyline, shape (n,),
        metres, or None: :data:`FIT_TOL` for every vehicle, best effort
        (:data:`MAX_REFINE` rounds of :data:`MAX_KNOT_GAP` knots only).

    Returns
    -------
    Fit
        The spline, its knots, and each vehicle's bound on its distance from the polyline.
        A vehicle with zero tolerance that strays ends the refinement at once (``ok``
        False): only straight pieces keep it on its polyline.
    """
    import toppra

    held = tol is not None
    limit = np.full(n, FIT_TOL) if tol is None else np.minimum(FIT_TOL, tol)
    knots, original = pts, np.arange(len(pts))
    rounds = MAX_BUDGET_REFINE if held else MAX_REFINE
    for r in range(rounds + 1):
        ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(knots, axis=0),
                                                             axis=1))])
        geo = toppra.SplineInterpolator(ss, knots, bc_type="natural" if len(knots) < 4
                                        else "not-a-knot")
        off = spline_offsets(geo, knots, ss, n, d) if len(knots) > 2 else np.zeros((1, n))
        stray = off > limit[None, :] + DEVIATION_TOL
        bad = stray.any(axis=1)
        if not bad.any() or r == rounds or stray[:, limit <= DEVIATION_TOL].any():
            break  # (no knots bring a curve onto its chord: zero tolerance means straight)
        bad = bad | np.r_[bad[1:], False] | np.r_[False, bad[:-1]]
        seg = np.linalg.norm(np.diff(knots, axis=0), axis=1)
        parts = np.maximum(1, np.ceil(seg / MAX_KNOT_GAP - 1e-9))
        if held:
            parts = np.maximum(parts, 2)
        parts = np.where(bad, parts, 1).astype(int)
        if np.all(parts[bad] == 1) or parts.sum() + 1 > MAX_KNOTS:
            break  # already as dense as the knots may be
        dense = [knots[:1]]
        for k, m in enumerate(parts):
            lam = np.arange(1, m + 1)[:, None] / m
            dense.append(knots[k] + lam * (knots[k + 1] - knots[k]))
        start = np.concatenate([[0], np.cumsum(parts)])
        knots, original = np.concatenate(dense), start[original]
    worst = off.max(axis=0)
    ok = tol is None or bool(np.all(worst <= tol + DEVIATION_TOL))
    return Fit(geo, ss, knots, original, worst, ok)


def worst_sample(fit: Fit, n: int, d: int, tol: np.ndarray) -> int:
    """The interior sample (index into the piece's samples) closest to the knot interval
    that exceeds ``tol`` (n,) the most, relative to the tolerance: where a piece that
    cannot be fitted is split into two rest-to-rest pieces (it has at least 3 samples)."""
    ss, original = fit.ss, fit.original
    off = spline_offsets(fit.geo, fit.knots, ss, n, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        excess = np.where(off > tol + DEVIATION_TOL,
                          (off - tol) / np.maximum(tol, np.finfo(float).tiny), 0.0).max(axis=1)
    k = int(np.argmax(excess))
    mid = 0.5 * (ss[k] + ss[k + 1])
    interior = np.arange(1, len(original) - 1)
    return int(interior[np.argmin(np.abs(ss[original[interior]] - mid))])
