"""Recording attitude manoeuvres (thesis chapter 4): quaternions ``q`` (K, n, 4),
scalar-last, rotating body-frame vectors into the inertial frame (trajopt's convention,
the same as Rerun's ``Transform3D(quaternion=[x, y, z, w])`` of a child frame).

Entities under ``/<method>``::

    spacecraft/<i>                 a moving frame: Transform3D (translation, quaternion)
    spacecraft/<i>/body            the body, a box in its own frame, labelled (static)
    spacecraft/<i>/axes            the body axes (static, in the body frame)
    spacecraft/<i>/cameras         camera boresights, arrows in the body frame (static)
    spacecraft/<i>/thrusters       thruster plume directions, arrows in the body frame
    spacecraft/<i>/sphere          the sphere of radius r_i whose plume entry gives the
                                   obstacle vector (4.4.3), faint wireframe (static)
    targets/<i>                    the goal attitude's axes at spacecraft i, faint (static)
    cones/<k>                      keep-out cone k: a line fan of its half-angle about the
                                   obstacle vector, at the camera owner (world frame; empty
                                   while inactive)
    cones/<k>/camera               the constrained camera's direction, world frame
    metrics/cone_margin/<k>        camera-to-obstacle angle minus the required angle, rad
    metrics/min_cone_margin        the smallest of them at each sample, rad
    metrics/attitude_error/<i>     angle from the current to the target attitude, rad
    metrics/rate_norm/<i>          |w_i|, rad/s (when the result has ``w``)
    metrics/control_norm/<i>       |tau_i|, N m (when the result has ``tau``)
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from trajopt.maths.quaternion import angle_between, rotate
from trajopt.models.result import Result
from trajopt.record.positions import agent_names
from trajopt.record.recorders import register
from trajopt.record.scene import (
    GHOST_ALPHA,
    entity,
    log_scalar_series,
    palette,
    time_column,
    with_alpha,
)

#: Distance between spacecraft laid out in a row when the problem gives no positions, m.
ROW_SPACING = 3.0
#: Size of a drawn body and of its axes as fractions of the spacing between spacecraft.
BODY_FRACTION, AXES_FRACTION = 0.25, 0.45
#: Length of camera/thruster arrows and of cone fans, fraction of the spacing.
ARROW_FRACTION, FAN_FRACTION = 0.6, 0.5
#: Lines of a cone fan.
FAN_LINES = 16
#: Colours of cameras, thrusters and cones, RGBA.
CAMERA_COLOR, THRUSTER_COLOR = (40, 170, 255, 255), (255, 120, 30, 255)
CONE_COLOR = (255, 60, 60, 150)


def spacecraft_positions(problem: object, n: int) -> np.ndarray:
    """Where each spacecraft is drawn, shape (n, 3) metres: the problem's ``positions``
    (or its agents' ``position``), else a row along x, :data:`ROW_SPACING` apart. A team
    whose frames coincide (the same-frame problems of 4.5.1-4.5.2) is drawn side by side
    in a row too, so that every spacecraft can be seen."""
    pos = getattr(problem, "positions", None)
    if pos is None or np.shape(pos) != (n, 3):
        agents = getattr(problem, "agents", None) or ()
        pos = (np.array([a.position for a in agents], float) if len(agents) == n and all(
            getattr(a, "position", None) is not None for a in agents) else None)
    if pos is not None:
        pos = np.asarray(pos, float)
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)[np.triu_indices(n, 1)]
        if n < 2 or d.min() > 0:
            return pos
    return np.c_[ROW_SPACING * np.arange(n), np.zeros(n), np.zeros(n)]


def spacing(positions: np.ndarray) -> float:
    """Smallest distance between two spacecraft (or :data:`ROW_SPACING` for one), m."""
    n = len(positions)
    if n < 2:
        return ROW_SPACING
    d = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    return float(d[np.triu_indices(n, 1)].min()) or ROW_SPACING


def log_spacecraft_styles(rec: rr.RecordingStream, root: str, problem: object, n: int
                          ) -> np.ndarray:
    """Static bodies, axes and labels of ``n`` spacecraft; returns their positions (n, 3)."""
    pos = spacecraft_positions(problem, n)
    size = spacing(pos)
    colors = palette(n)
    names = agent_names(problem, n)
    for i in range(n):
        sc = entity(root, "spacecraft", i)
        rec.log(entity(root, "spacecraft", i, "body"), rr.Boxes3D(
            half_sizes=[[BODY_FRACTION * size / 2] * 3], colors=[colors[i]], labels=[names[i]],
            fill_mode=rr.components.FillMode.Solid), static=True)
        rec.log(entity(root, "spacecraft", i, "axes"), rr.Arrows3D(
            vectors=np.eye(3) * AXES_FRACTION * size,
            colors=[[230, 60, 60], [60, 200, 60], [60, 90, 230]]), static=True)
        rec.log(sc, rr.TransformAxes3D(AXES_FRACTION * size / 3), static=True)
        craft = _craft(problem, i)
        if craft is None:
            continue
        cams = np.asarray(getattr(craft, "cameras", np.zeros((0, 3))), float).reshape(-1, 3)
        if len(cams):
            rec.log(entity(root, "spacecraft", i, "cameras"), rr.Arrows3D(
                vectors=cams * ARROW_FRACTION * size, colors=[CAMERA_COLOR] * len(cams),
                labels=[f"camera {c}" for c in range(len(cams))]), static=True)
        thr = [np.asarray(th.direction, float) for th in getattr(craft, "thrusters", ())]
        if thr:
            rec.log(entity(root, "spacecraft", i, "thrusters"), rr.Arrows3D(
                vectors=np.array(thr) * ARROW_FRACTION * size,
                colors=[THRUSTER_COLOR] * len(thr)), static=True)
        r = float(getattr(craft, "sphere_radius", 0.0) or 0.0)
        if r > 0:
            rec.log(entity(root, "spacecraft", i, "sphere"), rr.Ellipsoids3D(
                half_sizes=[[r, r, r]], colors=[with_alpha(colors[i], 40)],
                fill_mode=rr.components.FillMode.MajorWireframe), static=True)
    return pos


def _craft(problem: object, i: int) -> object | None:
    """Spacecraft ``i`` of an attitudes problem (``problem.spacecraft[i]``), if any."""
    team = getattr(problem, "spacecraft", None)
    return team[i] if team is not None and i < len(team) else None


def cone_fan(origin: np.ndarray, axis: np.ndarray, half_angle: float, length: float,
             lines: int = FAN_LINES) -> list[np.ndarray]:
    """A cone drawn as ``lines`` segments from ``origin`` (3,) at ``half_angle`` (rad)
    about the unit ``axis`` (3,), each ``length`` long, plus the closed rim; a list of
    strips (2, 3) and one (lines+1, 3)."""
    from trajopt.record.sphere import cone_circle

    rim = origin + length * cone_circle(axis, half_angle, lines)
    return [np.stack([origin, p]) for p in rim[:-1]] + [rim]


def log_cones(rec: rr.RecordingStream, root: str, problem: object, t: np.ndarray,
              q: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Keep-out cones over time and their margins; returns the margins (K, C) rad with
    NaN where a cone is inactive (no plume intersection).

    Cone k of camera ``c`` of spacecraft ``i`` is the set of directions within
    ``cone.angle`` of its obstacle vector y_k(t) (plume entry, other camera or inertial
    vector): the camera must stay outside it. Vectors and margins come from the judge's
    geometry (:mod:`trajopt.maths.keep_out`), so the recording shows what the verdict
    measured; an attitude separation has a margin (the rotation angle between the two
    attitudes less its bound) but no fan. Drawn at spacecraft i's position, world frame.
    """
    from trajopt.maths import keep_out

    cones = tuple(getattr(problem, "cones", ()) or ())
    K = len(t)
    if not cones:
        return np.full((K, 0), np.nan)
    qn = np.asarray(q, float)
    qn = qn / np.linalg.norm(qn, axis=-1, keepdims=True)
    spec = keep_out.cones_of(problem)
    ys, active = keep_out.obstacle_vectors(spec, qn)
    margins = keep_out.margins(spec, qn)
    margins[~np.isfinite(margins)] = np.nan  # inactive: +inf in the judge's geometry
    length = FAN_FRACTION * spacing(positions)
    for k, cone in enumerate(cones):
        strips = []
        cams = rotate(qn[:, cone.i], np.asarray(spec.camera[k], float)) * length * 1.2
        for s in range(K):
            if not active[s, k]:
                strips.append([])
                continue
            strips.append(cone_fan(positions[cone.i], ys[s, k], cone.angle, length))
        path = entity(root, "cones", k)
        lengths = [len(st) for st in strips]
        rec.send_columns(path, indexes=[time_column(t)], columns=rr.LineStrips3D.columns(
            strips=[st for row in strips for st in row]).partition(lengths))
        rec.log(path, rr.LineStrips3D.from_fields(
            colors=[CONE_COLOR], radii=[length / 200],
            labels=[f"{cone.kind} cone of camera {cone.camera} of {cone.i}"]), static=True)
        cam_path = entity(root, "cones", k, "camera")
        rec.send_columns(cam_path, indexes=[time_column(t)], columns=rr.Arrows3D.columns(
            vectors=cams).partition([1] * K))
        rec.log(cam_path, rr.Arrows3D.from_fields(
            origins=[positions[cone.i]], colors=[CAMERA_COLOR]), static=True)
        log_scalar_series(rec, entity(root, "metrics", "cone_margin", k), t, margins[:, k],
                          f"{root} cone {k} margin (rad)")
    with np.errstate(all="ignore"):
        best = np.where(np.isnan(margins).all(axis=1), np.nan, np.nanmin(
            np.where(np.isnan(margins), np.inf, margins), axis=1))
    log_scalar_series(rec, entity(root, "metrics", "min_cone_margin"), t, best,
                      f"{root} min cone margin (rad)")
    return margins


def log_targets(rec: rr.RecordingStream, root: str, positions: np.ndarray,
                targets: np.ndarray) -> None:
    """The goal attitudes ``targets`` (n, 4) as faint body axes at each spacecraft (static)."""
    size = spacing(positions)
    for i, q in enumerate(np.asarray(targets, float)):
        axes = rotate(np.tile(q, (3, 1)), np.eye(3) * AXES_FRACTION * size)
        rec.log(entity(root, "targets", i), rr.Arrows3D(
            origins=np.tile(positions[i], (3, 1)), vectors=axes,
            colors=[with_alpha(c, GHOST_ALPHA) for c in ([230, 60, 60], [60, 200, 60],
                                                         [60, 90, 230])]), static=True)


def log_frames(rec: rr.RecordingStream, root: str, t: np.ndarray, q: np.ndarray,
               positions: np.ndarray | None = None) -> None:
    """Moving frames ``spacecraft/<i>``: quaternions ``q`` (K, n, 4) scalar-last at times
    ``t`` (K,) s, translated to ``positions`` (n, 3) metres (default: a row)."""
    K, n, _ = q.shape
    pos = spacecraft_positions(None, n) if positions is None else positions
    for i in range(n):
        rec.send_columns(entity(root, "spacecraft", i), indexes=[time_column(t)],
                         columns=rr.Transform3D.columns(
                             translation=np.tile(pos[i], (K, 1)), quaternion=q[:, i]))


def log_frames_at(rec: rr.RecordingStream, root: str, problem: object, q: np.ndarray) -> None:
    """The spacecraft attitudes ``q`` (n, 4) at the current time of ``rec`` (live)."""
    pos = spacecraft_positions(problem, q.shape[0])
    for i in range(q.shape[0]):
        rec.log(entity(root, "spacecraft", i), rr.Transform3D(
            translation=pos[i], quaternion=rr.Quaternion(xyzw=q[i])))


def log_rate_series(rec: rr.RecordingStream, root: str, t: np.ndarray, result: Result,
                    names: list[str], colors: np.ndarray) -> None:
    """Norms of the rates ``w`` (rad/s) and torques ``tau`` (N m) when the result has them
    (shape (K or K-1, n, 3), sample k at t[k])."""
    n = len(names)
    for array, series, unit in (("w", "rate_norm", "rad/s"), ("tau", "control_norm", "N m")):
        a = result.arrays.get(array)
        if a is None or np.ndim(a) != 3 or np.shape(a)[1] != n or len(a) > len(t):
            continue
        norms = np.linalg.norm(np.asarray(a, float), axis=-1)
        for i in range(n):
            log_scalar_series(rec, entity(root, "metrics", series, i), t[: len(a)],
                              norms[:, i], f"{root} |{array}| {names[i]} ({unit})", colors[i])


def log_scene(rec: rr.RecordingStream, root: str, problem: object) -> None:
    """The spacecraft bodies and goal attitudes before any result (live streaming)."""
    q0 = getattr(problem, "q0", None)
    if q0 is None:
        return
    n = len(q0)
    pos = log_spacecraft_styles(rec, root, problem, n)
    goals = getattr(problem, "goals", None)
    if goals is None and callable(getattr(problem, "targets", None)):
        goals = problem.targets()
    if goals is not None and np.shape(goals) == (n, 4):
        log_targets(rec, root, pos, goals)


def log_attitudes_result(rec: rr.RecordingStream, result: Result, root: str) -> None:
    """Spacecraft frames, bodies, target attitudes, attitude errors, rate/torque norms."""
    p = result.problem
    t = np.asarray(result.t, float)
    q = np.asarray(result.q, float)
    n = q.shape[1]
    names = agent_names(p, n)
    colors = palette(n)
    pos = log_spacecraft_styles(rec, root, p, n)
    log_frames(rec, root, t, q, pos)
    if result.targets is not None and np.shape(result.targets) == (n, 4):
        targets = np.asarray(result.targets, float)
        log_targets(rec, root, pos, targets)
        err = angle_between(q, targets[None])
        for i in range(n):
            log_scalar_series(rec, entity(root, "metrics", "attitude_error", i), t,
                              err[:, i], f"{root} attitude error {names[i]}", colors[i])
    log_rate_series(rec, root, t, result, names, colors)
    log_cones(rec, root, p, t, q, pos)


#: How ``attitudes`` results and scenes are recorded (:data:`trajopt.record.RECORDERS`).
RECORDER = register("attitudes", log_attitudes_result, log_scene)
