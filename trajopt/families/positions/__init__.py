"""The ``positions`` family: vehicles in 2D or 3D (thesis chapter 3).

File layout (see docs/problem-format.md)::

    family = "positions"
    units = { length = "mm" }
    [team]            # defaults for every agent: radius (r*), safety (E), max_step;
                      # safety_meaning = "margin" (E kept, default) | "detection" (thesis)
    [[agents]]        # name, start, waypoints, goal, offset, radius, safety, max_step
    [graph]           # topology = "..." or edges = [[i, j], ...]
    [consensus]       # protocol, log_scaled, gain, eta, beta, dt, max_steps, goal_tolerance
    [[obstacles]]     # type = "sphere" | "polygon" | "box" | "oriented_box" | "polyhedron" | "wall"
    [sampling]        # optional front end: OMPL RRT-Connect paths as moving sub-goals
    [assignment]      # optional: interchangeable goals (groups), linear_sum_assignment
    [network]         # optional: loss, seed, range, repeat, [[network.schedule]]
    [method]          # default = "relax"; [method.<name>] parameter tables
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from trajopt.core.errors import ProblemError
from trajopt.families import Family, InitialState, register
from trajopt.families.positions import generate as _scenarios
from trajopt.families.positions import obstacles as _convex
from trajopt.frontends import assignment as _assignment
from trajopt.frontends import sampling as _sampling
from trajopt.io.reader import Reader
from trajopt.io.tables import parse_graph, parse_network
from trajopt.maths import consensus as _consensus
from trajopt.models.geometry import point_obstacle_distance
from trajopt.models.problem import (
    MARGIN,
    SAFETY_MEANINGS,
    Agent,
    BoxObstacle,
    GraphSpec,
    Obstacle,
    PolygonObstacle,
    Problem,
    RadiiMixin,
    SphereObstacle,
    frozen_array,
)

#: ``[generate]`` kinds (docs/problem-format.md): Reader over the table -> TOML-like data.
GENERATORS: dict[str, Callable[[Reader], dict[str, Any]]] = dict(_scenarios.GENERATORS)

#: Consensus protocols of chapter 3 (section numbers of the thesis).
PROTOCOLS = {
    "rendezvous": "xdot = -L x (3.2.2)",
    "formation": "xdot = -L (x - x_off) (3.2.3)",
    "leader_follower": "u = -G (x - x_off) + K (x_off - x) (3.4.1); log-scaled: (3.4.12)",
    "leaderless": "u = -G (x - x_off) + K (x_d - x) (3.4.2); log-scaled: (3.4.13)",
}


@dataclass(frozen=True, kw_only=True, eq=False)
class PositionsProblem(RadiiMixin, Problem):
    """Vehicles in 2D or 3D (thesis chapter 3).

    Attributes
    ----------
    dim
        2 or 3.
    agents
        The team, in graph order.
    graph
        Communication graph.
    protocol
        A key of :data:`PROTOCOLS`.
    log_scaled
        Use the log-scaled gains (3.4.12)/(3.4.13) instead of a constant gain.
    gain, eta, beta
        Consensus gain eps of K = eps I (3.4.1)/(3.4.2), 1/s; eta and beta of
        (3.4.12)/(3.4.13), dimensionless.
    bias
        Input bias b of (3.2.1) multiplying every Laplacian term, 1/s.
    dt
        Time step, seconds.
    max_steps
        Step budget of a per-step planner.
    goal_tolerance
        Distance to its target within which an agent has arrived, metres.
    obstacles
        Static obstacles.
    legs
        A tour: the team goals visited in order, each of shape (n, dim), metres, the last
        one equal to :attr:`goals`; empty for a plain single-goal problem. A leg is done
        when every agent is within ``goal_tolerance`` of its leg goal; then the next
        leg's goals become x_d (and x_off). :meth:`leg` gives leg ``k`` as a single-goal
        problem.
    sampling
        The ``[sampling]`` front end (:class:`trajopt.frontends.sampling.SamplingSpec`), or None.
    assignment
        The goal assignment applied to the file (:class:`trajopt.frontends.assignment.Assignment`),
        or None: every vehicle flies to the goal the file gives it.
    """

    dim: int
    agents: tuple[Agent, ...]
    graph: GraphSpec
    protocol: str = "leaderless"
    log_scaled: bool = False
    gain: float = 0.5
    bias: float = 1.0
    eta: float = 0.5
    beta: float = 0.5
    dt: float = 0.1
    max_steps: int = 2000
    goal_tolerance: float = 1e-3
    obstacles: tuple[Obstacle, ...] = ()
    legs: tuple[np.ndarray, ...] = ()
    sampling: Any = None
    assignment: Any = None

    @property
    def n_legs(self) -> int:
        """Number of legs of the tour (1 for a plain problem)."""
        return max(1, len(self.legs))

    def leg(self, k: int) -> PositionsProblem:
        """Leg ``k`` (0-based) as a single-goal problem: every agent's goal (and thereby
        x_off) is its leg-``k`` goal; starts, graph, protocol and limits are unchanged. A
        plain problem is its own leg 0."""
        if not 0 <= k < self.n_legs:
            raise IndexError(f"leg {k} of a tour of {self.n_legs}")
        if not self.legs:
            return self
        agents = tuple(replace(a, goal=frozen_array(g))
                       for a, g in zip(self.agents, self.legs[k], strict=True))
        return replace(self, agents=agents, legs=())

    @property
    def offsets(self) -> np.ndarray:
        """x_off, shape (n, dim): the file's offsets, else the goals, else zeros."""
        rows = []
        for a in self.agents:
            if a.offset is not None:
                rows.append(a.offset)
            elif a.goal is not None and self.protocol in ("leader_follower", "leaderless"):
                rows.append(a.goal)
            else:
                rows.append(np.zeros(self.dim))
        return np.array(rows)

    @property
    def step_limits(self) -> np.ndarray:
        """Per-step displacement bounds, shape (n,), metres."""
        return np.array([a.step_limit for a in self.agents])


def parse_agents(r: Reader, dims: tuple[int, ...] = (2, 3),
                 waypoints: list[np.ndarray] | None = None) -> tuple[tuple[Agent, ...], int]:
    """The ``[team]`` defaults and the ``[[agents]]`` list; returns (agents, dim).

    When a list is passed as ``waypoints``, each agent's optional ``waypoints`` (the goals
    it visits in order before ``goal``, shape (k, dim), metres; k = 0 when absent) is
    appended to it; otherwise that key is rejected like any unknown key.
    """
    team = r.table("team")
    d_radius = team.float("radius", 0.0, unit="length", min=0.0)
    d_safety = team.float("safety", 0.0, unit="length", min=0.0)
    d_step = team.float("max_step", None, unit="length", positive=True)
    meaning = team.str("safety_meaning", MARGIN, choices=list(SAFETY_MEANINGS))
    team.finish()
    tables = r.tables("agents", required=True, min_count=1)
    dim = None
    agents = []
    names: set[str] = set()
    for i, a in enumerate(tables):
        name = a.str("name", f"agent{i}")
        if name in names:
            raise a.error("name", f"'{name}' is used by two agents", fix="give unique names")
        names.add(name)
        start = a.vector("start", dims if dim is None else dim, unit="length")
        dim = dim or start.size
        goal = a.vector("goal", dim, None, unit="length")
        offset = a.vector("offset", dim, None, unit="length")
        if waypoints is not None:
            waypoints.append(a.matrix("waypoints", dim, np.zeros((0, dim)), unit="length"))
        radius = a.float("radius", d_radius, unit="length", min=0.0)
        safety = a.float("safety", d_safety, unit="length", min=0.0)
        step = a.float("max_step", d_step, unit="length", positive=True)
        if step is None and radius <= 0:
            raise a.error("radius", "is 0, so the default step bound r*/2 is 0",
                          fix="give the agent a radius, or set max_step")
        a.finish()
        agents.append(Agent(name=name, start=start, goal=goal, offset=offset, radius=radius,
                            safety=safety, max_step=step, safety_meaning=meaning))
    return tuple(agents), int(dim)


def parse_obstacles(r: Reader, dim: int) -> tuple[Obstacle, ...]:
    """The ``[[obstacles]]`` list: spheres/circles, 2D polygons, axis-aligned boxes, and
    the exact convex kinds of :mod:`trajopt.maths.obstacles` (oriented boxes, polyhedra, walls
    with windows)."""
    out: list[Obstacle] = []
    for i, o in enumerate(r.tables("obstacles")):
        kind = o.str("type", choices=["sphere", "polygon", "box", *_convex.KINDS])
        name = o.str("name", f"obstacle{i}")
        if kind in _convex.KINDS:
            out.extend(_convex.parse(o, kind, name, dim))
        elif kind == "sphere":
            out.append(SphereObstacle(name=name, center=o.vector("center", dim, unit="length"),
                                      radius=o.float("radius", unit="length", positive=True)))
        elif kind == "polygon":
            if dim != 2:
                raise o.error("type", "polygons are 2D only, this problem is 3D",
                              fix='use type = "box" or "sphere" in 3D')
            v = o.matrix("vertices", 2, unit="length", min_rows=3)
            from shapely.geometry import Polygon

            if not Polygon(v).is_valid:
                raise o.error("vertices", "do not form a simple polygon (edges cross)",
                              fix="list the vertices in order around the boundary")
            out.append(PolygonObstacle(name=name, vertices=v))
        else:
            lo, hi = o.vector("lo", dim, unit="length"), o.vector("hi", dim, unit="length")
            if not (hi > lo).all():
                raise o.error("hi", "must be greater than 'lo' in every coordinate")
            out.append(BoxObstacle(name=name, lo=lo, hi=hi))
        o.finish()
    return tuple(out)


def check_free_space(r: Reader, agents: tuple[Agent, ...], obstacles: tuple[Obstacle, ...],
                     waypoints: list[np.ndarray] | None = None) -> None:
    """Starts, goals and every leg of waypoints (``waypoints[i]`` (k, dim) of agent i,
    the same k for all) must keep every agent's kept radius (:attr:`Agent.kept_radius`:
    r* + E where E is a margin, r* where it is the thesis's detection width) clear of the
    obstacles and of the other agents' kept radii: a run that keeps them cannot start or
    end closer, so the file is rejected here (``trajopt check``), never silently judged at
    a smaller radius."""
    sets = [(what, [getattr(a, what) for a in agents]) for what in ("start", "goal")]
    for k in range(len(waypoints[0]) if waypoints else 0):
        sets.append((f"waypoints[{k}]", [w[k] for w in waypoints]))
    for what, points in sets:
        pts = [(i, a, p) for i, (a, p) in enumerate(zip(agents, points, strict=True))
               if p is not None]
        noun = what.split("[")[0].rstrip("s")
        for i, a, p in pts:
            for ob in obstacles:
                d = point_obstacle_distance(p, ob)
                if d < a.radius:
                    raise r.error(f"agents[{i}].{what}",
                                  f"lies inside obstacle '{ob.name}' (clearance "
                                  f"{d - a.radius:.4g} m)",
                                  fix=f"move the {noun} out of the obstacle")
                if d < a.kept_radius:
                    raise r.error(f"agents[{i}].{what}",
                                  f"is {d:.4g} m from obstacle '{ob.name}', inside the safety "
                                  f"radius r* + E = {a.kept_radius:.4g} m that every method "
                                  "keeps (E is a kept margin)",
                                  fix=f"move the {noun} at least r* + E from the obstacle, "
                                  "lower safety (E), or set [team] safety_meaning = "
                                  '"detection" (E only widens conflict detection)')
        for kept in (False, True):  # the physical radii first, then the kept ones
            radius = (lambda ag: ag.kept_radius) if kept else (lambda ag: ag.radius)
            overlap = _first_overlap([p for _, _, p in pts], [radius(a) for _, a, _ in pts])
            if overlap is None:
                continue
            (_i, a, p), (j, b, q) = pts[overlap[0]], pts[overlap[1]]
            d, rsum = float(np.linalg.norm(p - q)), radius(a) + radius(b)
            if not kept:
                raise r.error(f"agents[{j}].{what}",
                              f"overlaps agent '{a.name}' (centres {d:.4g} m apart, radii "
                              f"sum {rsum:.4g} m)", fix=f"move the {noun}s apart")
            raise r.error(f"agents[{j}].{what}",
                          f"is {d:.4g} m from agent '{a.name}', closer than their safety "
                          f"radii sum r_i + r_j = {rsum:.4g} m (r = r* + E) that every "
                          "method keeps (E is a kept margin)",
                          fix=f"move the {noun}s at least r_i + r_j apart, lower safety "
                          '(E), or set [team] safety_meaning = "detection" (E only widens '
                          "conflict detection)")


def _first_overlap(points: list[np.ndarray], radii: list[float]) -> tuple[int, int] | None:
    """The first pair (x, y), x < y in lexicographic order, of discs or balls that overlap
    (centres closer than the radii sum), or None. The geometry's k-d tree search
    (:func:`trajopt.models.geometry.ball_pairs`) finds the candidates, so a team of
    thousands is checked in milliseconds (the pairwise loop took a minute for 2000
    agents)."""
    if len(points) < 2:
        return None
    from trajopt.models.geometry import ball_pairs

    X, rad = np.asarray(points, dtype=float), np.asarray(radii, dtype=float)
    pairs = ball_pairs(X, rad)
    if not len(pairs):
        return None
    d = np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1)
    bad = pairs[d < rad[pairs[:, 0]] + rad[pairs[:, 1]]]
    if not len(bad):
        return None
    x, y = min(map(tuple, bad.tolist()))
    return int(x), int(y)


def _check_waypoints(r: Reader, agents: tuple[Agent, ...], waypoints: list[np.ndarray],
                     protocol: str) -> None:
    """A tour needs the same number of waypoints for every agent, goals, no explicit
    offsets, and a protocol that drives the team to goals."""
    counts = [len(w) for w in waypoints]
    if not any(counts):
        return
    for i, (a, c) in enumerate(zip(agents, counts, strict=True)):
        if c != counts[0]:
            raise r.error(f"agents[{i}].waypoints",
                          f"has {c} waypoints, agent '{agents[0].name}' has {counts[0]}: the "
                          "team visits its legs together",
                          fix="give every agent the same number of waypoints")
        if a.goal is None:
            raise r.error(f"agents[{i}]", "has waypoints but no 'goal' (the tour's last leg)",
                          fix="give every agent a goal = [...]")
        if a.offset is not None:
            raise r.error(f"agents[{i}].offset", "cannot be combined with waypoints: each "
                          "leg's goals are that leg's offsets x_off",
                          fix="remove the offset")
    if protocol not in ("leader_follower", "leaderless"):
        raise r.error("consensus.protocol", f"'{protocol}' has no goals, so it cannot visit "
                      "waypoints", fix='use protocol = "leader_follower" or "leaderless"')


def require_no_legs(problem: PositionsProblem, method: str) -> None:
    """Raise a :class:`ProblemError` when ``problem`` is a tour (it has waypoints) and
    ``method`` can only plan to a single goal."""
    if problem.n_legs > 1:
        raise ProblemError(
            f"method '{method}' plans to one goal, but this problem is a tour of "
            f"{problem.n_legs} legs (agents have waypoints)", file=problem.source,
            field="agents[0].waypoints",
            fix="use method relax or consensus, or remove the waypoints")


def check_step_stability(c: Reader, graph: GraphSpec, f: dict[str, Any]) -> None:
    """The discrete step ``x+ = x - dt (b L + eps I) x`` must be stable before saturation:
    with Gershgorin's bound on the eigenvalues, ``dt (2 b d_max + eps) <= 2``."""
    d_max = float(graph.adjacency.sum(axis=1).max(initial=0.0))
    bound = f["dt"] * (2 * f["bias"] * d_max + f["gain"])
    if bound > 2.0:
        raise c.error("dt", f"dt = {f['dt']:g} s is too large for this graph (dt (2 b d_max + "
                      f"eps) = {bound:.3g} > 2: the consensus step would oscillate)",
                      fix=f"set dt <= {2 / (2 * f['bias'] * d_max + f['gain']):.3g} s, or "
                      "lower bias")


def parse(r: Reader, common: dict[str, Any]) -> PositionsProblem:
    """Parse a ``family = "positions"`` file (see the module docstring)."""
    waypoints: list[np.ndarray] = []
    agents, dim = parse_agents(r, waypoints=waypoints)
    agents, waypoints, assignment = _assignment.apply(r, agents, waypoints)
    graph = parse_graph(r, [a.name for a in agents])
    c = r.table("consensus")
    protocol = c.str("protocol", "leaderless" if agents[0].goal is not None else "rendezvous",
                     choices=list(PROTOCOLS))
    fields = dict(
        protocol=protocol,
        log_scaled=c.bool("log_scaled", False),
        gain=c.float("gain", 0.5, positive=True),
        bias=c.float("bias", 1.0, positive=True),
        eta=c.float("eta", 0.5, positive=True),
        beta=c.float("beta", 0.5, positive=True),
        dt=c.float("dt", 0.1, unit="time", positive=True),
        max_steps=c.int("max_steps", 2000, min=1),
    )
    tol = c.float("goal_tolerance", None, unit="length", positive=True)
    c.finish()
    if tol is None:
        tol = 0.05 * float(min(a.radius for a in agents) or 1e-3) or 1e-3
    needs_goal = protocol in ("leader_follower", "leaderless")
    for i, a in enumerate(agents):
        if needs_goal and a.goal is None and a.offset is None:
            raise r.error(f"agents[{i}]", f"has no 'goal', which protocol '{protocol}' needs",
                          fix="give every agent a goal = [...]")
        if protocol == "formation" and a.offset is None:
            raise r.error(f"agents[{i}]", "has no 'offset', which protocol 'formation' needs",
                          fix="give every agent an offset = [...]")
    _check_waypoints(r, agents, waypoints, protocol)
    check_step_stability(c, graph, fields)
    obstacles = parse_obstacles(r, dim)
    check_free_space(r, agents, obstacles, waypoints)
    legs: tuple[np.ndarray, ...] = ()
    if waypoints[0].shape[0]:
        legs = tuple(frozen_array([w[k] for w in waypoints])
                     for k in range(waypoints[0].shape[0]))
        legs += (frozen_array([a.goal for a in agents]),)
    network = parse_network(r, [a.name for a in agents], graph.adjacency, fields["dt"])
    sampling = _sampling.parse(r, dim)
    if sampling is not None and (legs or not needs_goal):
        raise r.error("sampling", "the sampling front end plans to one goal per vehicle",
                      fix="remove the waypoints (or [sampling]); use protocol leaderless "
                      "or leader_follower")
    problem = PositionsProblem(**common, dim=dim, agents=agents, graph=graph,
                               goal_tolerance=tol, obstacles=obstacles, legs=legs,
                               network=network, sampling=sampling, assignment=assignment,
                               **fields)
    if protocol == "leaderless" and problem.goals is not None:
        diff = problem.goals - problem.offsets
        if np.abs(diff - diff.mean(axis=0)).max() > 1e-9 and graph.adjacency.any():
            raise r.error("agents", "offsets are inconsistent with the goals: the leaderless "
                          "protocol (3.4.2) then settles away from the goals (SPEC item 8)",
                          fix="omit 'offset' (the goals are used), or make goal - offset the "
                          "same vector for every agent")
    return problem


def consensus_targets(p: PositionsProblem) -> np.ndarray:
    """Where the team's consensus protocol brings it, shape (n, d), metres: the goals, or
    where a goal-less protocol settles (:func:`trajopt.maths.consensus.equilibrium`)."""
    return _consensus.equilibrium(p.protocol, p.graph.adjacency, p.starts, p.offsets, p.goals,
                                  p.gain, p.bias)


class PositionsFamily(Family):
    """The ``positions`` family: states ``x`` (n, dim) metres, straight between samples."""

    name = "positions"
    problem_type = PositionsProblem
    generators = GENERATORS
    max_agents = _scenarios.MAX_GENERATED  # 2000: a written and a generated team alike

    def parse(self, reader: Reader, common: dict[str, Any]) -> PositionsProblem:
        """See :func:`parse`."""
        return parse(reader, common)

    def initial_state(self, problem: PositionsProblem) -> InitialState:
        """The starts, with the vehicles' radii r* and safety radii r* + E."""
        return InitialState(np.asarray(problem.starts), self.state.key, problem.radii,
                            problem.safety_radii)


FAMILY = register(PositionsFamily())
