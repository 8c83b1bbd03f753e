"""Judging trajectories of vehicles in 2D/3D (positions, tracking and any family whose
result holds ``x`` (K, n, d) in metres with radii).

Clearances are measured on the continuous straight segments between samples, by the one
clearance geometry (:mod:`trajopt.models.geometry`, never a planner's code): for two
vehicles moving linearly during an interval the closest approach in closed form, for the
pairs a k-d tree on the swept segments finds (never all pairs of a big team); for a
static obstacle the exact distance from the segment to the obstacle.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trajopt.metrics import NO_UNIT, Measures, register
from trajopt.models.geometry import (
    all_pair_clearances,
    obstacle_clearances,
    pair_clearance_stats,
    path_length,
)
from trajopt.models.problem import Obstacle
from trajopt.models.result import Result

#: Unit of every summary field of the family (with :data:`trajopt.metrics.COMMON_UNITS`);
#: an assignment costed in squared distances is m² (:func:`units`).
UNITS: dict[str, str] = {
    "min_clearance": "m", "min_safety_clearance": "m", "max_violation": "m",
    "goal_error_max": "m", "path_length_total": "m", "path_ratio": NO_UNIT,
    "makespan_s": "s", "legs_visited": NO_UNIT, "assignment": NO_UNIT,
    "assignment_cost": "m", "assignment_cost_file": "m",
}
#: The unit of an assignment cost that sums squared distances.
SQUARED_COST_UNIT = "m²"


def units(problem: Any) -> dict[str, str]:
    """The units that depend on ``problem``: its assignment's cost in m² when it sums
    squared distances (``[assignment] cost = "squared"``)."""
    a = getattr(problem, "assignment", None)
    if a is not None and a.cost_kind == "squared":
        return {"assignment_cost": SQUARED_COST_UNIT, "assignment_cost_file": SQUARED_COST_UNIT}
    return {}


def pair_clearances(x: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach minus the radii sum for every pair and interval (all pairs: for
    small teams; the verdict uses the candidate search of :func:`clearance_fields`).

    Parameters
    ----------
    x
        Shape (K, n, d), metres.
    radii
        Shape (n,), metres.

    Returns
    -------
    (clearance, pairs): clearance of shape (K-1, P) in metres for the P = n(n-1)/2 pairs
    listed in ``pairs`` (P, 2); at K = 1 the single sample is used.
    """
    return all_pair_clearances(x, np.asarray(radii, float))


def clearance_fields(x: np.ndarray, radii: np.ndarray, kept_radii: np.ndarray,
                     obstacles: tuple[Obstacle, ...]) -> dict[str, Any]:
    """``min_clearance``, ``collisions``, ``min_safety_clearance`` of a trajectory.

    ``min_clearance`` is measured against the physical radii ``radii`` (n,),
    ``min_safety_clearance`` against the kept radii ``kept_radii`` (n,)
    (:attr:`trajopt.models.problem.Agent.kept_radius`: r* + E where E is a margin, r*
    where it is the thesis's detection width), both metres on the continuous segments.
    ``collisions`` counts (pair or vehicle-obstacle) x interval combinations with negative
    clearance. Obstacles have no safety width: the safety clearance to an obstacle uses the
    vehicle's kept radius alone. Pairs are measured only where they can come near
    (:func:`trajopt.models.geometry.pair_clearance_stats`: a k-d tree on the swept
    segments, exact minimum), so a team of thousands is judged without all its pairs.
    """
    radii = np.asarray(radii, float)
    kept_radii = np.asarray(kept_radii, float)
    mins, minsafe, collisions = [np.inf], [np.inf], 0
    if x.shape[1] > 1:
        st = pair_clearance_stats(x, radii, kept_radii)
        mins.append(st["min_clearance"])
        minsafe.append(st["min_safety_clearance"])
        collisions += st["collisions"]
    if obstacles:
        c = obstacle_clearances(x, radii, obstacles)
        mins.append(float(c.min()))
        minsafe.append(float((c + radii[None, :, None] - kept_radii[None, :, None]).min()))
        collisions += int((c < 0).sum())
    return {  # np.min: a NaN (a non-finite position) is reported, not hidden
        "min_clearance": float(np.min(mins)),
        "collisions": collisions,
        "min_safety_clearance": float(np.min(minsafe)),
    }


#: Numerical tolerance of the kept radii, metres: a run whose continuous segments come
#: closer than the sum of the kept radii (or a kept radius to an obstacle) by more than
#: this is ``unsafe``. 1 micrometre: the safety layer's exact repair keeps them to rounding
#: (1e-12 m), the horizon methods' final guard replays anything inside them, and no team's
#: tolerance to be flown (a tracking error) is anywhere near it.
SAFETY_TOL = 1e-6


def kept_radii_of(result: Result) -> np.ndarray:
    """The radii ``result`` is judged to keep, shape (n,), metres: the problem's
    ``kept_radii`` (r* + E where E is a margin, r* where it is a detection width), else
    (a problem without them) the result's safety radii."""
    kept = getattr(result.problem, "kept_radii", None)
    safety = np.asarray(result.safety_radii if result.safety_radii is not None
                        else result.radii, float)
    if kept is None or np.shape(kept) != safety.shape:
        return safety
    return np.asarray(kept, float)


def worst_safety_entry(t: np.ndarray, x: np.ndarray, kept_radii: np.ndarray,
                       obstacles: tuple[Obstacle, ...], names: list[str]) -> str:
    """Where a trajectory comes deepest into the kept radii: the pair (or vehicle and
    obstacle), how deep (metres) and the interval's start time (seconds), as one sentence.
    ``t`` (K,) s, ``x`` (K, n, d) and ``kept_radii`` (n,) metres."""
    worst, where = np.inf, ""
    K = x.shape[0]

    def at(k: int) -> float:
        return float(t[min(k, K - 1)])

    if x.shape[1] > 1:
        st = pair_clearance_stats(x, kept_radii, kept_radii)
        if st["worst_safety"] is not None and st["min_clearance"] < worst:
            k, i, j = st["worst_safety"]
            worst = st["min_clearance"]
            where = f"'{names[i]}' and '{names[j]}' at t = {at(k):.4g} s"
    if obstacles:
        c = obstacle_clearances(x, kept_radii, obstacles)
        k, a, b = np.unravel_index(int(np.argmin(c)), c.shape)
        if c[k, a, b] < worst:
            worst = float(c[k, a, b])
            where = f"'{names[a]}' and obstacle '{obstacles[b].name}' at t = {at(k):.4g} s"
    return (f"entered the kept safety radii by {-worst:.4g} m (tolerance {SAFETY_TOL:g} m): "
            f"{where}")


def safety_check(result: Result, x: np.ndarray, fields: dict[str, Any],
                 obstacles: tuple[Obstacle, ...]) -> list[str]:
    """The reason ``result`` (trajectory ``x`` (K, n, d) metres) is ``unsafe``: it has no
    collision (``fields["collisions"]``) but its ``min_safety_clearance`` is below
    ``-SAFETY_TOL``; empty when it keeps the kept radii (or collides: that verdict
    stands)."""
    ms = fields.get("min_safety_clearance")
    if ms is None or not np.isfinite(ms) or ms >= -SAFETY_TOL or fields.get("collisions"):
        return []
    names = [getattr(a, "name", str(k)) for k, a in
             enumerate(getattr(result.problem, "agents", ()))]
    names += [str(k) for k in range(len(names), x.shape[1])]
    return [worst_safety_entry(np.asarray(result.t, float), x, kept_radii_of(result),
                               obstacles, names)]


def step_violation(x: np.ndarray, limits: np.ndarray) -> float:
    """Largest excess of a per-step displacement over its bound (n,), metres (0 if none)."""
    if x.shape[0] < 2:
        return 0.0
    steps = np.linalg.norm(np.diff(x, axis=0), axis=-1)
    return float(max(0.0, (steps - limits[None, :]).max()))


#: Relative tolerance on the step bound (solvers meet bounds to ~1e-8 relative).
STEP_TOL_REL = 1e-6


def leg_visits(x: np.ndarray, legs: tuple[np.ndarray, ...], tol: float) -> list[int]:
    """For a tour, the sample at which each leg was completed, in order.

    Leg k counts as visited at the first sample after leg k-1's visit at which every
    vehicle is within ``tol`` (metres) of its leg-k goal; -1 marks a leg (and all after it)
    never visited. ``x`` is (K, n, d), each leg (n, d).
    """
    k, out = 0, []
    for goal in legs:
        if k < 0:
            out.append(-1)
            continue
        err = np.linalg.norm(x[k + 1:] - goal, axis=-1).max(axis=1)
        hit = np.flatnonzero(err <= tol)
        k = k + 1 + int(hit[0]) if hit.size else -1
        out.append(k)
    return out


def path_ratio(x: np.ndarray, goals: tuple[np.ndarray, ...] | list[np.ndarray]
               ) -> float | None:
    """Total path length over the sum of the straight distances, dimensionless.

    ``x`` (K, n, d) metres; ``goals`` the goals visited in order, each (n, d) (one entry
    for a plain problem, the legs for a tour): the straight distance of agent i is the
    polyline ``x[0, i] -> goals[0][i] -> ... -> goals[-1][i]``. None when that sum is 0.
    """
    chain = np.concatenate([x[:1]] + [np.asarray(g, float)[None] for g in goals])
    straight = float(np.linalg.norm(np.diff(chain, axis=0), axis=-1).sum())
    if straight <= 0.0:
        return None
    return float(path_length(x).sum()) / straight


def makespan(t: np.ndarray, x: np.ndarray, targets: np.ndarray, tol: float) -> float | None:
    """Time after which every vehicle stays within ``tol`` of its target, seconds from
    ``t[0]``.

    Positions move on straight segments between samples, and a ball is convex, so once
    every vehicle is inside at a sample it stays inside until a sample where one is out.
    The time is exact on the segments: the last interval on which a vehicle is outside at
    its start gives the entry times (the first root of ``|a + s (b - a) - g| = tol``); the
    latest of them is the makespan. ``t`` (K,) s, ``x`` (K, n, d) and ``targets`` (n, d)
    metres. None when a vehicle is outside at the last sample (the team never settles).
    """
    err = np.linalg.norm(x - targets[None], axis=-1)  # (K, n)
    out = np.flatnonzero((err > tol).any(axis=1))
    if out.size == 0:
        return 0.0
    k = int(out[-1])
    if k == len(t) - 1:
        return None
    a = x[k] - targets
    v = x[k + 1] - x[k]
    late = err[k] > tol
    A = (v[late] ** 2).sum(axis=1)
    B = 2 * (a[late] * v[late]).sum(axis=1)
    C = (a[late] ** 2).sum(axis=1) - tol ** 2  # > 0, and A + B + C <= 0 (inside at k + 1)
    disc = np.maximum(B ** 2 - 4 * A * C, 0.0)
    s = (-B - np.sqrt(disc)) / (2 * A)
    return float(t[k] - t[0] + np.clip(s, 0.0, 1.0).max() * (t[k + 1] - t[k]))


def measure(result: Result) -> Measures:
    """Summary fields for a positions result (see :mod:`trajopt.metrics`)."""
    p = result.problem
    x = result.x
    radii = np.asarray(result.radii, float)
    obstacles = tuple(getattr(p, "obstacles", ()))
    fields = clearance_fields(x, radii, kept_radii_of(result), obstacles)
    limits = p.step_limits if hasattr(p, "step_limits") else None
    viol = 0.0
    if limits is not None and result.stats.get("step_bounded", True):
        viol = step_violation(x, limits * (1 + STEP_TOL_REL))
    fields["max_violation"] = max(viol, max(0.0, -fields["min_clearance"]))
    if result.targets is not None:
        fields["goal_error_max"] = float(np.linalg.norm(x[-1] - result.targets, axis=1).max())
    fields["path_length_total"] = float(path_length(x).sum())
    tol = float(getattr(p, "goal_tolerance", 1e-3))
    unmet = []
    legs = tuple(getattr(p, "legs", ()))
    fields["path_ratio"] = fields["makespan_s"] = None
    if result.targets is not None:
        fields["path_ratio"] = path_ratio(x, legs or (result.targets,))
        fields["makespan_s"] = makespan(np.asarray(result.t, float), x,
                                        np.asarray(result.targets, float), tol)
    a = getattr(p, "assignment", None)
    if a is not None:  # trajopt.frontends.assignment
        fields["assignment"] = a.describe([ag.name for ag in p.agents])
        fields["assignment_cost"] = a.cost
        fields["assignment_cost_file"] = a.cost_file
    if legs:
        visits = leg_visits(x, legs, tol)
        fields["legs_visited"] = sum(v >= 0 for v in visits)
        if visits[-1] < 0 or min(visits) < 0:
            unmet.append(f"visited {fields['legs_visited']} of {len(legs)} tour legs in order")
    return Measures(fields=fields, goal_tolerance=tol, unmet=unmet,
                    unsafe=safety_check(result, x, fields, obstacles))


#: The family's judge (found by :data:`trajopt.metrics.JUDGES`).
JUDGE = register("positions", measure, UNITS, problem_units=units)
