"""Recording attitude manoeuvres (thesis chapter 4): quaternions ``q`` (K, n, 4),
scalar-last, rotating body-frame vectors into the inertial frame (trajopt's convention,
the same as Rerun's ``Transform3D(quaternion=[x, y, z, w])`` of a child frame).

Entities under ``/<method>``::

    spacecraft/<i>                 a moving frame: Transform3D (translation, quaternion)
    spacecraft/<i>/body            the body, a box in its own frame, labelled (static)
    spacecraft/<i>/axes            the body axes (static, in the body frame)
    spacecraft/<i>/target          the goal attitude's axes, faint (static, world frame)
    metrics/attitude_error/<i>     angle from the current to the target attitude, rad
    metrics/rate_norm/<i>          |w_i|, rad/s (when the result has ``w``)
    metrics/control_norm/<i>       |tau_i|, N m (when the result has ``tau``)
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from ..quaternion import angle_between, rotate
from ..result import Result
from .positions import agent_names
from .scene import (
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


def spacecraft_positions(problem: object, n: int) -> np.ndarray:
    """Where each spacecraft is drawn, shape (n, 3) metres: the problem's ``positions``
    (or its agents' ``position``), else a row along x, :data:`ROW_SPACING` apart."""
    pos = getattr(problem, "positions", None)
    if pos is not None and np.shape(pos) == (n, 3):
        return np.asarray(pos, float)
    agents = getattr(problem, "agents", None) or ()
    if len(agents) == n and all(getattr(a, "position", None) is not None for a in agents):
        return np.array([a.position for a in agents], float)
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
    return pos


def log_targets(rec: rr.RecordingStream, root: str, positions: np.ndarray,
                targets: np.ndarray) -> None:
    """The goal attitudes ``targets`` (n, 4) as faint body axes at each spacecraft (static)."""
    size = spacing(positions)
    for i, q in enumerate(np.asarray(targets, float)):
        axes = rotate(np.tile(q, (3, 1)), np.eye(3) * AXES_FRACTION * size)
        rec.log(entity(root, "spacecraft", i, "target"), rr.Arrows3D(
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
                              norms[:, i], f"|{array}| {names[i]} ({unit})", colors[i])


def log_scene(rec: rr.RecordingStream, root: str, problem: object) -> None:
    """The spacecraft bodies and goal attitudes before any result (live streaming)."""
    q0 = getattr(problem, "q0", None)
    if q0 is None:
        return
    n = len(q0)
    pos = log_spacecraft_styles(rec, root, problem, n)
    goals = getattr(problem, "q_goal", None)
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
                              err[:, i], f"attitude error {names[i]}", colors[i])
    log_rate_series(rec, root, t, result, names, colors)
