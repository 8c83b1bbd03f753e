"""The ``sphere`` family: vehicles on a sphere (thesis chapter 5) and aircraft
horizontal separation (section 5.5).

Positions are unit vectors after scaling by the sphere's radius (thesis: "the unit
sphere of 1 km radius") or, for aircraft, by the distance to the Earth's centre
``z = r_e + h``. File layout (see docs/sphere.md and docs/problem-format.md)::

    family = "sphere"
    units = { length = "km", angle = "deg" }
    [sphere]          # radius (length) or earth = true (aircraft: lat/lon/altitude)
    [team]            # defaults: separation (angle) or separation_distance, altitude
    [[agents]]        # name, start | start_latlon, goal | goal_latlon, altitude
    [graph]           # topology = "..." or edges = [[i, j], ...]
    [consensus]       # protocol, leader, gain, dt, max_step, max_steps, goal_tolerance
    [network]         # optional: loss, seed, range (angle), repeat, [[network.schedule]]
    [[obstacles]]     # keep-out cones: center | center_latlon, half_angle | radius
    [rotation]        # optional rigid rotation of the formed formation (5.6.1)
    [method]

Lengths may be given as numbers in the file's length unit or as strings with a unit,
``"5 nmi"``, ``"35000 ft"``, ``"9.5 km"`` (aviation habit: feet and nautical miles).
The Earth is a sphere of radius :data:`trajopt.maths.sphere_geometry.EARTH_RADIUS_M` (the
IUGG mean radius, 6371.0088 km); a horizontal separation d becomes the central angle
β = d / r_e (section 5.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from trajopt.core import limits
from trajopt.families import Family, InitialState, MemoryEstimate, register
from trajopt.families.sphere.airspace import GENERATORS  # noqa: F401  (the [generate] kinds)
from trajopt.io.reader import Reader
from trajopt.io.tables import parse_graph, parse_network, read_length
from trajopt.maths import graph as _graph
from trajopt.maths.sphere_geometry import (
    EARTH_RADIUS_M,
    angle,
    latlon_to_unit,
    normalize,
    pairwise_angles,
    separation_angle,
)
from trajopt.models.problem import GraphSpec, Problem, TeamMixin, frozen_array
from trajopt.models.state import UNIT_VECTORS, StateKind

#: Protocols of chapter 5 and what each must reach.
PROTOCOLS = {
    "rendezvous": "xdot = -𝔏 x (5.4.1)-(5.4.3): meet at the normalised consensus-weighted "
                  "mean of the starts",
    "formation": "xdot = -𝔏 x with minimum pairwise angles β^ij (5.4.10): settle into a "
                 "formation whose shape stops changing",
    "reconfigure": "one static virtual leader per vehicle at its goal (5.4.4, fig. 5.4)",
}
#: Virtual leaders for a rendezvous: none, or one at the consensus target (fig. 5.9 left).
LEADERS = ("none", "mean")
#: Largest cone half-angle or separation accepted (the convex forms need cos > 0), rad.
MAX_CONE_ANGLE = math.radians(89.0)
#: Default per-step angle bound, rad.
DEFAULT_MAX_STEP = math.radians(1.0)
#: Largest per-step angle bound accepted, rad.
MAX_STEP = math.radians(10.0)
#: Float arrays of shape (steps, pairs) the judge holds at once (trajopt.metrics.sphere:
#: the pair angles, their margins, the constrained pairs' margins and temporaries; a judged
#: random walk of 300 vehicles peaked at 3.2 of them)
JUDGE_PAIR_ARRAYS = 4


@dataclass(frozen=True, kw_only=True, eq=False)
class SphereAgent:
    """One vehicle: ``start``/``goal`` unit vectors (3,); ``scale`` its distance from the
    centre in metres (sphere radius, or r_e + altitude for aircraft); ``altitude`` in
    metres above the mean Earth radius (aircraft only, else 0)."""

    name: str
    start: np.ndarray
    goal: np.ndarray | None = None
    scale: float = 1.0
    altitude: float = 0.0


@dataclass(frozen=True, kw_only=True, eq=False)
class ConeObstacle:
    """A keep-out cone (no-fly zone): unit ``axis`` (3,) and ``half_angle`` (rad);
    a vehicle must keep ``angle(x, axis) >= half_angle`` ((5.4.4)-(5.4.9))."""

    name: str
    axis: np.ndarray
    half_angle: float


@dataclass(frozen=True, kw_only=True, eq=False)
class RotationSpec:
    """Rigid rotation of the formed formation (5.6.1): ``x(k+1) = R x(k)`` with R the
    rotation by ``angle`` (rad per step) about the unit ``axis`` (right-handed), for
    ``steps`` steps."""

    axis: np.ndarray
    angle: float
    steps: int


@dataclass(frozen=True, kw_only=True, eq=False)
class SphereProblem(TeamMixin, Problem):
    """Vehicles on a sphere (thesis chapter 5).

    Attributes
    ----------
    agents
        The team, in graph order.
    graph
        Communication graph (Topologies 2, 3, 4, virtual leaders or an edge list).
    protocol
        A key of :data:`PROTOCOLS`.
    leader
        ``"mean"``: a static virtual leader at :attr:`target` that every vehicle follows
        (rendezvous only); ``"none"`` otherwise.
    separation
        Minimum pairwise angles β^ij, shape (n, n), symmetric, radians (0: none).
    obstacles
        Keep-out cones.
    earth
        True for aircraft given by latitude/longitude/altitude.
    radius
        Radius of the sphere the problem is posed on, metres (r_e for aircraft).
    gain
        Consensus gain multiplying 𝔏, 1/s.
    dt
        Time step, seconds.
    max_step
        Largest angle a vehicle moves in one step, radians.
    max_steps
        Step budget of a per-step planner.
    goal_tolerance
        Angle to its target within which a vehicle has arrived, radians.
    rotation
        Optional rigid rotation applied after the formation is reached.
    """

    agents: tuple[SphereAgent, ...]
    graph: GraphSpec
    protocol: str = "rendezvous"
    leader: str = "none"
    separation: np.ndarray
    obstacles: tuple[ConeObstacle, ...] = ()
    earth: bool = False
    radius: float = 1000.0
    gain: float = 1.0
    dt: float = 0.1
    max_step: float = DEFAULT_MAX_STEP
    max_steps: int = 3000
    goal_tolerance: float = 1e-4
    rotation: RotationSpec | None = None

    state: ClassVar[StateKind] = UNIT_VECTORS

    @property
    def scales(self) -> np.ndarray:
        """Distance of each vehicle from the centre, shape (n,), metres."""
        return np.array([a.scale for a in self.agents])

    @property
    def consensus_weights(self) -> np.ndarray:
        """Left null vector w of L (w >= 0, sum 1), shape (n,)."""
        if self.n == 1:
            return np.ones(1)
        return _graph.consensus_weights(self.graph.adjacency)

    @property
    def target(self) -> np.ndarray | None:
        """Where the protocol must bring the team, unit vectors (n, 3), or None
        (a formation has no prescribed place).

        rendezvous: every vehicle at ``normalize(w @ x(0))``, the normalised
        consensus-weighted mean of the starts (SPEC item 9: the normalised mean for
        balanced graphs such as Topology 2; vehicle 1's start for Topology 3);
        reconfigure: the goals.
        """
        if self.protocol == "rendezvous":
            c = normalize(self.consensus_weights @ self.starts)
            return np.tile(c, (self.n, 1))
        if self.protocol == "reconfigure":
            return self.goals
        return None

    @property
    def safety_radii(self) -> None:
        """Vehicles are points on the sphere; separation is by angle (:attr:`separation`)."""
        return None

    @property
    def radii(self) -> None:
        """See :attr:`safety_radii`."""
        return None


def _direction(r: Reader, key: str, earth: bool, required: bool = True) -> np.ndarray | None:
    """A unit vector from ``key = [x, y, z]`` or ``key_latlon = [lat, lon]``."""
    ll = f"{key}_latlon"
    if r.has(key) and r.has(ll):
        raise r.error(ll, f"cannot be given together with '{key}'", fix="keep one of them")
    if r.has(ll):
        lat, lon = r.vector(ll, 2, unit="angle")
        if abs(lat) > math.pi / 2 + 1e-12:
            raise r.error(ll, f"latitude {math.degrees(lat):g}° is outside [-90°, 90°]",
                          fix="write [latitude, longitude]")
        return frozen_array(latlon_to_unit(lat, lon))
    if not r.has(key):
        if required:
            hint = f"{ll} = [lat, lon]" if earth else f"{key} = [x, y, z]"
            raise r.error(key, "is required but missing", fix=f"add {hint}")
        r.raw(key, None)
        return None
    return r.unit_vector(key, 3)


def _parse_agents(r: Reader, earth: bool, radius: float, d_alt: float
                  ) -> tuple[SphereAgent, ...]:
    agents, names = [], set()
    for i, a in enumerate(r.tables("agents", required=True, min_count=1)):
        name = a.str("name", f"vehicle{i + 1}")
        if name in names:
            raise a.error("name", f"'{name}' is used by two vehicles", fix="give unique names")
        names.add(name)
        start = _direction(a, "start", earth)
        goal = _direction(a, "goal", earth, required=False)
        alt = read_length(a, "altitude", d_alt, min=0.0)
        if alt and not earth:
            raise a.error("altitude", "is only meaningful for aircraft",
                          fix="set [sphere] earth = true, or remove it")
        a.finish()
        agents.append(SphereAgent(name=name, start=start, goal=goal, altitude=float(alt),
                                  scale=(radius + alt) if earth else radius))
    return tuple(agents)


def _parse_obstacles(r: Reader, earth: bool, radius: float) -> tuple[ConeObstacle, ...]:
    out = []
    for i, o in enumerate(r.tables("obstacles")):
        name = o.str("name", f"zone{i + 1}")
        kind = o.str("type", "cone", choices=["cone"])
        del kind
        axis = _direction(o, "center", earth)
        if o.has("half_angle") and o.has("radius"):
            raise o.error("radius", "cannot be given together with 'half_angle'",
                          fix="keep one of them")
        if o.has("radius"):
            half = separation_angle(read_length(o, "radius"), radius)
        else:
            half = o.float("half_angle", unit="angle", positive=True)
        if not 0 < half <= MAX_CONE_ANGLE:
            raise o.error("half_angle", f"is {math.degrees(half):.4g}°, must be in (0°, "
                          f"{math.degrees(MAX_CONE_ANGLE):g}°]",
                          fix="keep-out cones wider than a hemisphere are not supported")
        o.finish()
        out.append(ConeObstacle(name=name, axis=axis, half_angle=float(half)))
    return tuple(out)


def _parse_rotation(r: Reader) -> RotationSpec | None:
    if not r.has("rotation"):
        r.raw("rotation", None)
        return None
    t = r.table("rotation")
    axis = t.raw("axis")
    if isinstance(axis, str):
        t.str("axis", choices=["mean"])
        axis_v = None
    else:
        axis_v = t.vector("axis", 3)
        if np.linalg.norm(axis_v) < 1e-12:
            raise t.error("axis", "must be non-zero")
        axis_v = normalize(axis_v)
    ang = t.float("angle", unit="angle", positive=True)
    steps = t.int("steps", min=1)
    t.finish()
    return RotationSpec(axis=axis_v, angle=ang, steps=steps)  # axis None: "mean"


def _check_angles(r: Reader, what: str, x: np.ndarray, names: list[str], sep: np.ndarray,
                  obstacles: tuple[ConeObstacle, ...], pad: float) -> None:
    """Starts/goals must keep every angle constraint with the arc margin ``pad``."""
    th = pairwise_angles(x)
    n = len(names)
    for i in range(n):
        for j in range(i + 1, n):
            if sep[i, j] > 0 and th[i, j] < sep[i, j] + pad:
                raise r.error(f"agents[{j}].{what}",
                              f"is {math.degrees(th[i, j]):.4g}° from '{names[i]}', the "
                              f"separation needs {math.degrees(sep[i, j]):.4g}° + one step "
                              f"({math.degrees(pad):.3g}°)",
                              fix=f"move the {what}s apart, or lower consensus.max_step")
        for ob in obstacles:
            a = float(angle(x[i], ob.axis))
            if a < ob.half_angle + pad / 2:
                raise r.error(f"agents[{i}].{what}",
                              f"is {math.degrees(a):.4g}° from the axis of '{ob.name}', "
                              f"inside its {math.degrees(ob.half_angle):.4g}° cone (+ half a "
                              f"step, {math.degrees(pad / 2):.3g}°)",
                              fix=f"move the {what} out of the zone")


def parse(r: Reader, common: dict[str, Any]) -> SphereProblem:
    """Parse a ``family = "sphere"`` file (see the module docstring)."""
    s = r.table("sphere")
    earth = s.bool("earth", False)
    if earth:
        if s.has("radius"):
            raise s.error("radius", "cannot be given with earth = true (the mean Earth "
                          "radius 6371.0088 km is used)", fix="remove it")
        radius = EARTH_RADIUS_M
    else:
        radius = read_length(s, "radius", 1000.0, min=1e-9)
    s.finish()
    team = r.table("team")
    agents = _parse_agents(r, earth, radius, read_length(team, "altitude", 0.0, min=0.0))
    n = len(agents)
    names = [a.name for a in agents]
    if team.has("separation") and team.has("separation_distance"):
        raise team.error("separation_distance", "cannot be given with 'separation'",
                         fix="keep one of them")
    if team.has("separation_distance"):
        beta = separation_angle(read_length(team, "separation_distance", min=0.0), radius)
    else:
        beta = team.float("separation", 0.0, unit="angle", min=0.0)
    team.finish()
    if beta > MAX_CONE_ANGLE:
        raise team.error("separation", f"is {math.degrees(beta):.4g}°, at most "
                         f"{math.degrees(MAX_CONE_ANGLE):g}° is supported")
    sep = np.full((n, n), beta)
    np.fill_diagonal(sep, 0.0)
    graph = parse_graph(r, names, default_topology="complete" if n > 1 else None)
    c = r.table("consensus")
    goals_given = all(a.goal is not None for a in agents)
    protocol = c.str("protocol", "reconfigure" if goals_given else "rendezvous",
                     choices=list(PROTOCOLS))
    leader = c.str("leader", "none", choices=list(LEADERS))
    fields = dict(
        gain=c.float("gain", 1.0, positive=True),
        dt=c.float("dt", 0.1, unit="time", positive=True),
        max_step=c.float("max_step", DEFAULT_MAX_STEP, unit="angle", positive=True),
        max_steps=c.int("max_steps", 3000, min=1),
        goal_tolerance=c.float("goal_tolerance", 1e-4, unit="angle", positive=True),
    )
    c.finish()
    if fields["max_step"] > MAX_STEP:
        raise c.error("max_step", f"is {math.degrees(fields['max_step']):.4g}°, at most "
                      f"{math.degrees(MAX_STEP):g}° per step is supported",
                      fix="lower it (the arc margins grow with the step)")
    if protocol == "reconfigure" and not goals_given:
        i = next(k for k, a in enumerate(agents) if a.goal is None)
        raise r.error(f"agents[{i}]", "has no 'goal', which protocol 'reconfigure' needs",
                      fix="give every vehicle a goal (or goal_latlon)")
    if protocol != "reconfigure" and any(a.goal is not None for a in agents):
        raise r.error("agents", f"goals are given but protocol '{protocol}' ignores them",
                      fix='use protocol = "reconfigure", or remove the goals')
    if leader != "none" and protocol != "rendezvous":
        raise c.error("leader", "a virtual leader at the mean is for protocol 'rendezvous'",
                      fix='remove it (reconfigure uses one virtual leader per goal)')
    if protocol == "formation" and beta <= 0:
        raise team.error("separation", "is 0, but protocol 'formation' is defined by the "
                         "minimum pairwise angles β^ij (5.4.10)", fix="set separation > 0")
    if graph.topology == "virtual_leaders" and protocol != "reconfigure":
        raise r.error("graph.topology", "virtual_leaders needs protocol 'reconfigure'",
                      fix="give goals and protocol = \"reconfigure\"")
    if fields["gain"] * fields["dt"] * (2 * graph.adjacency.sum(axis=1).max(initial=0) + 1) > 2:
        raise c.error("dt", "gain * dt * (2 d_max + 1) > 2: the consensus step would "
                      "oscillate", fix="lower dt or gain")
    obstacles = _parse_obstacles(r, earth, radius)
    rotation = _parse_rotation(r)
    if rotation is not None and protocol != "formation":
        raise r.error("rotation", "rigid rotation (5.6.1) moves a formed formation",
                      fix='use protocol = "formation", or remove [rotation]')
    starts = np.array([a.start for a in agents])
    _check_angles(r, "start", starts, names, sep, obstacles, fields["max_step"])
    if goals_given:
        _check_angles(r, "goal", np.array([a.goal for a in agents]), names, sep, obstacles,
                      fields["max_step"])
    network = parse_network(r, names, graph.adjacency, fields["dt"], range_unit="angle",
                            metric="angle")
    problem = SphereProblem(**common, agents=agents, graph=graph, protocol=protocol,
                            leader=leader, separation=frozen_array(sep), obstacles=obstacles,
                            earth=earth, radius=float(radius), rotation=rotation,
                            network=network, **fields)
    if protocol == "rendezvous":
        m = problem.consensus_weights @ starts
        if np.linalg.norm(m) < 1e-6:
            raise r.error("agents", "the consensus-weighted mean of the starts is the "
                          "sphere's centre, so there is no consensus point on the sphere",
                          fix="move some starts")
    return problem


class SphereFamily(Family):
    """The ``sphere`` family: states ``x`` (n, 3) unit vectors (:attr:`SphereProblem.scales`
    turns them into metres), on the great-circle arc between samples."""

    name = "sphere"
    problem_type = SphereProblem
    generators = GENERATORS
    max_agents = 1000

    def parse(self, reader: Reader, common: dict[str, Any]) -> SphereProblem:
        """See :func:`parse`."""
        return parse(reader, common)

    def initial_state(self, problem: SphereProblem) -> InitialState:
        """The starts (unit vectors); vehicles are points, separated by angle."""
        return InitialState(np.asarray(problem.starts), self.state.key, None, None)

    def state_floats(self, problem: SphereProblem) -> int:
        """A unit vector in 3D."""
        return 3

    def memory_estimates(self, problem: SphereProblem) -> list[MemoryEstimate]:
        """The trajectory, and the judge's pair angles: :mod:`trajopt.metrics.sphere`
        holds :data:`JUDGE_PAIR_ARRAYS` float arrays of (max_steps, n(n-1)/2) (1000
        vehicles over 3000 steps: 48 GB; such a run was killed by the kernel at 23.7 GB)."""
        out = super().memory_estimates(problem)
        n, steps = problem.n, problem.max_steps
        extra = problem.rotation.steps if problem.rotation is not None else 0
        pairs = n * (n - 1) / 2.0
        if pairs:
            per_step = 8.0 * JUDGE_PAIR_ARRAYS * pairs
            most = int(limits.max_memory_bytes() // per_step) - extra
            out.append(MemoryEstimate(
                per_step * (steps + extra), f"judging {n} vehicles ({int(pairs)} pairs) "
                f"over max_steps = {steps} steps", "consensus.max_steps",
                (f"lower consensus.max_steps (at most {most} for this team), or use a "
                 "smaller team") if most >= 1 else "use a smaller team"))
        return out


FAMILY = register(SphereFamily())
