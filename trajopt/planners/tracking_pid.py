"""Method ``pid`` of the tracking family: plan, retime with toppra, fly with the PID.

1. Plan: the file's waypoints (straight segments start -> w1 -> w2 ...), or the positions
   planner through the public API ``trajopt.solve(positions_problem, method)`` with the
   first installed method of the file's list (``["relax", "consensus"]`` by default).
2. Retime the team's plan jointly under the per-axis limits (:func:`trajopt.tracking.retime.retime`,
   after thinning it to ``simplify`` metres), holding each drone's reference within its
   deviation budget (``deviation_share`` of its E) of the plan, and check the limits on
   the output samples.
3. Fly: sample the retimed reference every ``dt`` up to its end plus ``settle_time`` (the
   reference holds its end point) and simulate the PID on the double integrator with the
   file's noise, drop-outs and gusts (:func:`trajopt.tracking.tracker.simulate`), or, with
   ``sim = "mujoco"`` (option, or the file's ``[sim] engine``), fly quadrotor rigid bodies
   in MuJoCo with the same PID as the outer loop (:func:`trajopt.tracking.mujoco_sim.fly`).

The Result's ``x`` is the *flown* trajectory (K, n, d); ``arrays`` hold the reference on
the same times (``x_ref``, ``v_ref``, ``a_ref``), the flown velocity ``v``, measurements
``y``, drop-outs ``dropped``, commands ``u`` and ``saturated``, disturbances ``gust``, and the
plan (``x_plan`` (P, n, d) with ``t_plan`` (P,), the retimed time of each plan sample), and
``ref_deviation`` (n,), the certified bound on each drone's reference's distance from the plan,
metres. A MuJoCo flight adds ``body_x`` (K, n, 3) metres and ``body_q`` (K, n, 4)
scalar-last (the engine's bodies; ``x`` is ``body_x`` in the problem's d axes),
``rotor_thrust`` (K-1, n, 4) N, and in ``stats`` the engine's contacts and timings.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from trajopt.core import deadline
from trajopt.core.errors import SolverNotFound
from trajopt.core.progress import Progress
from trajopt.families.tracking import TrackingProblem
from trajopt.models.result import Outcome, Result
from trajopt.planners import Method, check_range, methods, register
from trajopt.planners import run as run_method
from trajopt.tracking.airframes import AIRFRAMES, airframe
from trajopt.tracking.retime import check_limits, retime
from trajopt.tracking.tracker import simulate, spectral_radius

#: Options of the method (the only keys a file's [method.pid] or ``--set`` may give):
#: ``seed`` (-1: the file's ``[sim] seed``), ``sim`` and ``airframe`` ("": the file's
#: ``[sim] engine`` / ``airframe``).
DEFAULTS: dict[str, Any] = {"seed": -1, "sim": "", "airframe": ""}
#: How many of a MuJoCo flight's contact onsets ``stats["sim_contact_events"]`` keeps.
CONTACT_EVENTS_KEPT = 20


def validate(p: TrackingProblem, options: dict[str, Any]) -> None:
    """Reject a seed the simulation cannot take (-1: the file's ``sim.seed``), and what the
    positions planner of a ``source = "planner"`` file cannot run with (its options in
    ``[plan.options.<method>]``, checked by that method's own ``validate``)."""
    from trajopt.core.errors import ProblemError
    from trajopt.planners import get, resolve_options

    check_range("pid", options, "seed", lo=-1, hi=2**63 - 1, example=-1)
    from trajopt.families.tracking import ENGINES

    if options.get("sim", "") not in ("", *ENGINES):
        raise ProblemError(f"sim = '{options['sim']}' is not an engine", file=p.source,
                           field="method.pid.sim", fix="use one of: " + ", ".join(ENGINES))
    if options.get("airframe", "") not in ("", *AIRFRAMES):
        raise ProblemError(f"airframe = '{options['airframe']}' is not an airframe",
                           file=p.source, field="method.pid.airframe",
                           fix="use one of: " + ", ".join(AIRFRAMES))
    if engine_of(p, options) == "mujoco":
        from trajopt.tracking.mujoco_sim import require

        require("method.pid.sim" if options.get("sim") else "sim.engine")
    if p.plan_source == "planner" and p.planner is not None:
        try:
            resolve_options(p.planner, get("positions", planner_method(p)), None)
        except ProblemError as e:
            field = e.field or ""
            if field.startswith("method."):
                field = "plan.options." + field.removeprefix("method.")
            raise ProblemError(e.message, file=p.source, field=field or "plan",
                               fix=e.fix) from None


def engine_of(p: TrackingProblem, options: dict[str, Any]) -> str:
    """The engine a run flies with: the option ``sim``, else the file's ``[sim] engine``."""
    return options.get("sim") or p.engine


def airframe_of(p: TrackingProblem, options: dict[str, Any]) -> str:
    """The airframe of a MuJoCo flight: the option ``airframe``, else the file's."""
    return options.get("airframe") or p.airframe


def waypoint_plan(p: TrackingProblem) -> np.ndarray:
    """The straight-segment plan of a waypoints file, shape (P, n, d), metres.

    Drones with fewer waypoints wait at their last point while the others continue; a
    drone's k-th waypoint is its k+1-th plan sample (every segment is retimed from rest to
    rest when the joint path turns, see :mod:`trajopt.tracking.retime`).
    """
    m = max((len(w) for w in p.waypoints), default=0)
    plan = np.empty((m + 1, p.n, p.dim))
    for i, (a, w) in enumerate(zip(p.agents, p.waypoints, strict=True)):
        pts = np.vstack([a.start[None], w]) if len(w) else a.start[None]
        plan[:, i] = np.vstack([pts, np.repeat(pts[-1:], m + 1 - len(pts), axis=0)])
    return plan


def planner_method(p: TrackingProblem) -> str:
    """The first of ``p.plan_methods`` that the positions family has installed."""
    installed = [m.name for m in methods("positions")]
    for m in p.plan_methods:
        if m in installed:
            return m
    raise SolverNotFound(f"none of the plan methods {list(p.plan_methods)} is installed; "
                         "positions methods: " + ", ".join(installed))


def loop_stability(p: TrackingProblem) -> float:
    """Largest spectral radius over axes of the sampled PID loop (< 1: stable)."""
    kp, ki, kd = (np.broadcast_to(np.asarray(g, float), (p.dim,))
                  for g in (p.pid.kp, p.pid.ki, p.pid.kd))
    return max(spectral_radius(kp[a], ki[a], kd[a], p.dt, p.drag, p.pid.derivative_filter)
               for a in range(p.dim))


def _failed(p: TrackingProblem, outcome: Outcome, message: str, wall: float,
            stats: dict[str, Any], parts: dict[str, Result]) -> Result:
    return Result(problem=p, method="pid", outcome=outcome, t=np.zeros(1),
                  x=p.starts[None], radii=p.radii, safety_radii=p.safety_radii,
                  solve_wall_s=wall, stats=stats, message=message, parts=parts)


def run(p: TrackingProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Plan, retime with toppra and fly the PID tracker (options: :data:`DEFAULTS`)."""
    t0 = time.perf_counter()
    stats: dict[str, Any] = {"plan_source": p.plan_source}
    targets = None
    plan_outcome = Outcome.CONVERGED
    parts: dict[str, Result] = {}
    if p.plan_source == "planner":
        method = planner_method(p)
        plan_res = run_method(p.planner, method)
        parts["plan"] = plan_res  # judged with the run (its summary's plan_status)
        stats.update(plan_method=method, plan_wall_s=plan_res.solve_wall_s)
        if plan_res.outcome in (Outcome.INFEASIBLE, Outcome.ERROR):
            return _failed(p, plan_res.outcome, f"planner '{method}' failed: "
                           f"{plan_res.message}", time.perf_counter() - t0, stats, parts)
        plan_outcome = plan_res.outcome
        x_plan = np.asarray(plan_res.x, float)
        targets = plan_res.targets
    else:
        stats.update(plan_method="waypoints", plan_status="given")
        x_plan = waypoint_plan(p)
    return fly(p, x_plan, targets=targets, seed=options["seed"], progress=progress,
               stats=stats, parts=parts, outcome=plan_outcome, t0=t0,
               engine=engine_of(p, options), airframe_name=airframe_of(p, options))


def fly(p: TrackingProblem, x_plan: np.ndarray, *, targets: np.ndarray | None = None,
        seed: int = -1, progress: Progress | None = None, stats: dict[str, Any] | None = None,
        parts: dict[str, Result] | None = None, outcome: Outcome = Outcome.CONVERGED,
        t0: float | None = None, engine: str | None = None,
        airframe_name: str | None = None) -> Result:
    """Retime the plan ``x_plan`` (K, n, d), metres, with toppra within the problem's
    deviation budgets and fly it with the PID tracker on the double integrator (the second
    half of :func:`run`, for a plan made elsewhere: a benchmark flies ORCA's or a method's
    plan under several noise seeds without planning again). ``seed`` >= 0 replaces the
    file's disturbance seed; ``targets`` (n, d) defaults to the reference's end;
    ``engine`` and ``airframe_name`` (None: the problem's) choose what flies it. Returns
    the flight as an unjudged :class:`Result` of method ``pid``."""
    t0 = time.perf_counter() if t0 is None else t0
    stats = {"plan_source": p.plan_source} if stats is None else stats
    progress = Progress(enabled=False) if progress is None else progress
    deadline.check()  # the plan may have used up the time limit: no retiming past it
    t1 = time.perf_counter()
    traj = retime(x_plan, p.v_max, p.a_max, corner_angle=p.corner_angle, margin=p.margin,
                  simplify=p.simplify, max_deviation=p.deviation_budgets)
    check = check_limits(traj, p.dt)
    stats.update(retime_duration=traj.duration, retime_pieces=traj.pieces,
                 retime_max_velocity_ratio=check.max_velocity_ratio,
                 retime_max_accel_ratio=check.max_accel_ratio,
                 retime_path_deviation=traj.path_deviation,
                 retime_wall_s=time.perf_counter() - t1)
    K = int(math.ceil((traj.duration + p.settle_time) / p.dt - 1e-9)) + 1
    t = np.arange(K) * p.dt
    x_ref, v_ref, a_ref = traj(t, 0), traj(t, 1), traj(t, 2)
    dist = p.disturbances
    if seed >= 0:
        from dataclasses import replace

        dist = replace(dist, seed=seed)
    progress.start(1, f"{p.name} pid")
    t2 = time.perf_counter()
    engine = engine or p.engine
    extra: dict[str, np.ndarray] = {}
    if engine == "mujoco":
        flight, extra = _fly_engine(p, x_ref, a_ref, dist, airframe_name or p.airframe,
                                    stats)
    else:
        flight = simulate(x_ref, p.dt, p.pid, disturbances=dist, v_ref=v_ref, a_ref=a_ref,
                          drag=p.drag)
    stats["engine"] = engine
    progress.update()
    rho = loop_stability(p)
    stats.update(steps=K - 1, seed=dist.seed, sim_wall_s=time.perf_counter() - t2,
                 loop_spectral_radius=rho)
    msg = ""
    if rho >= 1.0:
        msg = (f"the PID loop is unstable on this model (sampled spectral radius {rho:.6f} "
               ">= 1; Routh-Hurwitz for (A.4.3) needs (Kd + drag) Kp > Ki)")
    return Result(
        problem=p, method="pid", outcome=outcome, t=t, x=flight.x,
        targets=traj.end if targets is None else np.asarray(targets, float),
        radii=p.radii, safety_radii=p.safety_radii, solve_wall_s=time.perf_counter() - t0,
        stats=stats, message=msg, parts=parts or {},
        arrays={"x_ref": x_ref, "v_ref": v_ref, "a_ref": a_ref, "v": flight.v, "y": flight.y,
                "dropped": flight.dropped, "u": flight.u, "saturated": flight.saturated,
                "gust": flight.gust, "x_plan": x_plan, "t_plan": traj.sample_times,
                "ref_deviation": traj.vehicle_deviation, **extra},
    )


def _fly_engine(p: TrackingProblem, x_ref: np.ndarray, a_ref: np.ndarray, dist: Any,
                frame_name: str, stats: dict[str, Any]) -> tuple[Any, dict[str, np.ndarray]]:
    """Fly the reference in MuJoCo; the flight in the problem's d axes (as the double
    integrator's :class:`~trajopt.tracking.tracker.Flight`), the engine's own arrays, and
    its figures in ``stats``."""
    from trajopt.tracking.mujoco_sim import fly as fly_mujoco
    from trajopt.tracking.tracker import Flight

    frame = airframe(frame_name, file=p.source)
    ef = fly_mujoco(x_ref, p.dt, p.pid, frame, p.radii, obstacles=tuple(p.obstacles),
                    disturbances=dist, a_ref=a_ref if p.pid.feedforward else None)
    d = p.dim
    stats.update(airframe=frame.name, physics_dt=ef.physics_dt, sim_contacts=len(ef.contacts),
                 sim_contact_steps=ef.contact_steps,
                 sim_contact_events=[[t, a, b] for t, a, b in
                                     ef.contacts[:CONTACT_EVENTS_KEPT]],
                 sim_rotor_saturation_fraction=ef.rotor_saturation_fraction,
                 sim_real_time_factor=ef.real_time_factor, sim_engine_wall_s=ef.sim_wall_s)
    flight = Flight(t=ef.t, x=ef.x[..., :d], v=ef.v[..., :d], y=ef.y[..., :d],
                    dropped=ef.dropped, u=ef.u[..., :d], saturated=ef.saturated[..., :d],
                    gust=ef.gust[..., :d])
    return flight, {"body_x": ef.x, "body_q": ef.q, "rotor_thrust": ef.rotor_thrust}


#: The method (found by :data:`trajopt.planners.METHODS`).
METHOD = register(Method(
    "tracking", "pid", run, defaults=DEFAULTS, priority=50,
    description="plan, retime with toppra, fly a PID per axis on the double integrator "
    "(or quadrotors in MuJoCo)",
    validate=validate))
