"""Judging attitude trajectories (the ``attitudes`` family).

Family fields of the summary (besides the common ones, see :mod:`trajopt.metrics`):

``min_cone_margin_deg``
    Over the whole run, the smallest angle between a camera and an active obstacle vector
    minus the angle it must keep, degrees (negative = violation; None when no keep-out
    constraint was ever active). Measured on the continuous motion: every interval is
    cut into slerp sub-steps of at most 0.2 deg of rotation (at least :data:`SUBSAMPLES`),
    obstacle vectors recomputed from the interpolated attitudes with the judge's own
    geometry (:mod:`trajopt.maths.keep_out`, independent of the planners').
``min_cone_margin_where``
    Which constraint it was: ``"camera 0 of S2 vs plume 0 of S1"`` (None without cones).
``consensus_error_deg``
    Largest rotation angle between any two offset-removed final attitudes
    ``q^i ⊖ q_off^i``, degrees (None for protocol ``independent``).
``max_rate``, ``max_torque``
    Largest |w_j| (rad/s) and |τ_j| (N m) of the run, when the result holds them.
``unit_norm_error``
    Largest | |q| − 1 | over the samples.

A plan flown in MuJoCo (``trajopt track FILE --sim mujoco``,
:func:`trajopt.tracking.mujoco_bodies.fly_plan`) is judged on the *flown* attitudes, and adds:

``engine``
    ``mujoco``.
``sim_drift_max_deg``, ``sim_drift_final_deg``
    Largest and final rotation angle between a flown and a planned attitude (the plan's
    ``arrays["q_plan"]``) at the plan's times, degrees: the planner's own model error.
``plan_min_cone_margin_deg``
    The plan's cone margin measured the same way, degrees (None without cones).
``sim_real_time_factor``, ``sim_physics_steps``
    Simulated seconds per wall-clock second, and the engine's steps.

Common fields: ``goal_error_max`` is the largest final rotation angle to the target, rad;
``path_length_total`` the summed rotation angle of all spacecraft, rad; ``max_violation``
the deepest cone violation, rad. Clearances and radii are None in this family. A rate or
torque above its bound is a violation (status ``collided``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trajopt.maths import keep_out as judge
from trajopt.maths import quaternion as qt
from trajopt.metrics import NO_UNIT, Measures, register
from trajopt.models.result import Result

#: Unit of every summary field the family fills (with :data:`trajopt.metrics.COMMON_UNITS`;
#: the clearances stay None here).
UNITS: dict[str, str] = {
    "goal_error_max": "rad", "path_length_total": "rad", "max_violation": "rad",
    "min_cone_margin_deg": "deg", "min_cone_margin_where": NO_UNIT,
    "consensus_error_deg": "deg", "unit_norm_error": NO_UNIT, "max_rate": "rad/s",
    "max_torque": "N m", "engine": NO_UNIT, "sim_drift_max_deg": "deg",
    "sim_drift_final_deg": "deg", "plan_min_cone_margin_deg": "deg",
    "sim_real_time_factor": NO_UNIT, "sim_physics_steps": NO_UNIT,
}
#: Points per interval at which the cone margins are evaluated (1 = samples only).
SUBSAMPLES = 4
#: Relative slack on the rate and torque bounds (solver tolerance).
_BOUND_SLACK = 1e-6


def _consensus_error(p: np.ndarray) -> float:
    """Largest rotation angle between any two rows of ``p`` (n, 4), rad."""
    dots = np.abs(np.clip(p @ p.T, -1.0, 1.0))
    return float(2 * np.arccos(dots.min())) if len(p) > 1 else 0.0


def _describe(p, k: int) -> str | None:
    if k < 0:
        return None
    spec = p.cones[k]
    me = f"camera {spec.camera} of {p.spacecraft[spec.i].name}"
    if spec.kind == "inertial":
        return f"{me} vs inertial direction {np.round(spec.vector, 3).tolist()}"
    other = p.spacecraft[spec.j].name
    if spec.kind == "attitude":
        return f"attitude of {p.spacecraft[spec.i].name} vs attitude of {other}"
    what = "plume" if spec.kind == "plume" else "camera"
    return f"{me} vs {what} {spec.source} of {other}"


def min_cone_margin(result: Result, subsamples: int = SUBSAMPLES) -> float | None:
    """Smallest cone margin of the run on the slerp motion between samples, rad (None
    when no cone was ever active)."""
    return cone_margin_and_where(result, subsamples)[0]


def cone_margin_and_where(result: Result, subsamples: int = SUBSAMPLES
                          ) -> tuple[float | None, str | None]:
    """:func:`min_cone_margin` and which constraint it was (see the module docstring)."""
    p = result.problem
    if not p.cones:
        return None, None
    cones = judge.cones_of(p)
    q = np.asarray(result.q, float)
    step = judge.MAX_STEP
    if len(q) > 1:  # at least `subsamples` points per interval
        turn = 2 * np.arccos(np.clip(np.abs(np.einsum("kia,kia->ki", q[:-1], q[1:])), 0, 1))
        step = min(step, max(float(turn.max()) / subsamples, 1e-6))
    best, k = judge.min_margin_on_motion(cones, q, step)
    if not np.isfinite(best):
        return None, None
    return best, _describe(p, k)


def measure(result: Result) -> Measures:
    """Family fields and tolerances for ``result`` (see the module docstring)."""
    p = result.problem
    q = np.asarray(result.q)
    targets = result.targets if result.targets is not None else p.targets()
    final = q[-1]
    goal_err = max(float(qt.angle_between(final[i], targets[i])) for i in range(p.n))
    path = float(np.sum(qt.angle_between(q[:-1], q[1:]))) if len(q) > 1 else 0.0
    margin, where = cone_margin_and_where(result)
    cons = None
    if p.protocol != "independent":
        pf = np.array([qt.difference(final[i], p.offsets[i]) for i in range(p.n)])
        cons = float(np.degrees(_consensus_error(qt.normalize(pf))))
    checks = []
    fields: dict[str, Any] = {
        "goal_error_max": goal_err,
        "path_length_total": path,
        "max_violation": max(0.0, -margin) if margin is not None else 0.0,
        "min_cone_margin_deg": float(np.degrees(margin)) if margin is not None else None,
        "min_cone_margin_where": where,
        "consensus_error_deg": cons,
        "unit_norm_error": float(np.abs(np.linalg.norm(q, axis=-1) - 1).max()),
        "max_rate": None,
        "max_torque": None,
    }
    w, tau = result.arrays.get("w"), result.arrays.get("tau")
    for name, arr, limits, unit in (("rate", w, p.rate_limits, "rad/s"),
                                    ("torque", tau, p.torque_limits, "N m")):
        if arr is None:
            continue
        peak = np.abs(np.asarray(arr)).max(axis=(0, 2))  # per spacecraft
        fields[f"max_{name}"] = float(peak.max())
        over = peak - limits * (1 + _BOUND_SLACK) - 1e-9
        if (over > 0).any():
            i = int(np.argmax(over))
            checks.append(f"{name} bound of '{p.spacecraft[i].name}' exceeded "
                          f"({peak[i]:.4g} > {limits[i]:.4g} {unit})")
    if result.stats.get("engine") == "mujoco":
        fields.update(_engine_fields(result, q))
    return Measures(fields=fields, goal_tolerance=p.goal_tolerance, violation_tolerance=1e-6,
                    extra_status_checks=checks)


def _engine_fields(result: Result, q: np.ndarray) -> dict[str, Any]:
    """The fields of a MuJoCo flight of a plan (module docstring)."""
    out: dict[str, Any] = {"engine": "mujoco",
                           "sim_real_time_factor": result.stats.get("sim_real_time_factor"),
                           "sim_physics_steps": result.stats.get("sim_physics_steps")}
    q_plan = result.arrays.get("q_plan")
    if q_plan is not None and np.shape(q_plan) == q.shape:
        drift = np.degrees(qt.angle_between(q, np.asarray(q_plan, float)))
        out.update(sim_drift_max_deg=float(drift.max()), sim_drift_final_deg=float(
            drift[-1].max()))
    plan = result.parts.get("plan")
    if plan is not None:
        margin, _ = cone_margin_and_where(plan)
        out["plan_min_cone_margin_deg"] = None if margin is None else float(np.degrees(margin))
    return out


#: The family's judge (found by :data:`trajopt.metrics.JUDGES`).
JUDGE = register("attitudes", measure, UNITS)
