"""Judging a tracking run on the *flown* trajectories (appendix A).

The common fields (clearances, collisions, goal error, path length) are computed on
``result.x``, the trajectory the drones actually flew, with the continuous-segment code of
:mod:`trajopt.metrics.positions`: a drone that a gust pushes into another drone or an
obstacle has collided, whatever the plan said. Tracking fields:

``tracking_rmse``, ``tracking_max_error``
    RMS and maximum over samples and drones of |x - x_ref|, metres (x_ref: the retimed
    reference on the same times).
``reference_min_clearance``, ``reference_min_safety_clearance``
    The same clearances measured on the reference, metres (is the plan itself safe?):
    against the physical radii r* and against the kept radii (r* + E where E is a margin,
    r* where it is a detection width), as ``min_clearance`` / ``min_safety_clearance``
    are on the flown trajectory.
``retime_duration``, ``retime_max_velocity_ratio``, ``retime_max_accel_ratio``, ``retime_limits_ok``
    The retimed reference's length in seconds and its worst |v_a|/v_max_a, |a_a|/a_max_a
    on the output samples (toppra's grid, midpoints and the tracker's samples).
``loop_spectral_radius``, ``closed_loop_stable``
    Of the sampled PID loop of one axis (:func:`trajopt.tracking.tracker.spectral_radius`).
``command_saturation_fraction``, ``dropouts``
    Share of command components at their limit; number of lost measurements.
``arena_margin_min``
    Smallest distance of a drone centre inside the arena, metres (negative: it left).
``plan_method``, ``plan_status``
    Where the plan came from and its own verdict.

A retimed reference that breaks its limits, or a drone that leaves the arena, makes the
run ``collided`` (a hard-constraint violation); a flight that keeps r* but enters a kept
safety radius is ``unsafe`` (the worst pair and time in the message), as a plan is.
"""

from __future__ import annotations

import numpy as np

from trajopt.metrics import Measures, evaluate
from trajopt.metrics.positions import clearance_fields, kept_radii_of, safety_check
from trajopt.models.geometry import path_length
from trajopt.models.result import Result
from trajopt.tracking.retime import LIMIT_TOL, limit_ratios


def tracking_errors(x: np.ndarray, x_ref: np.ndarray) -> tuple[float, float]:
    """(RMS, max) over samples and drones of the position error |x - x_ref|, metres."""
    e = np.linalg.norm(np.asarray(x) - np.asarray(x_ref), axis=-1)
    return float(np.sqrt(np.mean(e * e))), float(e.max())


def arena_margin(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Smallest distance of any centre in ``x`` (..., d) to the box [lo, hi]'s boundary,
    positive inside, negative outside (by the worst coordinate), metres."""
    return float(np.minimum(x - lo, hi - x).min())


def measure(result: Result) -> Measures:
    """Summary fields of a tracking result (see the module docstring)."""
    p = result.problem
    x = np.asarray(result.x, float)
    radii = np.asarray(result.radii, float)
    kept = kept_radii_of(result)
    obstacles = tuple(p.obstacles)
    f = clearance_fields(x, radii, kept, obstacles)
    f["max_violation"] = max(0.0, -f["min_clearance"])
    if result.targets is not None:
        f["goal_error_max"] = float(np.linalg.norm(x[-1] - result.targets, axis=1).max())
    f["path_length_total"] = float(path_length(x).sum())
    s, arr = result.stats, result.arrays
    plan = result.parts.get("plan")  # the planner's own run, judged as its family judges it
    f.update(plan_method=s.get("plan_method"),
             plan_status=evaluate(plan)["status"] if plan is not None else s.get("plan_status"),
             retime_duration=s.get("retime_duration"),
             loop_spectral_radius=s.get("loop_spectral_radius"))
    checks: list[str] = []
    if "x_ref" in arr:
        f["tracking_rmse"], f["tracking_max_error"] = tracking_errors(x, arr["x_ref"])
        ref = clearance_fields(np.asarray(arr["x_ref"]), radii, kept, obstacles)
        f["reference_min_clearance"] = ref["min_clearance"]
        f["reference_min_safety_clearance"] = ref["min_safety_clearance"]
        rv, ra = limit_ratios(arr["v_ref"], arr["a_ref"], p.v_max, p.a_max)
        rv = max(rv, s.get("retime_max_velocity_ratio", 0.0))
        ra = max(ra, s.get("retime_max_accel_ratio", 0.0))
        f.update(retime_max_velocity_ratio=rv, retime_max_accel_ratio=ra,
                 retime_limits_ok=bool(rv <= 1 + LIMIT_TOL and ra <= 1 + LIMIT_TOL))
        if not f["retime_limits_ok"]:
            checks.append(f"the retimed reference exceeds its limits (|v|/v_max = {rv:.4g}, "
                          f"|a|/a_max = {ra:.4g})")
        f["command_saturation_fraction"] = float(np.mean(arr["saturated"])) \
            if np.size(arr["saturated"]) else 0.0
        f["dropouts"] = int(np.sum(arr["dropped"]))
    if f["loop_spectral_radius"] is not None:
        f["closed_loop_stable"] = bool(f["loop_spectral_radius"] < 1.0)
    if getattr(p, "arena_lo", None) is not None:
        f["arena_margin_min"] = arena_margin(x, p.arena_lo, p.arena_hi)
        if f["arena_margin_min"] < 0:
            out = sorted({p.agents[i].name for i in np.nonzero(
                ((x < p.arena_lo) | (x > p.arena_hi)).any(axis=(0, 2)))[0]})
            checks.append("left the arena: " + ", ".join(out))
    return Measures(fields=f, goal_tolerance=float(p.goal_tolerance),
                    extra_status_checks=checks, unsafe=safety_check(result, x, f, obstacles))
