"""Recording motion on a sphere (thesis chapter 5): unit position vectors ``x`` (K, n, 3).

The scene is drawn on the unit sphere (dimensionless; multiply by the problem's radius,
or r_e + altitude for aircraft, for metres). Entities under ``/<method>``::

    sphere                    the unit sphere, a faint wireframe (static)
    sphere/equator            the equator, and sphere/meridian the prime meridian (static)
    vehicles/<i>              the vehicle on the sphere, moving; its name and colour
    vehicles/<i>/trail, /path, /goal   as for positions (on the sphere)
    obstacles/<j>/fan         keep-out cone as a line fan from the centre (static)
    obstacles/<j>/boundary    the cone's circle on the sphere (static)
    metrics/min_clearance     smallest angular margin (pairs and cones) per interval, rad
    metrics/min_pair_margin, metrics/min_obstacle_margin   its parts, rad
    metrics/control_norm/<i>  angular speed, rad/s
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr

from trajopt.models.result import Result
from trajopt.record.positions import (
    agent_names,
    log_goals,
    log_paths,
    log_trails,
    log_vehicle_styles,
    log_vehicles,
)
from trajopt.record.recorders import register
from trajopt.record.scene import (
    GHOST_ALPHA,
    OBSTACLE_COLOR,
    entity,
    log_scalar_series,
    palette,
    with_alpha,
)

#: Line width on the unit sphere.
SPHERE_LINE = 0.004
#: Vertices of a cone's boundary circle, and lines of its fan.
CIRCLE_VERTICES, FAN_LINES = 72, 16
#: Colour of the sphere's wireframe, RGBA.
SPHERE_COLOR = (120, 140, 170, 60)


def orthonormal_frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,) completing the unit ``axis`` to a right-handed frame."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.eye(3)[int(np.argmin(np.abs(a)))]
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def cone_circle(axis: np.ndarray, half_angle: float, m: int = CIRCLE_VERTICES) -> np.ndarray:
    """The circle where the cone of ``half_angle`` (rad) about ``axis`` meets the unit
    sphere: ``m`` + 1 points (closed), shape (m+1, 3); every point p has p . axis = cos."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    u, v = orthonormal_frame(a)
    s = np.linspace(0.0, 2 * np.pi, m + 1)
    return (np.cos(half_angle) * a[None] + np.sin(half_angle)
            * (np.cos(s)[:, None] * u[None] + np.sin(s)[:, None] * v[None]))


def log_sphere(rec: rr.RecordingStream, root: str) -> None:
    """The unit sphere as a wireframe with its equator and prime meridian (static)."""
    rec.log(entity(root, "sphere"), rr.Ellipsoids3D(
        half_sizes=[[1.0, 1.0, 1.0]], colors=[SPHERE_COLOR], line_radii=[SPHERE_LINE / 2],
        fill_mode=rr.components.FillMode.MajorWireframe), static=True)
    rec.log(entity(root, "sphere", "equator"), rr.LineStrips3D(
        [cone_circle([0, 0, 1], np.pi / 2)], radii=[SPHERE_LINE / 2],
        colors=[with_alpha(SPHERE_COLOR, 140)]), static=True)
    rec.log(entity(root, "sphere", "meridian"), rr.LineStrips3D(
        [cone_circle([0, 1, 0], np.pi / 2)], radii=[SPHERE_LINE / 2],
        colors=[with_alpha(SPHERE_COLOR, 140)]), static=True)


def log_cones(rec: rr.RecordingStream, root: str, obstacles: Sequence[object]) -> None:
    """Keep-out cones (``axis``, ``half_angle``) as line fans from the centre to their
    boundary circle on the sphere, labelled with their names (static)."""
    for j, ob in enumerate(obstacles):
        if not (hasattr(ob, "axis") and hasattr(ob, "half_angle")):
            continue
        circle = cone_circle(ob.axis, float(ob.half_angle))
        fan = circle[np.linspace(0, CIRCLE_VERTICES, FAN_LINES, endpoint=False).astype(int)]
        label = str(getattr(ob, "name", j))
        rec.log(entity(root, "obstacles", j, "fan"), rr.LineStrips3D(
            [np.stack([np.zeros(3), p]) for p in fan], radii=[SPHERE_LINE / 2],
            colors=[with_alpha(OBSTACLE_COLOR, 150)]), static=True)
        rec.log(entity(root, "obstacles", j, "boundary"), rr.LineStrips3D(
            [circle], radii=[SPHERE_LINE], colors=[OBSTACLE_COLOR], labels=[label]),
            static=True)


def margin_series(x: np.ndarray, problem: object) -> dict[str, np.ndarray]:
    """Angular margins over time (K,) radians, by the sphere family's own metrics
    (continuous great-circle arcs): entry 0 at the first sample, entry k the interval
    k-1 -> k; so ``min(min_clearance)`` is the summary's ``min_clearance``."""
    from trajopt.metrics import sphere as ms

    K, n, _ = x.shape
    out = {"min_pair_margin": np.full(K, np.nan), "min_obstacle_margin": np.full(K, np.nan)}
    sep = np.asarray(getattr(problem, "separation", np.zeros((n, n))), float)
    iu = np.triu_indices(n, 1)
    constrained = sep[iu] > 0
    if n > 1 and constrained.any():
        out["min_pair_margin"][0] = ms.pair_bounds(x[:1], sep).min_margin[0]
        if K > 1:
            out["min_pair_margin"][1:] = ms.pair_bounds(x, sep).min_margin
    obstacles = tuple(getattr(problem, "obstacles", ()) or ())
    if obstacles:
        out["min_obstacle_margin"][0] = ms.obstacle_margins(x[:1], obstacles).min()
        if K > 1:
            out["min_obstacle_margin"][1:] = ms.obstacle_margins(x, obstacles).min(axis=(1, 2))
    out["min_clearance"] = np.fmin(out["min_pair_margin"], out["min_obstacle_margin"])
    return out


def angular_speeds(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle moved per second between samples: (times t[:-1] (K-1,), speeds (K-1, n) rad/s)."""
    if len(t) < 2:
        return t[:0], np.zeros((0, x.shape[1]))
    cos = np.clip(np.sum(x[1:] * x[:-1], axis=-1), -1.0, 1.0)
    return t[:-1], np.arccos(cos) / np.maximum(np.diff(t), 1e-300)[:, None]


def log_scene(rec: rr.RecordingStream, root: str, problem: object) -> None:
    """The sphere, the cones, the vehicles' looks and goals, before any result."""
    starts = np.asarray(problem.starts, float)
    n = starts.shape[0]
    colors = palette(n)
    log_sphere(rec, root)
    log_cones(rec, root, tuple(getattr(problem, "obstacles", ()) or ()))
    log_vehicle_styles(rec, root, agent_names(problem, n), None, None, colors)
    for i in range(n):
        rec.log(entity(root, "vehicles", i, "trail"),
                rr.LineStrips3D.from_fields(radii=[SPHERE_LINE], colors=[colors[i]]),
                static=True)
    goals = getattr(problem, "target", None)
    if goals is None:
        goals = getattr(problem, "goals", None)
    if goals is not None:
        log_goals(rec, root, np.asarray(goals, float), colors, size=0.03)


def log_sphere_result(rec: rr.RecordingStream, result: Result, root: str) -> None:
    """Vehicles on the unit sphere with trails, cones, the sphere, angular margins and
    angular speeds."""
    p = result.problem
    t = np.asarray(result.t, float)
    x = np.asarray(result.x, float)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    n = x.shape[1]
    colors = palette(n)
    names = agent_names(p, n)
    log_scene(rec, root, p)
    if result.targets is not None and np.shape(result.targets) == (n, 3):
        log_goals(rec, root, np.asarray(result.targets, float), colors, size=0.03)
    log_vehicles(rec, root, t, x, None, None)
    log_trails(rec, root, t, x)
    log_paths(rec, root, x, colors, SPHERE_LINE, alpha=GHOST_ALPHA)
    if hasattr(p, "separation") or getattr(p, "obstacles", None):
        for name, v in margin_series(x, p).items():
            log_scalar_series(rec, entity(root, "metrics", name), t, v,
                              f"{root} {name} (rad)")
    tt, speeds = angular_speeds(t, x)
    for i in range(n):
        log_scalar_series(rec, entity(root, "metrics", "control_norm", i), tt, speeds[:, i],
                          f"{root} angular speed {names[i]} (rad/s)", colors[i])


#: How ``sphere`` results and scenes are recorded (:data:`trajopt.record.RECORDERS`).
RECORDER = register("sphere", log_sphere_result, log_scene)
