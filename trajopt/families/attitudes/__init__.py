"""The ``attitudes`` family: attitude synchronisation of spacecraft (thesis chapter 4).

File layout (see docs/problem-format.md, section "attitudes")::

    family = "attitudes"
    units = { angle = "deg", length = "m", time = "s" }
    quaternion_order = "xyzw"      # how q0 / goal / offset are printed ("wxyz" = scalar-first)
    [team]                # defaults: inertia, max_rate, max_torque, sphere_radius, cameras
    [[spacecraft]]        # name, q0, goal, offset, position, w0, inertia, cameras,
                          # [[spacecraft.thrusters]] direction + keep_out, avoid_cameras
    [graph]               # topology / edges (not needed by protocol "independent")
    [consensus]           # protocol, average, dt, max_steps, gain, goal_tolerance
    [[keep_out]]          # inertial keep-out directions (e.g. the Sun) for every camera
    [network]             # optional: loss, seed, range (between positions), schedule
    [method]              # default = "relax"; [method.<name>] parameter tables

Inside the code every quaternion is scalar-last and maps body vectors to the inertial
frame (:mod:`trajopt.maths.quaternion`). Cameras and thrusters are unit vectors in their
spacecraft's body frame. Every camera of spacecraft i must stay at least the thruster's
``keep_out`` angle from the plume of every thruster of every other spacecraft j whose ray
(from j's position) meets the sphere of radius ``sphere_radius`` around i (4.4.3), at
least ``angle`` from the cameras of the spacecraft it lists in ``avoid_cameras`` (the
same-frame constraint of 4.5.2), and at least ``angle`` from every ``[[keep_out]]``
inertial direction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from trajopt.families import Family, InitialState, register
from trajopt.families.attitudes.checks import check_cones
from trajopt.io.reader import Reader
from trajopt.io.tables import parse_graph, parse_network
from trajopt.maths import quaternion as qt
from trajopt.models.problem import GraphSpec, Problem, frozen_array
from trajopt.models.state import QUATERNIONS, StateKind

#: Consensus protocols in the offset-removed attitudes ``p = q ⊖ q_off`` (4.3.6).
PROTOCOLS = {
    "rendezvous": "qdot = -P q: average consensus (4.3.6), q_off = identity",
    "formation": "qdot = -P (q ⊖ q_off): average consensus of q ⊖ q_off (4.3.6)",
    "leader_follower": "followers track the leader (4.3.6); the leader goes to its goal",
    "leaderless": "(4.3.6) plus a set-point term K (q ⊖ q_off - q_d ⊖ q_off) to every goal",
    "independent": "no consensus: each spacecraft goes to its own goal (4.5.4)",
}

#: Averages for the consensus value of rendezvous/formation (SPEC item 10).
AVERAGES = ("sign_aware", "arithmetic")

_DEFAULT_INERTIA = (1.0, 1.0, 1.0)
#: Relative slack of the rigid-body test J_k <= J_i + J_j (a flat plate's equality
#: written in decimals).
INERTIA_RTOL = 1e-9


@dataclass(frozen=True, kw_only=True, eq=False)
class Thruster:
    """A thruster: body-frame unit ``direction`` (its plume), keep-out half angle (rad)."""

    direction: np.ndarray
    keep_out: float


@dataclass(frozen=True, kw_only=True, eq=False)
class Spacecraft:
    """One spacecraft.

    ``q0``/``goal``/``offset`` are unit quaternions (4,) scalar-last; ``position`` (3,) m is
    the origin of its frame F_SC^I; ``w0`` (3,) rad/s; ``inertia`` (3,) kg m²; ``cameras``
    (c, 3) body unit vectors; ``max_rate`` (rad/s) and ``max_torque`` (N m) per-axis
    bounds; ``avoid_cameras`` / ``avoid_attitudes`` pairs (index of another spacecraft,
    angle in rad).
    """

    name: str
    q0: np.ndarray
    goal: np.ndarray | None
    offset: np.ndarray
    position: np.ndarray
    w0: np.ndarray
    inertia: np.ndarray
    sphere_radius: float
    cameras: np.ndarray
    thrusters: tuple[Thruster, ...]
    max_rate: float
    max_torque: float
    avoid_cameras: tuple[tuple[int, float], ...] = ()
    avoid_attitudes: tuple[tuple[int, float], ...] = ()


@dataclass(frozen=True, kw_only=True, eq=False)
class ConeSpec:
    """One keep-out constraint: camera ``camera`` of spacecraft ``i`` against a source.

    ``kind`` is ``"plume"`` (thruster ``source`` of spacecraft ``j``, through the
    ray-sphere intersection of 4.4.3), ``"camera"`` (camera ``source`` of spacecraft
    ``j``, same frame), ``"inertial"`` (fixed unit ``vector``) or ``"attitude"`` (the
    rotation angle between the attitudes of ``i`` and ``j``, 4.5.2; ``camera`` unused).
    ``angle`` in rad.
    """

    kind: str
    i: int
    camera: int
    angle: float
    j: int = -1
    source: int = -1
    vector: np.ndarray | None = None


@dataclass(frozen=True, kw_only=True, eq=False)
class AttitudesProblem(Problem):
    """Spacecraft attitudes with consensus and keep-out cones (thesis chapter 4).

    Attributes
    ----------
    spacecraft
        The team, in graph order.
    graph
        Communication graph (all-zero adjacency for protocol ``independent``).
    protocol, average
        Keys of :data:`PROTOCOLS` and :data:`AVERAGES`.
    gain
        Consensus gain (1/s) multiplying the Laplacian and set-point terms.
    dt
        Step, seconds. ``max_steps`` bounds the run.
    max_rate, max_torque
        Team defaults of the per-axis bounds ``|w_j| <= max_rate`` (rad/s),
        ``|τ_j| <= max_torque`` (N m); each spacecraft may override them
        (:attr:`rate_limits`, :attr:`torque_limits`).
    goal_tolerance
        Rotation angle to its target within which a spacecraft has arrived, rad.
    cones
        Every keep-out constraint (:class:`ConeSpec`), derived from the spacecraft.
    """

    state: ClassVar[StateKind] = QUATERNIONS

    spacecraft: tuple[Spacecraft, ...]
    graph: GraphSpec
    protocol: str = "rendezvous"
    average: str = "sign_aware"
    gain: float = 1.0
    dt: float = 0.1
    max_steps: int = 600
    max_rate: float = 0.5
    max_torque: float = 0.5
    goal_tolerance: float = float(np.radians(1.0))
    cones: tuple[ConeSpec, ...] = ()

    @property
    def n(self) -> int:
        """Number of spacecraft."""
        return len(self.spacecraft)

    @property
    def q0(self) -> np.ndarray:
        """Initial attitudes, shape (n, 4), scalar-last."""
        return np.array([s.q0 for s in self.spacecraft])

    @property
    def w0(self) -> np.ndarray:
        """Initial body rates, shape (n, 3), rad/s."""
        return np.array([s.w0 for s in self.spacecraft])

    @property
    def offsets(self) -> np.ndarray:
        """q_off, shape (n, 4) (identity where the file gives none)."""
        return np.array([s.offset for s in self.spacecraft])

    @property
    def goals(self) -> np.ndarray | None:
        """Desired final attitudes (n, 4), or None when some spacecraft has none."""
        if any(s.goal is None for s in self.spacecraft):
            return None
        return np.array([s.goal for s in self.spacecraft])

    @property
    def positions(self) -> np.ndarray:
        """Frame origins, shape (n, 3), metres."""
        return np.array([s.position for s in self.spacecraft])

    @property
    def inertias(self) -> np.ndarray:
        """Principal inertias, shape (n, 3), kg m²."""
        return np.array([s.inertia for s in self.spacecraft])

    @property
    def rate_limits(self) -> np.ndarray:
        """Per-axis rate bounds, shape (n,), rad/s."""
        return np.array([s.max_rate for s in self.spacecraft])

    @property
    def torque_limits(self) -> np.ndarray:
        """Per-axis torque bounds, shape (n,), N m."""
        return np.array([s.max_torque for s in self.spacecraft])

    def targets(self) -> np.ndarray:
        """Where the protocol must bring the team, shape (n, 4) (see :data:`PROTOCOLS`).

        rendezvous/formation: ``q_off^i ⊗ m`` with ``m`` the chosen average of
        ``q0^i ⊖ q_off^i``; leader_follower: ``q_off^i ⊗ (goal ⊖ q_off)`` of the leader;
        leaderless/independent: the goals.
        """
        off = self.offsets
        if self.protocol in ("rendezvous", "formation"):
            p0 = np.array([qt.difference(s.q0, s.offset) for s in self.spacecraft])
            m = qt.arithmetic_mean(p0) if self.average == "arithmetic" else \
                qt.sign_aware_mean(p0)
            return np.array([qt.multiply(o, m) for o in off])
        if self.protocol == "leader_follower":
            lead = self.leader
            c = qt.difference(self.spacecraft[lead].goal, off[lead])
            return np.array([qt.multiply(o, c) for o in off])
        return np.array(self.goals)

    @property
    def leader(self) -> int:
        """Index of the spacecraft that uses nobody's state (leader_follower only)."""
        rows = np.flatnonzero(self.graph.adjacency.sum(axis=1) == 0)
        return int(rows[0]) if rows.size else 0


def _quat(r: Reader, key: str, order: str, default: Any = None) -> np.ndarray | None:
    if not r.has(key):
        return default
    return r.quaternion(key, order=order)


def _cameras(r: Reader, default: np.ndarray) -> np.ndarray:
    if not r.has("cameras"):
        return default
    raw = r.raw("cameras")
    if not isinstance(raw, list):
        raise r.error("cameras", "must be a list of body-frame unit vectors",
                      fix="write cameras = [[1, 0, 0]]")
    if not raw:
        return np.zeros((0, 3))
    m = r.matrix("cameras", 3)
    norms = np.linalg.norm(m, axis=1)
    if np.any(np.abs(norms - 1) > 1e-3):
        raise r.error("cameras", f"row norms {np.round(norms, 4).tolist()} are not 1",
                      fix="give unit vectors")
    return frozen_array(m / norms[:, None])


def _spacecraft(r: Reader, order: str, team: dict[str, Any]
                ) -> tuple[Spacecraft, list[tuple[str, str, float]]]:
    name = r.str("name")
    q0 = r.quaternion("q0", order=order)
    thrusters = []
    for t in r.tables("thrusters"):
        thrusters.append(Thruster(direction=t.unit_vector("direction"),
                                  keep_out=t.float("keep_out", unit="angle", positive=True)))
        t.finish()
    avoid = []
    for kind in ("avoid_cameras", "avoid_attitudes"):
        for a in r.tables(kind):
            avoid.append((kind, a.str("spacecraft"), a.float("angle", unit="angle",
                                                              positive=True)))
            a.finish()
    inertia = r.vector("inertia", 3, team["inertia"])
    if np.any(np.asarray(inertia) <= 0):
        raise r.error("inertia", "must be three positive principal moments (kg m^2)")
    J = np.asarray(inertia, float)
    if np.any(J > (J.sum() - J) * (1.0 + INERTIA_RTOL)):
        raise r.error("inertia", f"{J.tolist()} is no rigid body's: each principal moment "
                      "is at most the sum of the other two (J1 + J2 >= J3; equality is a "
                      "flat plate), e.g. [1.2, 1.0, 0.8]")
    sc = Spacecraft(
        name=name, q0=q0, goal=_quat(r, "goal", order),
        offset=_quat(r, "offset", order, frozen_array(qt.IDENTITY)),
        position=r.vector("position", 3, frozen_array(np.zeros(3)), unit="length"),
        w0=r.vector("w0", 3, frozen_array(np.zeros(3)), unit="angle"),
        inertia=frozen_array(inertia),
        sphere_radius=r.float("sphere_radius", team["sphere_radius"], unit="length",
                              positive=True),
        cameras=_cameras(r, team["cameras"]), thrusters=tuple(thrusters),
        max_rate=r.float("max_rate", team["max_rate"], unit="angle", positive=True),
        max_torque=r.float("max_torque", team["max_torque"], positive=True),
    )
    r.finish()
    return sc, avoid


def _cones(team: tuple[Spacecraft, ...], keep_out: list[tuple[np.ndarray, float]]
           ) -> tuple[ConeSpec, ...]:
    out = []
    for i, s in enumerate(team):
        for c in range(len(s.cameras)):
            for j, o in enumerate(team):
                if j != i:
                    out += [ConeSpec(kind="plume", i=i, camera=c, j=j, source=k,
                                     angle=t.keep_out) for k, t in enumerate(o.thrusters)]
            for j, ang in s.avoid_cameras:
                out += [ConeSpec(kind="camera", i=i, camera=c, j=j, source=k, angle=ang)
                        for k in range(len(team[j].cameras))]
            out += [ConeSpec(kind="inertial", i=i, camera=c, vector=v, angle=ang)
                    for v, ang in keep_out]
        out += [ConeSpec(kind="attitude", i=i, camera=-1, j=j, angle=ang)
                for j, ang in s.avoid_attitudes]
    return tuple(out)


def parse(r: Reader, common: dict[str, Any]) -> AttitudesProblem:
    """Parse a ``family = "attitudes"`` file (see the module docstring)."""
    order = r.str("quaternion_order", "xyzw", choices=["xyzw", "wxyz"])
    t = r.table("team")
    team = {
        "inertia": t.vector("inertia", 3, frozen_array(_DEFAULT_INERTIA)),
        "sphere_radius": t.float("sphere_radius", 1.0, unit="length", positive=True),
        "cameras": _cameras(t, frozen_array(np.zeros((0, 3)))),
        "max_rate": t.float("max_rate", 0.5, unit="angle", positive=True),
        "max_torque": t.float("max_torque", 0.5, positive=True),
    }
    t.finish()
    tables = r.tables("spacecraft", required=True, min_count=1)
    names = [s.raw("name", f"sc{i}") for i, s in enumerate(tables)]
    if len(set(map(str, names))) != len(names):
        raise r.error("spacecraft", "two spacecraft have the same name",
                      fix="give unique names")
    team_list, avoids = [], []
    for s in tables:
        sc, av = _spacecraft(s, order, team)
        team_list.append(sc)
        avoids.append(av)
    fixed = []
    for i, (sc, av) in enumerate(zip(team_list, avoids, strict=True)):
        pairs: dict[str, list[tuple[int, float]]] = {"avoid_cameras": [],
                                                      "avoid_attitudes": []}
        for kind, name, ang in av:
            if name not in names or names.index(name) == i:
                raise r.error(f"spacecraft[{i}].{kind}", f"names '{name}', which is "
                              "not another spacecraft", fix="use another spacecraft's name")
            if kind == "avoid_cameras" and not len(sc.cameras):
                raise r.error(f"spacecraft[{i}].{kind}", "this spacecraft has no camera",
                              fix="give it cameras = [[1, 0, 0]]")
            pairs[kind].append((names.index(name), ang))
        fixed.append(Spacecraft(**{**sc.__dict__, **{k: tuple(v) for k, v in pairs.items()}}))
    spacecraft = tuple(fixed)
    keep = []
    for k in r.tables("keep_out"):
        keep.append((k.unit_vector("vector"), k.float("angle", unit="angle", positive=True)))
        k.finish()

    c = r.table("consensus")
    protocol = c.str("protocol", "rendezvous", choices=list(PROTOCOLS))
    fields = dict(
        protocol=protocol,
        average=c.str("average", "sign_aware", choices=list(AVERAGES)),
        gain=c.float("gain", 1.0, positive=True),
        dt=c.float("dt", 0.1, unit="time", positive=True),
        max_steps=c.int("max_steps", 600, min=1),
        goal_tolerance=c.float("goal_tolerance", float(np.radians(1.0)), unit="angle",
                               positive=True),
    )
    c.finish()
    n = len(spacecraft)
    if protocol == "independent" and not r.has("graph"):
        graph = GraphSpec(adjacency=frozen_array(np.zeros((n, n))), topology=None)
    else:
        graph = parse_graph(r, names)
    needs_goal = {"independent": range(n), "leaderless": range(n)}.get(protocol, ())
    for i in needs_goal:
        if spacecraft[i].goal is None:
            raise r.error(f"spacecraft[{i}].goal", f"is required by protocol '{protocol}'",
                          fix="give goal = [x, y, z, w]")
    network = parse_network(r, [s.name for s in spacecraft], graph.adjacency, fields["dt"])
    problem = AttitudesProblem(**common, spacecraft=spacecraft, graph=graph,
                               max_rate=team["max_rate"], max_torque=team["max_torque"],
                               cones=_cones(spacecraft, keep), network=network, **fields)
    _check_protocol(r, problem)
    check_cones(r, problem)
    return problem


def _check_protocol(r: Reader, p: AttitudesProblem) -> None:
    if p.protocol == "leader_follower":
        roots = np.flatnonzero(p.graph.adjacency.sum(axis=1) == 0)
        if roots.size != 1 or p.spacecraft[int(roots[0])].goal is None:
            raise r.error("graph", "leader_follower needs exactly one spacecraft that uses "
                          "nobody's state (the leader), and the leader needs a goal",
                          fix="make the graph a tree rooted at the leader; give it a goal")
    if p.protocol == "leaderless":
        c = [qt.difference(s.goal, s.offset) for s in p.spacecraft]
        if max(qt.angle_between(c[0], x) for x in c) > 1e-3:
            raise r.error("spacecraft", "goal ⊖ offset differs between spacecraft, so the "
                          "leaderless protocol cannot settle at every goal (SPEC item 8)",
                          fix="make goal = offset ⊗ (common attitude) for every spacecraft")
    if p.protocol == "formation" and all(
            qt.angle_between(s.offset, qt.IDENTITY) < 1e-12 for s in p.spacecraft):
        raise r.error("consensus.protocol", "'formation' needs offsets",
                      fix="give the spacecraft offset quaternions, or use 'rendezvous'")


from trajopt.families.attitudes.teams import GENERATORS  # noqa: E402,F401  ([generate] kinds)


class AttitudesFamily(Family):
    """The ``attitudes`` family: states ``q`` (n, 4), unit quaternions scalar-last."""

    name = "attitudes"
    problem_type = AttitudesProblem
    generators = GENERATORS
    max_agents = 100

    def parse(self, reader: Reader, common: dict[str, Any]) -> AttitudesProblem:
        """See :func:`parse`."""
        return parse(reader, common)

    def initial_state(self, problem: AttitudesProblem) -> InitialState:
        """The initial attitudes ``q0``; spacecraft have no radii (keep-out is by cones)."""
        return InitialState(np.asarray(problem.q0), self.state.key, None, None)

    def state_floats(self, problem: AttitudesProblem) -> int:
        """q, w and torques."""
        return 10


FAMILY = register(AttitudesFamily())
