"""Recording a tracked flight: the positions the tracker flew (``x``) against the
reference it was given (``arrays["x_ref"]``, same shape (K, n, d), metres).

Entities under ``/<method>`` besides those of :mod:`.positions`::

    vehicles/<i>/reference        the reference path, static, faint
    vehicles/<i>/reference/now    where the reference is at the current time
    vehicles/<i>/plan             the planned path before retiming (``x_plan``), static
    vehicles/<i>/measured         what the tracker measured (``y``: noise, held drop-outs)
    vehicles/<i>/body             a MuJoCo flight's rigid body (``body_x``, ``body_q``): a
                                  moving Transform3D (translation, quaternion) holding a
                                  static hull box, two rotor arms and four rotor discs,
                                  sized to the drone's radius r*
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
from trajopt.record.recorders import register
from trajopt.record.scene import (
    GHOST_ALPHA,
    POINT_UI_RADIUS,
    entity,
    log_points_over_time,
    log_scalar_series,
    pad3,
    palette,
    time_column,
    with_alpha,
)

#: Shares of the radius r* a drawn body spans: rotor arm (centre to rotor axis), rotor
#: disc radius, hull half-width and half-height.
ARM_SHARE, ROTOR_SHARE, HULL_SHARE, HULL_HEIGHT_SHARE = 0.7, 0.28, 0.22, 0.08
#: Points on a drawn rotor disc.
ROTOR_POINTS = 17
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


def log_bodies(rec: rr.RecordingStream, root: str, t: np.ndarray, result: Result) -> None:
    """A MuJoCo flight's bodies with their attitude: per drone a moving frame
    ``vehicles/<i>/body`` (translation: the flown position, in 2D at z = 0 beside the
    reference; rotation: ``body_q`` scalar-last) and static geometry in it."""
    bq, bx = result.arrays.get("body_q"), result.arrays.get("body_x")
    x = np.asarray(result.x, float)
    if bq is None or bx is None or np.shape(bq)[:2] != x.shape[:2]:
        return
    pos = pad3(x) if x.shape[-1] == 2 else np.asarray(bx, float)
    radii = np.asarray(result.radii if result.radii is not None else
                       np.full(x.shape[1], 0.1), float)
    colors = palette(x.shape[1])
    ring = np.linspace(0, 2 * np.pi, ROTOR_POINTS)
    for i in range(x.shape[1]):
        path = entity(root, "vehicles", i, "body")
        rec.send_columns(path, indexes=[time_column(t)], columns=rr.Transform3D.columns(
            translation=pos[:, i], quaternion=np.asarray(bq, float)[:, i]))
        r = float(radii[i])
        arm = ARM_SHARE * r / np.sqrt(2)
        tips = np.array([[arm, arm, 0], [-arm, arm, 0], [-arm, -arm, 0], [arm, -arm, 0]])
        rec.log(entity(root, "vehicles", i, "body", "hull"), rr.Boxes3D(
            half_sizes=[[HULL_SHARE * r, HULL_SHARE * r, HULL_HEIGHT_SHARE * r]],
            colors=[colors[i]], fill_mode="solid"), static=True)
        discs = [tip + ROTOR_SHARE * r * np.c_[np.cos(ring), np.sin(ring), np.zeros_like(ring)]
                 for tip in tips]
        rec.log(entity(root, "vehicles", i, "body", "rotors"), rr.LineStrips3D(
            [tips[[0, 2]], tips[[1, 3]], *discs], colors=[colors[i]],
            radii=[HULL_HEIGHT_SHARE * r / 4]), static=True)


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
    log_bodies(rec, root, np.asarray(result.t, float), result)
    log_arena(rec, root, result.problem)


def log_scene(rec: rr.RecordingStream, root: str, problem: object) -> None:
    """The static scene before a tracking result exists: a positions scene and the arena."""
    log_positions_scene(rec, root, problem)
    log_arena(rec, root, problem)


__all__ = ["agent_names", "log_bodies", "log_reference", "log_scene", "log_tracking_result",
           "reference_of"]


#: How ``tracking`` results and scenes are recorded (:data:`trajopt.record.RECORDERS`).
RECORDER = register("tracking", log_tracking_result, log_scene)
