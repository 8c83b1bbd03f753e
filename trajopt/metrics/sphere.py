"""Judging trajectories on a sphere (the ``sphere`` family).

``result.x`` holds **unit vectors**, shape (K, n, 3) (scaled positions in metres are in
``result.arrays["positions"]``). Between two samples a vehicle follows the shorter
great-circle arc at constant angular speed; every angle constraint is checked on these
continuous arcs:

- keep-out cones: the smallest angle between an arc and the cone axis, in closed form
  (:func:`trajopt.maths.sphere_geometry.arc_min_angle_to`);
- pairwise minimum angles β^ij: a certified lower bound on the smallest angle between two
  simultaneously moving vehicles (:func:`trajopt.maths.sphere_geometry.pair_arc_min_angles`),
  refined wherever it could decide the minimum or a violation.

Fields (angles in radians unless the name says ``_deg``):

``min_clearance``  smallest margin over all constraints and intervals (angle - bound);
``collisions``  constrained (pair or vehicle-cone) x interval combinations with a margin
below ``-VIOLATION_TOL``; ``min_pair_margin``, ``min_obstacle_margin``; ``min_pair_angle_deg``
(over all pairs, constrained or not); ``min_separation_km``: the smallest pair angle times
the radius of the sphere the problem is posed on: for aircraft the great-circle distance
at the mean Earth radius (6371.0088 km), otherwise the problem's ``[sphere] radius``;
``norm_error_max`` = max | |x| - 1 |; ``goal_error_max``: largest angle between a final
position and its target (None for a formation); ``path_length_total``: summed arc length on
the unit sphere (rad); ``path_length_km`` the same on the real sphere(s). The two km fields
are given only for a sphere of physical size (:func:`has_real_radius`): on the thesis's
unit sphere of 1 km radius they would repeat the radian figures. Units: :data:`UNITS`.

A formation has no prescribed place, so its goal is judged by :func:`formation_residual`
(field ``formation_residual``): at the formed state (before a [rotation] phase) every
vehicle's consensus pull must be balanced by the separations and cones it presses
against -- a run that stopped while the team still had somewhere to go (say, steps of
1e-12 rad that change the shape by less than the planner's settling test) is not
``reached``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from trajopt.maths.sphere_geometry import (
    PAIR_DOT_TOL,
    angle,
    arc_length,
    arc_min_angle_to,
    pair_arc_min_angles,
)
from trajopt.metrics import NO_UNIT, Measures, register
from trajopt.models.result import Result

#: Unit of every summary field of the family (with :data:`trajopt.metrics.COMMON_UNITS`):
#: angles on the unit sphere are radians; the km fields scale them by the real sphere.
UNITS: dict[str, str] = {
    "min_clearance": "rad", "max_violation": "rad", "goal_error_max": "rad",
    "path_length_total": "rad", "min_pair_margin": "rad", "min_obstacle_margin": "rad",
    "min_pair_angle_deg": "deg", "min_separation_km": "km", "path_length_km": "km",
    "norm_error_max": NO_UNIT, "formation_residual": NO_UNIT,
}
#: The thesis's "unit sphere of 1 km radius" (the default ``[sphere] radius``), metres: on
#: it a length in km is the angle in radians, so the km fields are left out (None).
UNIT_RADIUS_M = 1000.0
#: Metres in a kilometre.
M_PER_KM = 1000.0
#: A margin below -VIOLATION_TOL (rad) counts as a violation (solver accuracy ~1e-8).
VIOLATION_TOL = 1e-6
#: A formation is formed when no vehicle's unbalanced consensus pull exceeds this share of
#: the largest pull at the start (see :func:`formation_residual`).
FORMATION_TOL = 1e-2
#: Largest accepted | |x| - 1 | of a stored unit vector.
NORM_TOL = 1e-6
#: Above this many (interval, pair) combinations only the pairs that can come near are
#: bounded on the arcs (:func:`_pair_bounds_near`, k-d trees); below it all of them.
DENSE_LIMIT = 2_000_000


@dataclass(frozen=True)
class PairBounds:
    """Certified pair angles of a run, reduced over the pairs per interval (what the judge
    and the recording need; the (interval, pair) table itself is never formed for a large
    team). Each array has one entry per interval k -> k+1, shape (max(K-1, 1),) (one
    sample: its pair angles); angles and margins in radians."""

    #: smallest certified lower bound on the angle of any pair (constrained or not)
    min_angle: np.ndarray
    #: smallest margin (angle - β^ij) over the constrained pairs; inf without any
    min_margin: np.ndarray
    #: constrained pairs whose margin is below ``-VIOLATION_TOL``
    violations: np.ndarray


def pair_bounds(x: np.ndarray, sep: np.ndarray) -> PairBounds:
    """Certified smallest pair angles and margins over β^ij, per interval.

    Parameters
    ----------
    x
        Unit vectors, shape (K, n, 3).
    sep
        β^ij, shape (n, n), radians (0 where unconstrained).

    Angles are lower bounds on the continuous arcs (a single sample: the angles at it).
    Below :data:`DENSE_LIMIT` (interval, pair) combinations every pair is bounded on every
    arc; above it only those that can come near (:func:`_pair_bounds_near`, k-d trees), the
    others by a valid lower bound, so the smallest angle and every violation are exact.
    """
    K, n, _ = x.shape
    iu, ju = np.triu_indices(n, 1)
    beta = sep[iu, ju]
    constrained = beta > 0
    if K > 1 and (K - 1) * iu.size > DENSE_LIMIT:
        return _pair_bounds_near(x, sep, beta)
    if K == 1:
        th = angle(x[0, iu], x[0, ju])[None]
    else:
        th = _certified(x[:-1, iu].reshape(-1, 3), x[1:, iu].reshape(-1, 3),
                        x[:-1, ju].reshape(-1, 3), x[1:, ju].reshape(-1, 3),
                        np.tile(beta, K - 1), sep).reshape(K - 1, -1)
    rows = th.shape[0]
    if not constrained.any():
        return PairBounds(th.min(axis=1), np.full(rows, np.inf), np.zeros(rows, int))
    mc = th[:, constrained] - beta[None, constrained]
    return PairBounds(th.min(axis=1), mc.min(axis=1), (mc < -VIOLATION_TOL).sum(axis=1))


def _certified(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray,
               bb: np.ndarray, sep: np.ndarray) -> np.ndarray:
    """Certified lower bounds (m,) on the smallest angle of the pairs of arcs a0 -> a1,
    b0 -> b1 (each (m, 3)) whose bounds are ``bb`` (m,), refined only where it can matter:
    a coarse pass's smallest sampled margin bounds the global minimum from above, so only
    intervals whose coarse lower bound falls below it (or below their bound) are refined."""
    _, sampled = pair_arc_min_angles(a0, a1, b0, b1, refine_below=-np.inf)
    upper = float((sampled - bb).min())
    lower, _ = pair_arc_min_angles(a0, a1, b0, b1, refine_below=bb + max(upper, 0.0),
                                   dot_tol=dot_tolerance(sep))
    return lower


def dot_tolerance(sep: np.ndarray) -> float:
    """Accuracy asked of the certified pair bound, on the cosine: an error e on the cosine
    is e / sin θ on the angle, so for the small angles of air traffic (5 nmi is 1.5e-3
    rad) the default 1e-8 would blur the bound by 7e-6 rad, above :data:`VIOLATION_TOL`;
    this asks for a hundredth of it at the smallest separation."""
    b = sep[sep > 0]
    if b.size == 0:
        return PAIR_DOT_TOL
    return float(min(PAIR_DOT_TOL, 0.01 * VIOLATION_TOL * np.sin(b.min())))


def _pair_bounds_near(x: np.ndarray, sep: np.ndarray, beta: np.ndarray) -> PairBounds:
    """:func:`pair_bounds` for large teams: only the (interval, pair) combinations that can
    come within ``T`` are bounded on the arcs, the others get the valid lower bound ``T``
    (at sample k a pair θ_k apart stays >= θ_k - ω_i - ω_j over the interval, so pairs
    with θ_k >= T + 2 max ω are found out of reach by a k-d tree on the chords). T starts
    at β_max + 2 max ω and doubles until some pair comes closer than T and no pair out of
    reach could have a smaller margin than the best constrained one within reach, so the
    smallest angle and the smallest margin are exact and every violation is counted (a
    pair out of reach has the margin T - β^ij >= 2 max ω > 0); per interval they are
    lower bounds. Memory and time grow with the pairs that come near, not with all
    n(n-1)/2. ``beta``: β^ij of every pair i < j, in :func:`numpy.triu_indices` order."""
    K, n, _ = x.shape
    # the constrained pairs by decreasing β: the first one that is not a candidate of an
    # interval has the smallest margin T - β^ij of that interval's pairs out of reach
    order = np.flatnonzero(beta > 0)
    order = order[np.argsort(-beta[order], kind="stable")]
    w = angle(x[:-1], x[1:])
    wk = w.max(axis=1)
    T = max(float(beta.max(initial=0.0)), 1e-6) + 2.0 * float(wk.max())
    while True:
        ks, ii, jj = [], [], []
        for k in range(K - 1):
            chord = 2.0 * np.sin(min(T + 2.0 * wk[k], np.pi) / 2.0)
            pr = cKDTree(x[k]).query_pairs(chord, output_type="ndarray").reshape(-1, 2)
            pr.sort(axis=1)
            ks.append(np.full(len(pr), k))
            ii.append(pr[:, 0])
            jj.append(pr[:, 1])
        k_, i_, j_ = (np.concatenate(v).astype(int) for v in (ks, ii, jj))
        lower = np.empty(0)
        if k_.size:
            bb = sep[i_, j_]
            lower = _certified(x[k_, i_], x[k_ + 1, i_], x[k_, j_], x[k_ + 1, j_], bb, sep)
        if T >= np.pi:
            break
        if lower.size and lower.min() < T:
            # the smallest angle is exact; the smallest margin is too once no pair out of
            # reach (margin >= T - β_max) could undercut the best constrained candidate
            mc = (lower - bb)[bb > 0]
            if not order.size or (mc.size and mc.min() <= T - beta[order[0]]):
                break
        T = min(2.0 * T, np.pi)
    min_angle = np.full(K - 1, T)
    min_margin = np.full(K - 1, np.inf)
    violations = np.zeros(K - 1, int)
    col = i_ * n - i_ * (i_ + 1) // 2 + (j_ - i_ - 1)
    th = lower  # certified on the arcs (a pair within reach may still lie beyond T)
    bounds = np.searchsorted(k_, np.arange(K))  # k_ ascends: interval k is [b_k, b_k+1)
    for k in range(K - 1):
        s = slice(bounds[k], bounds[k + 1])
        cols, thk = col[s], th[s]
        if thk.size:
            min_angle[k] = min(T, float(thk.min()))
            c = beta[cols] > 0
            if c.any():
                mk = thk[c] - beta[cols[c]]
                min_margin[k] = float(mk.min())
                violations[k] = int((mk < -VIOLATION_TOL).sum())
        out = order[:cols.size + 1]
        outside = ~np.isin(out, cols, assume_unique=True)
        if outside.any():
            min_margin[k] = min(min_margin[k], T - beta[out[np.argmax(outside)]])
    return PairBounds(min_angle, min_margin, violations)


def obstacle_margins(x: np.ndarray, obstacles: tuple) -> np.ndarray:
    """Smallest angle from each arc to each cone axis minus its half-angle, closed form.

    Returns shape (max(K-1, 1), n, m), radians.
    """
    K, n, _ = x.shape
    a = x[:-1] if K > 1 else x
    b = x[1:] if K > 1 else x
    out = np.empty((a.shape[0], n, len(obstacles)))
    for j, ob in enumerate(obstacles):
        th = arc_min_angle_to(a.reshape(-1, 3), b.reshape(-1, 3), ob.axis)
        out[:, :, j] = th.reshape(a.shape[0], n) - ob.half_angle
    return out


def formation_residual(p: Any, x: np.ndarray) -> float:
    """The largest consensus pull of a vehicle at the state ``x`` (n, 3) that the
    constraints it presses against do not balance, over the largest pull at the start.

    Vehicle i's pull is the tangent part of ``-(L x)_i``; it is balanced when it lies in
    the cone of the tangent directions towards the neighbours whose pair angle is within
    one step (``max_step``, plus 1e-3 rad) of its minimum beta^ij, and towards the axes of
    the keep-out cones it is as close to (a non-negative least-squares fit; the residual
    is what is left). 0 at a KKT point of the formation, ~1 for a team that has not moved.
    """
    from scipy.optimize import nnls

    def pulls(z: np.ndarray) -> np.ndarray:
        y = p.graph.laplacian @ z
        return -(y - np.sum(y * z, axis=1, keepdims=True) * z)

    g0 = float(np.linalg.norm(pulls(np.asarray(p.starts, float)), axis=1).max())
    g = pulls(x)
    sep = np.asarray(p.separation, float)
    th = angle(x[:, None, :], x[None, :, :])
    reach = float(p.max_step) + 1e-3
    worst = 0.0
    for i in range(x.shape[0]):
        towards = [x[j] for j in range(x.shape[0])
                   if j != i and sep[i, j] > 0 and th[i, j] - sep[i, j] <= reach]
        towards += [ob.axis for ob in p.obstacles
                    if float(angle(x[i], ob.axis)) - ob.half_angle <= reach]
        N = [v - (v @ x[i]) * x[i] for v in towards]
        N = [v / np.linalg.norm(v) for v in N if np.linalg.norm(v) > 1e-12]
        res = float(np.linalg.norm(g[i])) if not N else float(nnls(np.stack(N, axis=1),
                                                                  g[i])[1])
        worst = max(worst, res)
    return worst / max(g0, 1e-12)


def has_real_radius(p: Any) -> bool:
    """Whether ``p`` is posed on a sphere of physical size (aircraft on the Earth, or a
    ``[sphere] radius`` other than the unit sphere's 1 km), whose km fields say more than
    the radian ones."""
    return bool(p.earth) or float(p.radius) != UNIT_RADIUS_M


def measure(result: Result) -> Measures:
    """Summary fields for a sphere result (see the module docstring)."""
    p = result.problem
    x = np.asarray(result.x, float)
    norm_err = float(np.abs(np.linalg.norm(x, axis=-1) - 1.0).max())
    xu = x / np.linalg.norm(x, axis=-1, keepdims=True)
    sep = np.asarray(p.separation, float)
    constrained = sep[np.triu_indices(x.shape[1], 1)] > 0
    fields: dict[str, Any] = {"norm_error_max": norm_err}
    margins = [np.inf]
    collisions = 0
    if x.shape[1] > 1:
        pb = pair_bounds(xu, sep)
        th_min = pb.min_angle.min()
        fields["min_pair_angle_deg"] = float(np.degrees(th_min))
        fields["min_separation_km"] = (float(th_min * float(p.radius) / M_PER_KM)
                                       if has_real_radius(p) else None)
        if constrained.any():
            fields["min_pair_margin"] = float(pb.min_margin.min())
            margins.append(fields["min_pair_margin"])
            collisions += int(pb.violations.sum())
    if p.obstacles:
        om = obstacle_margins(xu, p.obstacles)
        fields["min_obstacle_margin"] = float(om.min())
        margins.append(fields["min_obstacle_margin"])
        collisions += int((om < -VIOLATION_TOL).sum())
    fields["min_clearance"] = min(margins)
    fields["collisions"] = collisions
    viol = max(0.0, -fields["min_clearance"]) if np.isfinite(fields["min_clearance"]) else 0.0
    # a radial error | |x| - 1 | on the unit sphere is a length in sphere radii, which the
    # field reports as its arc-length equivalent (rad), beside the angular violations
    fields["max_violation"] = max(viol, norm_err if norm_err > NORM_TOL else 0.0)
    if result.targets is not None:
        fields["goal_error_max"] = float(angle(xu[-1], result.targets).max())
    lengths = arc_length(xu)
    fields["path_length_total"] = float(lengths.sum())
    fields["path_length_km"] = (float((lengths * p.scales).sum() / M_PER_KM)
                                if has_real_radius(p) else None)
    unmet = []
    if p.protocol == "formation" and x.shape[1] > 1:
        rot = getattr(p, "rotation", None)
        k = x.shape[0] - 1 - (rot.steps if rot is not None and x.shape[0] > rot.steps else 0)
        fields["formation_residual"] = formation_residual(p, xu[k])
        if not fields["formation_residual"] <= FORMATION_TOL:
            unmet.append(f"the formation is not formed: an unbalanced consensus pull of "
                         f"{fields['formation_residual']:.3g} of the initial one remains")
    return Measures(fields=fields, goal_tolerance=float(p.goal_tolerance),
                    violation_tolerance=VIOLATION_TOL, unmet=unmet)


#: The family's judge (found by :data:`trajopt.metrics.JUDGES`).
JUDGE = register("sphere", measure, UNITS)
