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
``retime_path_deviation``
    The largest certified distance of a drone's reference from its plan, metres (within
    its deviation budget, ``[retime] deviation_share`` of its E): the reference keeps the
    plan's clearance less the two drones' deviations.
``tracking_budget``
    The budget left for tracking: min over drones of E - the reference's deviation,
    metres. A plan that keeps r* + E, flown with every drone's tracking error below its
    own E - deviation (less its reference's chord sag between samples), cannot collide.
    Where a file's E is the thesis's detection width its plans promise r* only, so the
    width counted is 0 (the budget is minus the deviation).
``tracking_budget_margin``
    min over drones of (E - reference deviation - flown max tracking error), metres:
    negative when a drone's tracking error used more than the budget left to it.
``arena_margin_min``
    Smallest distance of a drone centre inside the arena, metres (negative: it left).
``plan_method``, ``plan_status``
    Where the plan came from and its own verdict.
``engine``
    What flew the reference: ``double_integrator`` or ``mujoco``.
``sim_airframe``, ``sim_contacts``, ``sim_contact_steps``
    (and ``sim_rotor_saturation_fraction``, ``sim_real_time_factor``, ``sim_physics_dt``)
    A MuJoCo flight's (:mod:`trajopt.tracking.mujoco_sim`): the quadrotor, the number of
    contacts the engine recorded (onsets of a touch between two bodies) and the physics
    steps with any contact, the share of rotor commands the mixer clipped to the rotors'
    thrust range, simulated seconds per wall-clock second of the engine loop, and the
    physics step (s). The flown clearances are those of the engine's body positions (in
    the problem's d axes: a 2D plan's clearances ignore altitude, which can only make
    them smaller).

A retimed reference that breaks its limits, a drone that leaves the arena, or a contact
the engine recorded, makes the run ``collided`` (a hard-constraint violation), as does any
contact (r*) on the flown positions. The safety width
E is judged as what it is for: a margin *spent* by the flight. A flown trajectory may enter
r* + E (that is the margin doing its job); the run is ``unsafe`` when the promise behind
the margin is broken: the plan itself enters its kept radii (``plan_status`` ``unsafe``),
or a drone whose E is a kept margin (E > 0) flew with a tracking error larger than the
budget its reference left it (``tracking_budget_margin`` below ``-SAFETY_TOL``, the drone
and its figures in the message).
"""

from __future__ import annotations

import numpy as np

from trajopt.metrics import FAMILY_UNIT_FIELDS, NO_UNIT, Measures, evaluate, register
from trajopt.metrics.positions import SAFETY_TOL, clearance_fields, kept_radii_of
from trajopt.metrics.positions import UNITS as POSITIONS_UNITS
from trajopt.models.geometry import path_length
from trajopt.models.problem import Problem
from trajopt.models.result import Result
from trajopt.tracking.retime import LIMIT_TOL, limit_ratios

#: Unit of every summary field of the family: the positions family's (the same judge of
#: the flown positions) and the tracking fields (see the module docstring).
UNITS: dict[str, str] = {
    **{k: POSITIONS_UNITS[k] for k in FAMILY_UNIT_FIELDS},
    "tracking_rmse": "m", "tracking_max_error": "m", "reference_min_clearance": "m",
    "retime_duration": "s", "retime_max_velocity_ratio": NO_UNIT,
    "retime_max_accel_ratio": NO_UNIT, "retime_limits_ok": NO_UNIT,
    "loop_spectral_radius": NO_UNIT, "closed_loop_stable": NO_UNIT,
    "command_saturation_fraction": NO_UNIT, "dropouts": NO_UNIT, "arena_margin_min": "m",
    "plan_method": NO_UNIT, "plan_status": NO_UNIT,
    "reference_min_safety_clearance": "m", "retime_path_deviation": "m",
    "tracking_budget": "m", "tracking_budget_margin": "m", "engine": NO_UNIT,
    "sim_airframe": NO_UNIT, "sim_contacts": NO_UNIT, "sim_contact_steps": NO_UNIT,
    "sim_rotor_saturation_fraction": NO_UNIT, "sim_real_time_factor": NO_UNIT,
    "sim_physics_dt": "s",
}
#: Contacts named in a ``collided`` message.
CONTACTS_NAMED = 3


def tracking_errors(x: np.ndarray, x_ref: np.ndarray) -> tuple[float, float]:
    """(RMS, max) over samples and drones of the position error |x - x_ref|, metres."""
    e = np.linalg.norm(np.asarray(x) - np.asarray(x_ref), axis=-1)
    return float(np.sqrt(np.mean(e * e))), float(e.max())


def arena_margin(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Smallest distance of any centre in ``x`` (..., d) to the box [lo, hi]'s boundary,
    positive inside, negative outside (by the worst coordinate), metres."""
    return float(np.minimum(x - lo, hi - x).min())


def _budget_fields(p: Problem, x: np.ndarray, x_ref: np.ndarray, deviation: np.ndarray
                   ) -> tuple[dict[str, float], list[str]]:
    """``retime_path_deviation``, ``tracking_budget``, ``tracking_budget_margin`` of a
    flight ``x`` (K, n, d) of the reference ``x_ref`` with per-drone deviations (n,), and
    the reasons the flight is ``unsafe``: each drone with a kept margin E > 0 whose flown
    tracking error exceeded E - its reference's deviation."""
    promised = np.asarray(p.kept_radii, float) - np.asarray(p.radii, float)  # E, or 0
    budget = promised - deviation
    error = np.linalg.norm(x - x_ref, axis=-1).max(axis=0)
    left = budget - error
    over = np.nonzero((promised > 0) & (left < -SAFETY_TOL))[0]
    names = [a.name for a in p.agents]
    reasons = [f"{names[i]} flew {error[i]:.4g} m off its reference, over its tracking "
               f"budget of {budget[i]:.4g} m (E = {promised[i]:.4g} m less the reference's "
               f"deviation {deviation[i]:.2g} m)" for i in over[:3]]
    if len(over) > 3:
        reasons.append(f"and {len(over) - 3} more drones over their tracking budget")
    return ({"retime_path_deviation": float(deviation.max(initial=0.0)),
             "tracking_budget": float(budget.min()),
             "tracking_budget_margin": float(left.min())}, reasons)


def _engine_fields(f: dict, s: dict) -> list[str]:
    """A MuJoCo flight's fields into ``f`` (from the run's stats ``s``); the reasons its
    run is ``collided`` (the engine's contacts)."""
    f["engine"] = s.get("engine")
    if s.get("engine") != "mujoco":
        return []
    f.update(sim_airframe=s.get("airframe"), sim_contacts=int(s.get("sim_contacts", 0)),
             sim_contact_steps=int(s.get("sim_contact_steps", 0)),
             sim_rotor_saturation_fraction=s.get("sim_rotor_saturation_fraction"),
             sim_real_time_factor=s.get("sim_real_time_factor"),
             sim_physics_dt=s.get("physics_dt"))
    if not f["sim_contacts"]:
        return []
    named = ", ".join(f"{a} - {b} at t = {t:.3f} s" for t, a, b in
                      s.get("sim_contact_events", [])[:CONTACTS_NAMED])
    return [f"the engine recorded {f['sim_contacts']} contact(s): {named}"]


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
    over_budget: list[str] = []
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
        if "ref_deviation" in arr:
            budget, over_budget = _budget_fields(p, x, np.asarray(arr["x_ref"]),
                                                 np.asarray(arr["ref_deviation"], float))
            f.update(budget)
    checks += _engine_fields(f, s)
    if f["loop_spectral_radius"] is not None:
        f["closed_loop_stable"] = bool(f["loop_spectral_radius"] < 1.0)
    if getattr(p, "arena_lo", None) is not None:
        f["arena_margin_min"] = arena_margin(x, p.arena_lo, p.arena_hi)
        if f["arena_margin_min"] < 0:
            out = sorted({p.agents[i].name for i in np.nonzero(
                ((x < p.arena_lo) | (x > p.arena_hi)).any(axis=(0, 2)))[0]})
            checks.append("left the arena: " + ", ".join(out))
    unsafe: list[str] = []
    if not f.get("collisions"):
        if f["plan_status"] == "unsafe":
            unsafe.append("the plan itself enters its kept safety radii (see the plan's "
                          "own verdict)")
        unsafe += over_budget
    return Measures(fields=f, goal_tolerance=float(p.goal_tolerance),
                    extra_status_checks=checks, unsafe=unsafe)


#: The family's judge (found by :data:`trajopt.metrics.JUDGES`).
JUDGE = register("tracking", measure, UNITS)
