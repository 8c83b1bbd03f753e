"""Recording vehicles that move in 2D/3D: the positions family, and the part of any family
whose result holds positions ``x`` (K, n, d) in metres (tracking flies them too).

Entities under the method's root ``/<method>``::

    vehicles/<i>            moving point, radius r* (metres), the vehicle's colour and name
    vehicles/<i>/safety     wireframe sphere of the safety radius r* + E, moving with it
    vehicles/<i>/trail      the path flown so far (a growing line strip)
    vehicles/<i>/path       the whole planned path, static and faint
    vehicles/<i>/goal       the target x_d (or the consensus value), static
    obstacles/<j>           spheres/circles, polygons (outline at z = 0), boxes; static
    metrics/min_clearance   closest approach minus radii over each interval, metres
    metrics/min_pair_clearance, metrics/min_obstacle_clearance   its two parts
    metrics/control_norm/<i>  |u_i(k)|: the planner's ``u`` (m/s; a tracked flight's ``u`` is
                              the PID's acceleration command, m/s^2), or the applied step / dt

A result that carries a reference (``arrays["x_ref"]``, a tracked flight) also gets the
entities of :mod:`.tracking`.

2D problems are drawn in the plane z = 0 of the 3D view.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr

from trajopt import families
from trajopt.models.geometry import obstacle_clearances, pair_clearance_minima
from trajopt.models.problem import BoxObstacle, ConvexObstacle, PolygonObstacle, SphereObstacle
from trajopt.models.result import Result
from trajopt.record.recorders import register
from trajopt.record.scene import (
    GHOST_ALPHA,
    GOAL_ALPHA,
    LINE_FRACTION,
    OBSTACLE_COLOR,
    POINT_UI_RADIUS,
    entity,
    frame_indices,
    log_points_over_time,
    log_scalar_series,
    pad3,
    palette,
    scene_scale,
    time_column,
    trail_indices,
    trail_vertices,
    with_alpha,
)

EUCLIDEAN_OBSTACLES = (SphereObstacle, PolygonObstacle, BoxObstacle, ConvexObstacle)
#: Size of a goal cross, in line widths.
GOAL_SIZE_WIDTHS = 20


def agent_names(problem: object, n: int) -> list[str]:
    """The agents' names from ``problem.agents`` (or ``.spacecraft``, ``.names``), else
    ``"0".."n-1"``."""
    for team in ("agents", "spacecraft"):
        agents = getattr(problem, team, None)
        if agents is not None and len(agents) == n:
            return [str(getattr(a, "name", i)) for i, a in enumerate(agents)]
    names = getattr(problem, "names", None)
    if names is not None and len(names) == n:
        return [str(s) for s in names]
    return [str(i) for i in range(n)]


def marker_radii(radii: np.ndarray | None, n: int) -> np.ndarray:
    """Rendering radii: the physical radii (metres), or a fixed on-screen size for points."""
    if radii is None:
        return np.full(n, POINT_UI_RADIUS)
    r = np.asarray(radii, float)
    return np.where(r > 0, r, POINT_UI_RADIUS)


def log_vehicle_styles(rec: rr.RecordingStream, root: str, names: Sequence[str],
                       radii: np.ndarray | None, safety_radii: np.ndarray | None,
                       colors: np.ndarray) -> None:
    """Static look of every vehicle: radius, colour, label, and the safety sphere's size."""
    n = len(names)
    mr = marker_radii(radii, n)
    for i in range(n):
        rec.log(entity(root, "vehicles", i), rr.Points3D.from_fields(
            radii=[mr[i]], colors=[colors[i]], labels=[names[i]], show_labels=n <= 20),
            static=True)
        if has_safety(radii, safety_radii, i):
            s = float(safety_radii[i])
            rec.log(entity(root, "vehicles", i, "safety"), rr.Ellipsoids3D.from_fields(
                half_sizes=[[s, s, s]], colors=[with_alpha(colors[i], GHOST_ALPHA)],
                fill_mode=rr.components.FillMode.MajorWireframe), static=True)


def has_safety(radii: np.ndarray | None, safety_radii: np.ndarray | None, i: int) -> bool:
    """Whether vehicle ``i`` has a safety sphere larger than its body."""
    return safety_radii is not None and safety_radii[i] > 0 and (
        radii is None or safety_radii[i] > radii[i])


def log_vehicles(rec: rr.RecordingStream, root: str, t: np.ndarray, x3: np.ndarray,
                 radii: np.ndarray | None, safety_radii: np.ndarray | None) -> None:
    """Every vehicle's position over time: ``x3`` (K, n, 3) metres at ``t`` (K,) seconds;
    the safety sphere follows its vehicle."""
    for i in range(x3.shape[1]):
        log_points_over_time(rec, entity(root, "vehicles", i), t, x3[:, i])
        if has_safety(radii, safety_radii, i):
            rec.send_columns(entity(root, "vehicles", i, "safety"), indexes=[time_column(t)],
                             columns=rr.Ellipsoids3D.columns(centers=x3[:, i]))


def log_vehicles_at(rec: rr.RecordingStream, root: str, x3: np.ndarray,
                    radii: np.ndarray | None, safety_radii: np.ndarray | None) -> None:
    """The vehicles at the current time of ``rec``: ``x3`` (n, 3) metres (live streaming)."""
    for i in range(x3.shape[0]):
        rec.log(entity(root, "vehicles", i), rr.Points3D.from_fields(positions=[x3[i]]))
        if has_safety(radii, safety_radii, i):
            rec.log(entity(root, "vehicles", i, "safety"),
                    rr.Ellipsoids3D.from_fields(centers=[x3[i]]))


def log_trails(rec: rr.RecordingStream, root: str, t: np.ndarray, x3: np.ndarray,
               name: str = "trail") -> None:
    """Growing trails: at (at most :data:`~trajopt.record.scene.TRAIL_FRAMES`) instants
    ``t[k]`` each vehicle's strip ``x3[0..k, i]``, subsampled to the vertex budget (their
    colour and width are static, from :func:`log_positions_scene`)."""
    K, n, _ = x3.shape
    ks = frame_indices(K)
    v = trail_vertices(n, len(ks))
    idx = [trail_indices(int(k), v) for k in ks]  # shared by every vehicle
    for i in range(n):
        path = entity(root, "vehicles", i, name)
        strips = [x3[ix, i] for ix in idx]
        rec.send_columns(path, indexes=[time_column(t[ks])],
                         columns=rr.LineStrips3D.columns(strips=strips))


def log_paths(rec: rr.RecordingStream, root: str, x3: np.ndarray, colors: np.ndarray,
              width: float, name: str = "path", alpha: int = GHOST_ALPHA) -> None:
    """Each vehicle's whole path ``x3[:, i]`` (K, 3) as one static, faint line strip."""
    for i in range(x3.shape[1]):
        rec.log(entity(root, "vehicles", i, name), rr.LineStrips3D(
            [x3[:, i]], radii=[width / 2], colors=[with_alpha(colors[i], alpha)]), static=True)


def log_goals(rec: rr.RecordingStream, root: str, goals3: np.ndarray, colors: np.ndarray,
              size: float) -> None:
    """Targets ``goals3`` (n, 3) metres as static crosses in the vehicles' colours."""
    axes = np.eye(3) * size / 2
    for i, g in enumerate(goals3):
        rec.log(entity(root, "vehicles", i, "goal"), rr.Arrows3D(
            origins=g[None] - axes, vectors=2 * axes,
            colors=[with_alpha(colors[i], GOAL_ALPHA)] * 3, radii=[size / 12]), static=True)


def polygon_outline(vertices: np.ndarray) -> np.ndarray:
    """A polygon's vertices (m, 2) as a closed 3D loop (m+1, 3) at z = 0."""
    v = pad3(vertices)
    return np.vstack([v, v[:1]])


def log_obstacles(rec: rr.RecordingStream, root: str, obstacles: Sequence[object],
                  width: float) -> None:
    """Static obstacles of a problem under ``obstacles/<j>``, labelled with their names.

    Spheres/circles become solid spheres; polygons closed outlines at z = 0; boxes
    (2D rectangles or 3D cuboids) boxes. An obstacle of another kind that has ``center``
    and ``bounding_radius`` is drawn as its bounding sphere (wireframe).
    """
    color = list(OBSTACLE_COLOR)
    for j, ob in enumerate(obstacles):
        path = entity(root, "obstacles", j)
        label = [str(getattr(ob, "name", j))]
        if isinstance(ob, SphereObstacle):
            c = pad3(ob.center)
            rec.log(path, rr.Ellipsoids3D(centers=[c], half_sizes=[[ob.radius] * 3],
                                          colors=[color], labels=label,
                                          fill_mode=rr.components.FillMode.Solid), static=True)
        elif isinstance(ob, PolygonObstacle):
            rec.log(path, rr.LineStrips3D([polygon_outline(ob.vertices)], radii=[width],
                                          colors=[color], labels=label), static=True)
        elif isinstance(ob, BoxObstacle):
            lo, hi = pad3(ob.lo), pad3(ob.hi)
            rec.log(path, rr.Boxes3D(mins=[lo], sizes=[hi - lo], colors=[color], labels=label,
                                     radii=[width], fill_mode=rr.components.FillMode.Solid),
                    static=True)
        elif isinstance(ob, ConvexObstacle):  # its hull edges
            strips = [[pad3(ob.vertices[i]), pad3(ob.vertices[j])] for i, j in ob.edges]
            rec.log(path, rr.LineStrips3D(strips, radii=[width], colors=[color],
                                          labels=label * len(strips)), static=True)
        elif hasattr(ob, "center") and hasattr(ob, "bounding_radius"):
            r = float(ob.bounding_radius)
            rec.log(path, rr.Ellipsoids3D(
                centers=[pad3(np.asarray(ob.center))], half_sizes=[[r, r, r]], colors=[color],
                labels=label, fill_mode=rr.components.FillMode.MajorWireframe), static=True)


def clearance_series(x: np.ndarray, radii: np.ndarray, obstacles: Sequence[object]
                     ) -> dict[str, np.ndarray]:
    """Clearances over time, each of shape (K,) metres (NaN where there is nothing to measure).

    Entry 0 is measured at the first sample; entry k >= 1 is the minimum over the straight
    segment from sample k-1 to k (the continuous check of :mod:`trajopt.models.geometry`,
    the judge's: the pairs a k-d tree on the swept segments finds, each interval's exact
    minimum), so the minimum of ``min_clearance`` is the summary's ``min_clearance``.

    Returns
    -------
    dict with ``min_pair_clearance`` (vehicle pairs, radii subtracted),
    ``min_obstacle_clearance`` (vehicle-obstacle, the vehicle's radius subtracted; only the
    obstacle kinds of :mod:`trajopt.models.problem`) and ``min_clearance`` (the smaller).
    """
    K, n, _ = x.shape
    out = {"min_pair_clearance": np.full(K, np.nan), "min_obstacle_clearance": np.full(K, np.nan)}
    obs = tuple(o for o in obstacles if isinstance(o, EUCLIDEAN_OBSTACLES))
    if n > 1:
        out["min_pair_clearance"][0] = pair_clearance_minima(x[:1], radii)[0]
        if K > 1:
            out["min_pair_clearance"][1:] = pair_clearance_minima(x, radii)
    if obs:
        out["min_obstacle_clearance"][0] = obstacle_clearances(x[:1], radii, obs)[0].min()
        if K > 1:
            out["min_obstacle_clearance"][1:] = obstacle_clearances(x, radii, obs).min(axis=(1, 2))
    out["min_clearance"] = np.fmin(out["min_pair_clearance"], out["min_obstacle_clearance"])
    return out


def log_clearance(rec: rr.RecordingStream, root: str, t: np.ndarray, x: np.ndarray,
                  radii: np.ndarray | None, obstacles: Sequence[object]) -> None:
    """The series of :func:`clearance_series` under ``metrics/`` (metres)."""
    r = np.zeros(x.shape[1]) if radii is None else np.asarray(radii, float)
    for name, v in clearance_series(x, r, obstacles).items():
        log_scalar_series(rec, entity(root, "metrics", name), t, v, f"{root} {name} (m)")


def control_norms(t: np.ndarray, x: np.ndarray, u: np.ndarray | None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per-vehicle control magnitude over time: (times (M,) s, norms (M, n)).

    ``u`` is the result's saved control (``arrays["u"]``, shape (K-1, n, d) applied at
    t[0..K-2], or (K, n, d)), in its own unit (a planner's velocity, m/s; the tracker's
    acceleration command, m/s^2); without it, the applied control of the discrete model
    x(k+1) = x(k) + dt u(k), i.e. (x[k+1] - x[k]) / (t[k+1] - t[k]) at t[k], m/s.
    """
    if u is not None:
        u = np.asarray(u, float)
        if u.ndim == 3 and u.shape[1] == x.shape[1] and u.shape[0] in (len(t), len(t) - 1):
            return t[: u.shape[0]], np.linalg.norm(u, axis=-1)
    if len(t) < 2:
        return t[:0], np.zeros((0, x.shape[1]))
    dt = np.maximum(np.diff(t), 1e-300)[:, None]
    return t[:-1], np.linalg.norm(np.diff(x, axis=0), axis=-1) / dt


def log_controls(rec: rr.RecordingStream, root: str, t: np.ndarray, x: np.ndarray,
                 u: np.ndarray | None, names: Sequence[str], colors: np.ndarray,
                 unit: str = "m/s") -> None:
    """``metrics/control_norm/<i>``: :func:`control_norms` per vehicle, labelled with
    ``unit`` (that of ``u``; the finite-difference fallback is always m/s)."""
    tt, norms = control_norms(t, x, u)
    unit = unit if u is not None else "m/s"
    for i in range(norms.shape[1]):
        log_scalar_series(rec, entity(root, "metrics", "control_norm", i), tt, norms[:, i],
                          f"{root} |u| {names[i]} ({unit})", colors[i])


def line_width(points3: np.ndarray, obstacles: Sequence[object] = ()) -> float:
    """Width of trails and outlines for a scene holding ``points3`` (..., 3) and
    ``obstacles``: :data:`~trajopt.record.scene.LINE_FRACTION` of its size, metres."""
    extent = [np.asarray(points3, float).reshape(-1, 3)] + [
        pad3(np.atleast_2d(np.asarray(o.center, float))) for o in obstacles
        if hasattr(o, "center")]
    return LINE_FRACTION * scene_scale(np.vstack(extent))


def log_positions_scene(rec: rr.RecordingStream, root: str, problem: object, *, n: int,
                        radii: np.ndarray | None, safety_radii: np.ndarray | None,
                        targets: np.ndarray | None, width: float) -> None:
    """The static part of a scene of ``n`` vehicles: their looks (radius, colour, name,
    safety sphere, trail style), their goals ``targets`` (n, d) and the problem's obstacles."""
    names = agent_names(problem, n)
    colors = palette(n)
    log_vehicle_styles(rec, root, names, radii, safety_radii, colors)
    for i in range(n):
        rec.log(entity(root, "vehicles", i, "trail"),
                rr.LineStrips3D.from_fields(radii=[width], colors=[colors[i]]), static=True)
    if targets is not None and np.ndim(targets) == 2 and np.shape(targets)[0] == n:
        log_goals(rec, root, pad3(targets), colors, size=GOAL_SIZE_WIDTHS * width)
    log_obstacles(rec, root, tuple(getattr(problem, "obstacles", ()) or ()), width)


def log_scene(rec: rr.RecordingStream, root: str, problem: object) -> None:
    """The static scene of a problem before any result exists (live streaming): starts,
    goals, radii and obstacles as the problem gives them."""
    family = families.find(getattr(problem, "family", ""))
    if family is None:
        return
    x0, kind, radii, safety = family.initial_state(problem)
    if kind != "x":
        return
    goals = getattr(problem, "goals", None)
    pts = [pad3(x0)] + ([pad3(goals)] if goals is not None else [])
    width = line_width(np.vstack(pts), tuple(getattr(problem, "obstacles", ()) or ()))
    log_positions_scene(rec, root, problem, n=x0.shape[0], radii=radii, safety_radii=safety,
                        targets=goals, width=width)


def log_positions_result(rec: rr.RecordingStream, result: Result, root: str,
                         control_unit: str = "m/s") -> None:
    """Everything about a result with positions ``x``: vehicles, trails, goals, obstacles,
    clearance and control series (``arrays["u"]`` in ``control_unit``)."""
    x = np.asarray(result.x, float)
    t = np.asarray(result.t, float)
    n = x.shape[1]
    x3 = pad3(x)
    p = result.problem
    obstacles = tuple(getattr(p, "obstacles", ()) or ())
    width = line_width(x3, obstacles)
    radii = None if result.radii is None else np.asarray(result.radii, float)
    safety = None if result.safety_radii is None else np.asarray(result.safety_radii, float)
    log_positions_scene(rec, root, p, n=n, radii=radii, safety_radii=safety,
                        targets=result.targets, width=width)
    log_vehicles(rec, root, t, x3, radii, safety)
    log_trails(rec, root, t, x3)
    colors = palette(n)
    log_paths(rec, root, x3, colors, width)
    log_clearance(rec, root, t, x, radii, obstacles)
    log_controls(rec, root, t, x, result.arrays.get("u"), agent_names(p, n), colors,
                 control_unit)


#: How ``positions`` results and scenes are recorded (:data:`trajopt.record.RECORDERS`).
RECORDER = register("positions", log_positions_result, log_scene)
