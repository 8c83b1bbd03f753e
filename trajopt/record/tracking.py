"""Recording a tracked flight: the positions the tracker flew (``x``) against the
reference it was given (``arrays["x_ref"]``, same shape (K, n, d), metres).

Entities under ``/<method>`` besides those of :mod:`.positions`::

    vehicles/<i>/reference        the reference path, static, faint
    vehicles/<i>/reference/now    where the reference is at the current time
    vehicles/<i>/plan             the planned path before retiming (``x_plan``), static
    vehicles/<i>/measured         what the tracker measured (``y``: noise, held drop-outs)
    arena                         the box the drones must stay in (tracking problems)
    metrics/tracking_error/<i>    |x_i(k) - x_ref_i(k)|, metres
    metrics/control_norm/<i>      |u_i(k)|, the commanded acceleration, m/s^2
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from trajopt.models.result import Result
from trajopt.record.positions import (
    agent_names,
    line_width,
    log_paths,
    log_positions_result,
)
from trajopt.record.positions import log_scene as log_positions_scene
from trajopt.record.scene import (
    GHOST_ALPHA,
    POINT_UI_RADIUS,
    entity,
    log_points_over_time,
    log_scalar_series,
    pad3,
    palette,
    with_alpha,
)

#: Arrays that hold a reference trajectory, in order of preference.
REFERENCE_ARRAYS = ("x_ref",)


def reference_of(result: Result) -> np.ndarray | None:
    """The reference trajectory (K, n, d) metres of a tracked result, or None."""
    if result.x is None:
        return None
    for name in REFERENCE_ARRAYS:
        ref = result.arrays.get(name)
        if ref is not None and np.shape(ref) == np.shape(result.x):
            return np.asarray(ref, float)
    return None


def log_reference(rec: rr.RecordingStream, root: str, t: np.ndarray, x: np.ndarray,
                  x_ref: np.ndarray, names: list[str]) -> None:
    """The reference paths, the moving reference points and the tracking errors."""
    ref3 = pad3(x_ref)
    colors = palette(x.shape[1])
    log_paths(rec, root, ref3, colors, line_width(ref3), name="reference", alpha=GHOST_ALPHA)
    for i in range(x.shape[1]):
        now = entity(root, "vehicles", i, "reference", "now")
        log_points_over_time(rec, now, t, ref3[:, i])
        rec.log(now, rr.Points3D.from_fields(radii=[POINT_UI_RADIUS / 2],
                                             colors=[with_alpha(colors[i], 160)]), static=True)
        err = np.linalg.norm(x[:, i] - x_ref[:, i], axis=-1)
        log_scalar_series(rec, entity(root, "metrics", "tracking_error", i), t, err,
                          f"{root} tracking error {names[i]} (m)", colors[i])


def log_flight_extras(rec: rr.RecordingStream, root: str, t: np.ndarray, result: Result
                      ) -> None:
    """The plan before retiming (``x_plan``, static) and the measurements (``y``, moving)."""
    x = np.asarray(result.x, float)
    n, d = x.shape[1:]
    colors = palette(n)
    plan = result.arrays.get("x_plan")
    if plan is not None and np.ndim(plan) == 3 and np.shape(plan)[1:] == (n, d):
        plan3 = pad3(plan)
        log_paths(rec, root, plan3, colors, line_width(pad3(x)), name="plan", alpha=120)
    y = result.arrays.get("y")
    if y is not None and np.shape(y) == x.shape:
        y3 = pad3(y)
        for i in range(n):
            path = entity(root, "vehicles", i, "measured")
            log_points_over_time(rec, path, t, y3[:, i])
            rec.log(path, rr.Points3D.from_fields(radii=[POINT_UI_RADIUS / 2],
                                                  colors=[with_alpha(colors[i], 110)]),
                    static=True)


def log_arena(rec: rr.RecordingStream, root: str, problem: object) -> None:
    """The arena box ``arena_lo``..``arena_hi`` (d,) metres as a wireframe (static)."""
    lo, hi = getattr(problem, "arena_lo", None), getattr(problem, "arena_hi", None)
    if lo is None or hi is None:
        return
    lo3, hi3 = pad3(lo), pad3(hi)
    rec.log(entity(root, "arena"), rr.Boxes3D(
        mins=[lo3], sizes=[hi3 - lo3], colors=[[200, 200, 200, 120]],
        radii=[line_width(np.stack([lo3, hi3]))]), static=True)


#: Unit of a tracked flight's ``u``: the PID's acceleration command
#: (:func:`trajopt.tracking.tracker.fly`).
ACCEL_UNIT = "m/s²"


def log_tracking_result(rec: rr.RecordingStream, result: Result, root: str) -> None:
    """A tracked flight: everything :func:`.positions.log_positions_result` logs for the
    flown path, the reference, the plan, the measurements and the arena (``u`` is the
    PID's acceleration command, m/s^2)."""
    log_positions_result(rec, result, root, control_unit=ACCEL_UNIT)
    ref = reference_of(result)
    if ref is not None:
        x = np.asarray(result.x, float)
        log_reference(rec, root, np.asarray(result.t, float), x, ref,
                      agent_names(result.problem, x.shape[1]))
    log_flight_extras(rec, root, np.asarray(result.t, float), result)
    log_arena(rec, root, result.problem)


def log_scene(rec: rr.RecordingStream, root: str, problem: object) -> None:
    """The static scene before a tracking result exists: a positions scene and the arena."""
    log_positions_scene(rec, root, problem)
    log_arena(rec, root, problem)


__all__ = ["agent_names", "log_reference", "log_scene", "log_tracking_result", "reference_of"]


#: What :func:`trajopt.record.recorder_for` calls for a ``tracking`` result.
log_result = log_tracking_result
