"""Fly a team of quadrotors along a sampled reference in MuJoCo (optional extra ``[sim]``).

One MuJoCo model holds the whole team: a free rigid body per drone (the airframe's mass
and principal inertia, :mod:`trajopt.tracking.airframes`) whose collision geometry is a
sphere of the drone's physical radius r* (a point drone, r* = 0, collides with nothing),
and the problem's obstacles as static geoms (balls, boxes, convex polytopes; in 2D
extruded to vertical prisms, polygons split into triangles). Drone-drone and
drone-obstacle contacts are enabled, so a touch is found and resolved by the engine
itself; its contact list is the judge's.

Control, per drone:

* outer loop, every ``dt`` (the family's sample period): the thesis's position PID
  (:class:`trajopt.tracking.tracker.PIDLoop`, A.4.2, the family's gains, feed-forward of
  the reference acceleration and per-axis command limit) on the measured position (the
  file's noise and drop-outs), giving a desired acceleration ``u``; a 2D plan is flown at
  the thesis's altitude :data:`~trajopt.tracking.airframes.FLIGHT_ALTITUDE`, the same PID
  holding z;
* inner loop, every physics step: the geometric attitude controller and mixer of
  :mod:`trajopt.tracking.geometric` (rotor thrusts clipped to the airframe's limits), the
  first-order motor lag, and the rotors' wrench applied to the body (``xfrc_applied``).

The file's gusts (and downwash) are applied as external forces m g(t). MuJoCo integrates
the rigid bodies (semi-implicit Euler, ``physics_dt`` no larger than
:data:`MAX_PHYSICS_DT` and a whole fraction of ``dt``) and resolves the contacts.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trajopt.core import deadline
from trajopt.core.errors import SolverNotFound
from trajopt.tracking import geometric as geo
from trajopt.tracking.airframes import FLIGHT_ALTITUDE, GRAVITY, Airframe, hover_rotor_thrust
from trajopt.tracking.tracker import PID, Disturbances, PIDLoop, downwash, measurement_streams

#: Largest physics step, seconds (500 Hz): the inner loop runs every step.
MAX_PHYSICS_DT = 0.002
#: Half-height of a 2D obstacle's prism, metres: well above and below the flight altitude.
PRISM_HALF_HEIGHT = 2 * FLIGHT_ALTITUDE
#: Size of the geom of a point drone (r* = 0), metres: it collides with nothing.
POINT_GEOM_SIZE = 1e-3
#: The install hint of every "MuJoCo is missing" error.
INSTALL_HINT = "pip install -e '.[sim]' (MuJoCo from PyPI)"


def available() -> bool:
    """Whether the ``mujoco`` package imports."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return False
    return True


def require(field_name: str = "--sim") -> Any:
    """The ``mujoco`` module, or :class:`SolverNotFound` naming ``field_name``."""
    try:
        import mujoco
    except ImportError:
        raise SolverNotFound(f"the MuJoCo physics engine is not installed ({field_name} = "
                             f"mujoco asks for it); install it with {INSTALL_HINT}") from None
    return mujoco


@dataclass
class EngineFlight:
    """A team's flight in the engine, sampled at the outer loop's K times ``t`` (s).

    ``x``: body positions (K, n, 3) m; ``q``: attitudes (K, n, 4) scalar-last; ``v``:
    velocities (K, n, 3) m/s; ``y``: measurements (K, n, 3) m; ``dropped`` (K, n);
    ``u``: PID commands (K-1, n, 3) m/s^2, ``saturated`` where they hit the limit;
    ``gust`` (K-1, n, 3) m/s^2; ``rotor_thrust``: mean produced rotor thrust over each
    outer step (K-1, n, 4) N; ``rotor_saturation_fraction``: share of rotor commands the
    mixer clipped (over all physics steps and rotors); ``contacts``: each contact onset as
    (time s, body a, body b) with the engine's body names (``drone<i>`` or ``obstacle
    <name>``); ``contact_steps``: physics steps with any contact; ``physics_dt`` s;
    ``sim_wall_s``: wall time of the stepping loop, s.
    """

    t: np.ndarray
    x: np.ndarray
    q: np.ndarray
    v: np.ndarray
    y: np.ndarray
    dropped: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    gust: np.ndarray
    rotor_thrust: np.ndarray
    rotor_saturation_fraction: float
    physics_dt: float
    sim_wall_s: float
    contacts: list[tuple[float, str, str]] = field(default_factory=list)
    contact_steps: int = 0

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second of the stepping loop."""
        return float(self.t[-1]) / self.sim_wall_s if self.sim_wall_s > 0 else math.inf


def _v(a: Any) -> str:
    return " ".join(f"{float(c):.9g}" for c in np.ravel(a))


def _obstacle_xml(ob: Any, dim: int, k: int) -> tuple[list[str], list[str]]:
    """(asset lines, geom lines) of the ``k``-th obstacle (its pieces: one geom each)."""
    z = FLIGHT_ALTITUDE
    assets: list[str] = []
    geoms: list[str] = []
    if hasattr(ob, "radius") and hasattr(ob, "center"):  # ball / circle
        c = np.asarray(ob.center, float)
        if dim == 2:
            geoms.append(f'<geom type="cylinder" size="{ob.radius:.9g} {PRISM_HALF_HEIGHT}" '
                         f'pos="{_v(c)} {z}"/>')
        else:
            geoms.append(f'<geom type="sphere" size="{ob.radius:.9g}" pos="{_v(c)}"/>')
    elif hasattr(ob, "lo") and hasattr(ob, "hi"):  # axis-aligned box
        lo, hi = np.asarray(ob.lo, float), np.asarray(ob.hi, float)
        half, mid = (hi - lo) / 2, (hi + lo) / 2
        if dim == 2:
            half, mid = np.r_[half, PRISM_HALF_HEIGHT], np.r_[mid, z]
        geoms.append(f'<geom type="box" size="{_v(half)}" pos="{_v(mid)}"/>')
    else:  # polygon (2D, maybe non-convex) or convex polytope
        verts = np.asarray(ob.vertices, float)
        pieces = [verts]
        if verts.shape[1] == 2 and type(ob).__name__ == "PolygonObstacle":
            import shapely

            tris = shapely.constrained_delaunay_triangles(shapely.Polygon(verts))
            pieces = [np.asarray(g.exterior.coords)[:3] for g in shapely.get_parts(tris)]
        for j, piece in enumerate(pieces):
            if piece.shape[1] == 2:
                piece = np.vstack([np.c_[piece, np.full(len(piece), z - PRISM_HALF_HEIGHT)],
                                   np.c_[piece, np.full(len(piece), z + PRISM_HALF_HEIGHT)]])
            mesh = f"mesh_{k}_{j}"
            assets.append(f'<mesh name="{mesh}" vertex="{_v(piece)}"/>')
            geoms.append(f'<geom type="mesh" mesh="{mesh}"/>')
    return assets, geoms


def model_xml(starts: np.ndarray, radii: np.ndarray, obstacles: tuple, dim: int,
              frame: Airframe, physics_dt: float, *, gravity: bool = True) -> str:
    """The MJCF of a team at ``starts`` (n, 3) m with collision radii (n,) m among
    ``obstacles`` (the problem's, in ``dim`` dimensions)."""
    J = _v(frame.inertia)
    bodies = [
        f'<body name="drone{i}" pos="{_v(s)}"><freejoint/>'
        f'<inertial pos="0 0 0" mass="{frame.mass:.9g}" diaginertia="{J}"/>'
        + (f'<geom name="hull{i}" type="sphere" size="{float(r):.9g}"/>' if r > 0 else
           f'<geom name="hull{i}" type="sphere" size="{POINT_GEOM_SIZE}" contype="0" '
           'conaffinity="0"/>') + '</body>'
        for i, (s, r) in enumerate(zip(starts, radii, strict=True))]
    assets: list[str] = []
    for k, ob in enumerate(obstacles):
        a, g = _obstacle_xml(ob, dim, k)
        assets += a
        name = f"obstacle {getattr(ob, 'name', k)}"
        bodies.append(f'<body name="{name}">{"".join(g)}</body>')
    grav = f"0 0 {-GRAVITY}" if gravity else "0 0 0"
    return (f'<mujoco model="team"><option timestep="{physics_dt:.12g}" gravity="{grav}"/>'
            f'<asset>{"".join(assets)}</asset><worldbody>{"".join(bodies)}</worldbody>'
            "</mujoco>")


def _contact_pairs(m: Any, d: Any) -> set[tuple[int, int]]:
    """Body index pairs (sorted) in contact now."""
    out = set()
    for c in d.contact[: d.ncon]:
        a, b = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        out.add((min(a, b), max(a, b)))
    return out


def fly(x_ref: np.ndarray, dt: float, pid: PID, frame: Airframe, radii: np.ndarray, *,
        obstacles: tuple = (), disturbances: Disturbances | None = None,
        a_ref: np.ndarray | None = None, max_physics_dt: float = MAX_PHYSICS_DT
        ) -> EngineFlight:
    """Fly the team along the reference ``x_ref`` (K, n, d) metres sampled every ``dt``
    seconds (d = 2: at :data:`FLIGHT_ALTITUDE`), starting at rest in hover at
    ``x_ref[0]``.

    Parameters
    ----------
    x_ref
        Reference positions, (K, n, d), metres.
    dt
        Outer-loop (PID) period, seconds.
    pid
        The position PID (gains per axis of d; a 2D plan's altitude loop uses the x gains).
    frame
        The airframe of every drone.
    radii
        Collision radius r* of each drone (n,), metres.
    obstacles
        The problem's static obstacles.
    disturbances
        Measurement noise, drop-outs, gusts (as forces) and seed.
    a_ref
        Reference accelerations (K, n, d) m/s^2, the PID's feed-forward.
    max_physics_dt
        Largest physics step, seconds.

    Returns
    -------
    EngineFlight
    """
    mujoco = require()
    xr = np.asarray(x_ref, float)
    K, n, d = xr.shape
    dist = disturbances or Disturbances()
    ref3 = xr if d == 3 else np.concatenate([xr, np.full((K, n, 1), FLIGHT_ALTITUDE)], -1)
    ff = np.zeros((K, n, 3))
    if pid.feedforward and a_ref is not None:
        ff[..., :d] = np.asarray(a_ref, float)
    gains = {k: np.broadcast_to(np.asarray(getattr(pid, k), float), (d,))
             for k in ("kp", "ki", "kd", "command_limit")}
    if d == 2:
        gains = {k: np.r_[v, v[:1]] for k, v in gains.items()}
    from dataclasses import replace

    loop = PIDLoop(replace(pid, **gains), dt, n, 3)
    sub = max(1, math.ceil(dt / max_physics_dt - 1e-9))
    h = dt / sub
    m = mujoco.MjModel.from_xml_string(model_xml(ref3[0], np.asarray(radii, float),
                                                 tuple(obstacles), d, frame, h))
    data = mujoco.MjData(m)
    ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"drone{i}")
                    for i in range(n)])
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or "world"
             for b in range(m.nbody)]
    mujoco.mj_forward(m, data)
    noise, white, dropped = measurement_streams(dist, K, n, 3)
    rho = math.exp(-dt / dist.gust_tau)
    g = dist.gust_std * white[0]
    x = np.empty((K, n, 3))
    q = np.empty((K, n, 4))
    v = np.empty((K, n, 3))
    y = np.empty((K, n, 3))
    u = np.zeros((max(K - 1, 0), n, 3))
    sat = np.zeros(u.shape, bool)
    gust = np.zeros(u.shape)
    thrust = np.zeros((max(K - 1, 0), n, 4))
    rotor = np.full((n, 4), hover_rotor_thrust(frame))
    clipped = 0
    contacts: list[tuple[float, str, str]] = []
    touching: set[tuple[int, int]] = set()
    contact_steps = 0
    qpos = data.qpos.reshape(n, 7) if m.nq == 7 * n else None
    qvel = data.qvel.reshape(n, 6) if m.nv == 6 * n else None
    if qpos is None or qvel is None:
        raise RuntimeError("the engine model holds other joints than the drones'")
    t0 = time.perf_counter()
    for k in range(K):
        if k % 64 == 0:
            deadline.check()
        x[k] = qpos[:, :3]
        q[k] = qpos[:, [4, 5, 6, 3]]  # MuJoCo's w, x, y, z -> scalar-last
        v[k] = qvel[:, :3]
        meas = x[k] + noise[k]
        y[k] = np.where(dropped[k][:, None], y[k - 1], meas) if k else meas
        if k == K - 1:
            break
        u[k], sat[k] = loop.command(ref3[k] - y[k], ff[k])
        gust[k] = g + downwash(x[k], dist)
        a_des = u[k] + np.array([0.0, 0.0, GRAVITY])
        Rd = geo.desired_rotation(a_des)
        push = frame.mass * gust[k]
        for _ in range(sub):
            R = data.xmat[ids].reshape(n, 3, 3)
            f, M = geo.attitude_control(a_des, R, qvel[:, 3:], frame, Rd=Rd)
            cmd, over = geo.mix(f, M, frame)
            clipped += int(over.sum())
            rotor = geo.motor_step(rotor, cmd, h, frame)
            thrust[k] += rotor / sub
            force, torque = geo.body_wrench(rotor, R, frame)
            data.xfrc_applied[ids, :3] = force + push
            data.xfrc_applied[ids, 3:] = torque
            mujoco.mj_step(m, data)
            if data.ncon:
                contact_steps += 1
                now = _contact_pairs(m, data)
                for a, b in sorted(now - touching):
                    contacts.append((float(data.time), names[a], names[b]))
                touching = now
            else:
                touching = set()
        g = rho * g + dist.gust_std * math.sqrt(1 - rho * rho) * white[k + 1]
    wall = time.perf_counter() - t0
    steps = max(K - 1, 0) * sub
    return EngineFlight(
        t=np.arange(K) * dt, x=x, q=q, v=v, y=y, dropped=dropped, u=u, saturated=sat,
        gust=gust, rotor_thrust=thrust,
        rotor_saturation_fraction=clipped / (4 * n * steps) if steps else 0.0,
        physics_dt=h, sim_wall_s=wall, contacts=contacts, contact_steps=contact_steps)
