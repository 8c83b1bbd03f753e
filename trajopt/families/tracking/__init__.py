"""The ``tracking`` family: drones that fly a planned path with a PID (thesis appendix A).

Flow: plan (explicit waypoints, or the positions family's planner) -> retime with toppra
(:mod:`trajopt.tracking.retime`) -> fly with the PID on the double integrator
(:mod:`trajopt.tracking.tracker`) -> judge the *flown* trajectories
(:mod:`trajopt.metrics.tracking`).

File layout (see docs/problem-format.md, "tracking")::

    family = "tracking"
    [team] / [[agents]] / [[obstacles]]   # as in a positions file
    [plan]        # source = "waypoints" | "planner"; waypoints = { name = [[x, y], ...] };
                  # method = ["relax", "consensus"] (first installed positions method)
    [graph] / [consensus]                 # the positions planner's, when source = "planner"
    [retime]      # v_max, a_max (scalars or per axis), corner_angle, margin, simplify,
                  # deviation_share (of E, default 1/4)
    [pid]         # gains = "a42" | "thesis_flight"; kp, ki, kd (scalars or per axis),
                  # command_limit, anti_windup,
                  # derivative_filter, feedforward
    [sim]         # dt, settle_time, drag, goal_tolerance, seed; engine = "double_integrator"
                  # | "mujoco" (optional extra [sim]), airframe = "ardrone2" | "crazyflie21"
    [noise]       # std, dropout
    [gusts]       # std, tau, proximity_accel, proximity_range
    [arena]       # lo, hi: the space the drones must stay in (optional)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trajopt.core.errors import ProblemError
from trajopt.core.limits import MIN_POSITIVE
from trajopt.families import Family, InitialState, MemoryEstimate, register
from trajopt.families import positions as pos
from trajopt.io.reader import Reader
from trajopt.models.geometry import point_obstacle_distance
from trajopt.models.problem import (
    Agent,
    Obstacle,
    Problem,
    RadiiMixin,
    frozen_array,
    frozen_mapping,
)
from trajopt.tracking.airframes import AIRFRAMES, DEFAULT_AIRFRAME
from trajopt.tracking.retime import (
    DEFAULT_A_MAX,
    DEFAULT_CORNER_ANGLE,
    DEFAULT_MARGIN,
    DEFAULT_V_MAX,
)
from trajopt.tracking.tracker import DEFAULT_GAINS, GAIN_SETS, PID, Disturbances

#: Default sample period, seconds: the AR.Drone's 30 Hz command/navdata channels (A.5.2.1).
DEFAULT_DT = 1.0 / 30.0
#: Default time the reference holds its end point after the retimed path, seconds.
DEFAULT_SETTLE = 10.0
#: Default arrival tolerance of the flown end point, metres.
DEFAULT_GOAL_TOL = 0.05
#: Default Ramer-Douglas-Peucker tolerance of the plan before retiming, metres.
DEFAULT_SIMPLIFY = 0.01
#: Float arrays of (samples, n, dim) a flight holds: the reference's position, velocity
#: and acceleration, the flown position and velocity, the measurements, and the judge's copy
FLIGHT_ARRAYS = 7
#: Positions methods tried in order when a planner block names none.
DEFAULT_PLAN_METHODS = ("relax", "consensus")
#: What flies the reference: the per-axis double integrator of A.2 (the default), or
#: quadrotor rigid bodies in the MuJoCo physics engine (:mod:`trajopt.tracking.mujoco_sim`).
ENGINES = ("double_integrator", "mujoco")
DEFAULT_ENGINE = "double_integrator"
#: Default deviation budget of the retimed reference, as a share of each drone's safety
#: width E: the reference strays at most E/4 from the plan, which leaves 3E/4 of the
#: margin the plan keeps for tracking error (docs/tracking.md, "the deviation budget").
DEFAULT_DEVIATION_SHARE = 0.25
#: Deviation budget of a drone whose plan promises no margin beyond r* (E = 0, or E the
#: thesis's detection width), metres: a best-effort bound (the retimer's former fixed
#: thinning tolerance) so that its reference is not split into rest-to-rest pieces at
#: every sample; its deviation is reported in ``retime_path_deviation`` and, as nothing
#: was promised, counted against no margin.
BEST_EFFORT_DEVIATION = 0.01


@dataclass(frozen=True, kw_only=True, eq=False)
class TrackingProblem(RadiiMixin, Problem):
    """Drones flying a planned path with a PID tracker (appendix A).

    Attributes
    ----------
    dim
        2 or 3.
    agents
        The drones (start, radius r*, safety E; goals only for a planner block).
    obstacles
        Static obstacles (a drone to avoid that does not move is one).
    plan_source
        ``"waypoints"`` or ``"planner"``.
    waypoints
        Per agent, the points to visit after the start, shape (m_i, dim) metres (m_i may
        be 0: the drone hovers at its start). Empty for a planner block.
    planner
        The positions problem the planner solves (``plan_source == "planner"``).
    plan_methods
        Positions methods to try, in order; the first installed one is used.
    v_max, a_max
        Per-axis retiming limits, shape (dim,), m/s and m/s^2.
    corner_angle, margin, simplify
        Retiming options (radians; fraction; metres), see :func:`trajopt.tracking.retime.retime`.
    deviation_share
        How far the retimed reference may stray from the plan, as a share of each drone's
        safety width E (0 < share < 1; :attr:`deviation_budgets`).
    pid
        Gains, command limit and controller options (:class:`trajopt.tracking.tracker.PID`).
    disturbances
        Noise, drop-outs, gusts and seed (:class:`trajopt.tracking.tracker.Disturbances`).
    dt, settle_time
        Sample period and hold time after the reference ends, seconds.
    drag
        Linear drag of the point mass, 1/s (0: the pure double integrator A.2.1).
    goal_tolerance
        Distance of the flown end point from its target for arrival, metres.
    arena_lo, arena_hi
        Corners of the space the drone centres must stay in (dim,), or None.
    engine
        What flies the reference (:data:`ENGINES`).
    airframe
        The quadrotor of a ``"mujoco"`` flight (:data:`trajopt.tracking.airframes.AIRFRAMES`).
    """

    dim: int
    agents: tuple[Agent, ...]
    obstacles: tuple[Obstacle, ...] = ()
    plan_source: str = "waypoints"
    waypoints: tuple[np.ndarray, ...] = ()
    planner: pos.PositionsProblem | None = None
    plan_methods: tuple[str, ...] = DEFAULT_PLAN_METHODS
    v_max: np.ndarray = field(default_factory=lambda: frozen_array([DEFAULT_V_MAX] * 2))
    a_max: np.ndarray = field(default_factory=lambda: frozen_array([DEFAULT_A_MAX] * 2))
    corner_angle: float = DEFAULT_CORNER_ANGLE
    margin: float = DEFAULT_MARGIN
    simplify: float = DEFAULT_SIMPLIFY
    deviation_share: float = DEFAULT_DEVIATION_SHARE
    pid: PID = field(default_factory=PID)
    disturbances: Disturbances = field(default_factory=Disturbances)
    dt: float = DEFAULT_DT
    settle_time: float = DEFAULT_SETTLE
    drag: float = 0.0
    goal_tolerance: float = DEFAULT_GOAL_TOL
    arena_lo: np.ndarray | None = None
    arena_hi: np.ndarray | None = None
    engine: str = DEFAULT_ENGINE
    airframe: str = DEFAULT_AIRFRAME

    @property
    def deviation_budgets(self) -> np.ndarray:
        """Per drone, how far its retimed reference may stray from the plan, shape (n,),
        metres: the share ``deviation_share`` of the margin its plan promises (E where E
        is a kept margin), or :data:`BEST_EFFORT_DEVIATION` where it promises none (E = 0,
        or E the thesis's detection width)."""
        promised = np.asarray(self.kept_radii, float) - np.asarray(self.radii, float)
        return np.where(promised > 0, self.deviation_share * promised, BEST_EFFORT_DEVIATION)


def from_positions(p: pos.PositionsProblem, **fields: Any) -> TrackingProblem:
    """A tracking problem that flies the plan of positions problem ``p`` with the default
    limits, gains and no disturbances (``fields`` override any attribute)."""
    d = p.dim
    base: dict[str, Any] = dict(
        name=p.name, family=TrackingFamily.name, title=p.title, description=p.description,
        source=p.source, dim=d, agents=p.agents, obstacles=p.obstacles,
        plan_source="planner", planner=p,
        plan_methods=(p.method,) if p.method else DEFAULT_PLAN_METHODS,
        v_max=frozen_array([DEFAULT_V_MAX] * d), a_max=frozen_array([DEFAULT_A_MAX] * d))
    base.update(fields)
    return TrackingProblem(**base)


def as_tracking(p: Problem) -> TrackingProblem:
    """``p`` as a tracking problem: a tracking problem as is, a positions problem's plan
    flown with the defaults (:func:`from_positions`); a ProblemError for any other family."""
    if isinstance(p, pos.PositionsProblem):
        return from_positions(p)
    if not isinstance(p, TrackingProblem):
        raise ProblemError(f"is a '{p.family}' problem; 'trajopt track' flies tracking or "
                           "positions problems", file=p.source, field="family",
                           fix="use 'trajopt solve' for this family")
    return p


def _per_axis(r: Reader, key: str, default: float, d: int, factor: float, *,
              positive: bool) -> np.ndarray:
    """A scalar or per-axis list (file units times ``factor`` = SI), shape (d,); a missing
    key gives ``default`` (already SI)."""
    if not r.has(key):
        r.raw(key, None)
        return frozen_array(np.full(d, float(default)))
    v = r.raw(key)
    if isinstance(v, list):
        arr = np.array(r.vector(key, d))
    else:
        arr = np.full(d, r.float(key))
    if (arr <= 0).any() if positive else (arr < 0).any():
        raise r.error(key, "must be positive" if positive else "must not be negative",
                      fix=f"e.g. {key} = {default:g}")
    r.check_si(key, arr.tolist(), factor)  # km / ms^2 is 1e9 m/s^2 per unit
    if positive and (arr * factor < MIN_POSITIVE).any():
        raise r.error(key, f"is {arr.min():g}, below the smallest positive value trajopt "
                      f"takes ({MIN_POSITIVE:g} in SI units)", fix="use a larger value, or "
                      "other units")
    return frozen_array(arr * factor)


def _rate(r: Reader, key: str, default: float, d: int, power: int) -> np.ndarray:
    """A positive limit in length / time^power (scalar or per axis), SI, shape (d,)."""
    factor = r._unit_factor("length") / r._unit_factor("time") ** power
    return _per_axis(r, key, default, d, factor, positive=True)


def _gain(r: Reader, key: str, default: float, d: int, power: int) -> np.ndarray:
    """A nonnegative PID gain in 1/time^power (scalar or per axis), SI, shape (d,)."""
    return _per_axis(r, key, default, d, r._unit_factor("time") ** -power, positive=False)


def _parse_waypoints(r: Reader, agents: tuple[Agent, ...], dim: int) -> tuple[np.ndarray, ...]:
    w = r.table("waypoints")
    names = [a.name for a in agents]
    for k in w.keys():
        if k not in names:
            raise w.error(k, f"names no agent (agents: {', '.join(names)})",
                          fix="use an agent's name as the key")
    out = []
    for a in agents:
        pts = w.matrix(a.name, dim, unit="length") if w.has(a.name) else np.zeros((0, dim))
        out.append(frozen_array(pts))
    w.finish()
    return tuple(out)


def _check_points(r: Reader, problem: TrackingProblem) -> None:
    """Waypoints outside obstacles; starts and waypoints inside the arena."""
    for i, (a, pts) in enumerate(zip(problem.agents, problem.waypoints, strict=True)):
        for j, p in enumerate(pts):
            for ob in problem.obstacles:
                if point_obstacle_distance(p, ob) < a.radius:
                    raise r.error(f"plan.waypoints.{a.name}[{j}]",
                                  f"lies inside obstacle '{ob.name}'",
                                  fix="move the waypoint out of the obstacle")
        if problem.arena_lo is not None:
            for j, p in enumerate([a.start, *pts]):
                if (p < problem.arena_lo).any() or (p > problem.arena_hi).any():
                    where = f"agents[{i}].start" if j == 0 else \
                        f"plan.waypoints.{a.name}[{j - 1}]"
                    raise r.error(where, "lies outside the arena",
                                  fix="move it inside [arena] lo..hi, or enlarge the arena")


def parse(r: Reader, common: dict[str, Any]) -> TrackingProblem:
    """Parse a ``family = "tracking"`` file (see the module docstring)."""
    plan = r.table("plan")
    source = plan.str("source", "planner" if r.has("graph") else "waypoints",
                      choices=["waypoints", "planner"])
    planner = None
    methods: tuple[str, ...] = DEFAULT_PLAN_METHODS
    if source == "planner":
        raw = plan.raw("method", list(DEFAULT_PLAN_METHODS))
        if isinstance(raw, str):
            raw = [raw]
        if not isinstance(raw, list) or not raw or not all(isinstance(m, str) for m in raw):
            raise plan.error("method", "must be a method name or a list of them",
                             fix='e.g. method = ["relax", "consensus"]')
        methods = tuple(raw)
        opts = plan.table("options")
        sub = {k: dict(opts.raw(k)) for k in opts.keys() if isinstance(opts.raw(k), dict)}
        if len(sub) != len(opts.keys()):
            raise opts.error(None, "must hold one table per positions method",
                             fix="write [plan.options.<method>] tables")
        pcommon = dict(common, family="positions", method="", options=frozen_mapping(sub))
        planner = pos.parse(r, pcommon)
        agents, dim, obstacles = planner.agents, planner.dim, planner.obstacles
        waypoints: tuple[np.ndarray, ...] = tuple(np.zeros((0, dim)) for _ in agents)
        if plan.has("waypoints"):
            raise plan.error("waypoints", "cannot be used with source = \"planner\"",
                             fix='remove it, or set source = "waypoints"')
    else:
        agents, dim = pos.parse_agents(r)
        obstacles = pos.parse_obstacles(r, dim)
        pos.check_free_space(r, agents, obstacles)
        for key in ("graph", "consensus"):
            if r.has(key):
                raise r.error(key, 'is only used with [plan] source = "planner"',
                              fix='set source = "planner", or remove it')
        waypoints = _parse_waypoints(plan, agents, dim)
    plan.finish()

    rt = r.table("retime")
    retime_fields = dict(
        v_max=_rate(rt, "v_max", DEFAULT_V_MAX, dim, 1),
        a_max=_rate(rt, "a_max", DEFAULT_A_MAX, dim, 2),
        corner_angle=rt.float("corner_angle", DEFAULT_CORNER_ANGLE, unit="angle",
                              positive=True),
        margin=rt.float("margin", DEFAULT_MARGIN, min=0.0, max=0.5),
        simplify=rt.float("simplify", DEFAULT_SIMPLIFY, unit="length", min=0.0),
        deviation_share=rt.float("deviation_share", DEFAULT_DEVIATION_SHARE, positive=True),
    )
    if retime_fields["deviation_share"] >= 1:
        raise rt.error("deviation_share", f"is {retime_fields['deviation_share']:g}, must be "
                       "below 1: it is the share of the safety width E the retimed reference "
                       "may use, and the rest is left for tracking error",
                       fix=f"e.g. deviation_share = {DEFAULT_DEVIATION_SHARE:g}")
    rt.finish()

    pr = r.table("pid")
    gains = pr.str("gains", DEFAULT_GAINS, choices=tuple(GAIN_SETS))
    kp, ki, kd = GAIN_SETS[gains]
    pid = PID(kp=_gain(pr, "kp", kp, dim, 2), ki=_gain(pr, "ki", ki, dim, 3),
              kd=_gain(pr, "kd", kd, dim, 1),
              command_limit=_rate(pr, "command_limit", 1.0, dim, 2),
              anti_windup=pr.bool("anti_windup", True),
              derivative_filter=pr.float("derivative_filter", 0.0, unit="time", min=0.0),
              feedforward=pr.bool("feedforward", True))
    pr.finish()

    s = r.table("sim")
    time_f = s._unit_factor("time")
    sim = dict(dt=s.float("dt", DEFAULT_DT, unit="time", positive=True),
               settle_time=s.float("settle_time", DEFAULT_SETTLE, unit="time", min=0.0),
               drag=s.float("drag", 0.0, min=0.0) / time_f,
               goal_tolerance=s.float("goal_tolerance", DEFAULT_GOAL_TOL, unit="length",
                                      positive=True))
    seed = s.int("seed", 0, min=0)
    sim.update(engine=s.str("engine", DEFAULT_ENGINE, choices=ENGINES),
               airframe=s.str("airframe", DEFAULT_AIRFRAME, choices=tuple(AIRFRAMES)))
    s.check_si("drag", [sim["drag"]])  # 1/time: per ms is 1000 per second
    s.finish()

    nz = r.table("noise")
    noise_std = nz.float("std", 0.0, unit="length", min=0.0)
    dropout = nz.float("dropout", 0.0, min=0.0, max=0.95)
    nz.finish()
    g = r.table("gusts")
    acc = s._unit_factor("length") / time_f ** 2
    dist = Disturbances(noise_std=noise_std, dropout=dropout,
                        gust_std=g.float("std", 0.0, min=0.0) * acc,
                        gust_tau=g.float("tau", 1.0, unit="time", positive=True),
                        proximity_accel=g.float("proximity_accel", 0.0, min=0.0) * acc,
                        proximity_range=g.float("proximity_range", 0.0, unit="length",
                                                min=0.0),
                        seed=seed)
    for key, value in (("std", dist.gust_std), ("proximity_accel", dist.proximity_accel)):
        g.check_si(key, [value])  # length / time^2: km / ms^2 is 1e9 m/s^2 per unit
    g.finish()

    arena_lo = arena_hi = None
    if r.has("arena"):
        ar = r.table("arena")
        arena_lo, arena_hi = ar.vector("lo", dim, unit="length"), ar.vector("hi", dim,
                                                                             unit="length")
        if not (arena_hi > arena_lo).all():
            raise ar.error("hi", "must be greater than 'lo' in every coordinate")
        ar.finish()

    problem = TrackingProblem(
        **common, dim=dim, agents=agents, obstacles=obstacles, plan_source=source,
        waypoints=waypoints, planner=planner, plan_methods=methods, pid=pid,
        disturbances=dist, arena_lo=arena_lo, arena_hi=arena_hi, **retime_fields, **sim)
    _check_points(r, problem)
    if source == "planner" and arena_lo is not None and planner.goals is not None:
        for i, gpt in enumerate(planner.goals):
            if (gpt < arena_lo).any() or (gpt > arena_hi).any():
                raise r.error(f"agents[{i}].goal", "lies outside the arena",
                              fix="move it inside [arena] lo..hi")
    return problem


class TrackingFamily(Family):
    """The ``tracking`` family: flown positions ``x`` (n, dim) metres."""

    name = "tracking"
    problem_type = TrackingProblem
    max_agents = 500

    def parse(self, reader: Reader, common: dict[str, Any]) -> TrackingProblem:
        """See :func:`parse`."""
        return parse(reader, common)

    def initial_state(self, problem: TrackingProblem) -> InitialState:
        """The drones' starts, with their radii r* and safety radii r* + E."""
        return InitialState(np.asarray(problem.starts), self.state.key, problem.radii,
                            problem.safety_radii)

    def state_floats(self, problem: TrackingProblem) -> int:
        """Positions and velocities."""
        return 6

    def memory_estimates(self, problem: TrackingProblem) -> list[MemoryEstimate]:
        """The planner's arrays (a ``source = "planner"`` block), and the flight's: the
        tracker samples every ``sim.dt`` until the retimed path ends plus ``settle_time``,
        at least (longest path / |v_max| + settle_time) / dt samples (the path is no
        shorter than its polyline, or than start to goal), each holding
        :data:`FLIGHT_ARRAYS` arrays of (n, dim)."""
        out: list[MemoryEstimate] = []
        if problem.planner is not None:
            out += pos.FAMILY.memory_estimates(problem.planner)
        starts = np.asarray(problem.starts, float)
        if problem.plan_source == "waypoints":
            length = max((float(np.linalg.norm(np.diff(np.vstack([s0[None], w]), axis=0),
                                               axis=1).sum()) for s0, w in
                          zip(starts, problem.waypoints, strict=True)), default=0.0)
        else:
            goals = getattr(problem.planner, "goals", None)
            length = 0.0 if goals is None else float(
                np.linalg.norm(np.asarray(goals, float) - starts, axis=1).max(initial=0.0))
        speed = float(np.linalg.norm(problem.v_max))
        samples = (length / speed + problem.settle_time) / problem.dt + 1.0
        out.append(MemoryEstimate(
            8.0 * FLIGHT_ARRAYS * samples * problem.n * problem.dim,
            f"the flight of {problem.n} drones, at least {samples:.3g} samples of "
            f"sim.dt = {problem.dt:g} s",
            "sim.settle_time" if problem.settle_time > length / speed else "sim.dt",
            "raise sim.dt, lower sim.settle_time or raise retime.v_max"))
        return out


FAMILY = register(TrackingFamily())
