"""Apply an attitude plan's torques to free rigid bodies in MuJoCo (optional extra ``[sim]``).

The attitudes family's planners (relax, NLP) return, per spacecraft, the attitude q(k),
the body rate w(k) and the body torque tau(k) held from t(k) to t(k+1) (``arrays["tau"]``).
Here each spacecraft is a MuJoCo free body with the problem's principal inertia J_i at its
position, gravity off and contacts off (the spacecraft are metres to kilometres apart; the
plan keeps cameras out of plumes, not bodies apart), starting at q(0), w(0). Three motors
per body apply tau(k) about the body axes (site transmissions, so the torque stays in the
body frame within a step), and MuJoCo integrates the rigid bodies with RK4 at a step no
larger than :data:`MAX_PHYSICS_DT` that divides each plan interval. The engine's
attitudes at the plan's times are the flight; how far they drift from the plan's is the
planner's own model error (the relax planner's Euler step (4.3.1)-(4.3.3), the NLP's
collocation).

Conventions: q scalar-last, body to inertial (Hamilton; :mod:`trajopt.maths.quaternion`),
the same map as MuJoCo's scalar-first ``qpos``; body rates in the body frame, as MuJoCo's
free-joint angular velocity.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from trajopt.core import deadline
from trajopt.core.errors import ProblemError, SolverError
from trajopt.models.result import Result
from trajopt.tracking.mujoco_sim import require

#: Largest physics step of a spacecraft flight, seconds.
MAX_PHYSICS_DT = 0.01
#: Plan intervals shorter than this (s) are skipped (repeated time stamps).
_MIN_INTERVAL = 1e-12


@dataclass
class BodiesFlight:
    """Free bodies flown through a torque plan, at the plan's K times ``t`` (s).

    ``q`` (K, n, 4) scalar-last; ``w`` (K, n, 3) body rates rad/s; ``momentum`` (K, n, 3)
    world-frame angular momentum R J w, N m s; ``physics_steps``; ``sim_wall_s`` s.
    """

    t: np.ndarray
    q: np.ndarray
    w: np.ndarray
    momentum: np.ndarray
    physics_steps: int
    sim_wall_s: float

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        span = float(self.t[-1] - self.t[0])
        return span / self.sim_wall_s if self.sim_wall_s > 0 else math.inf


def _v(a: np.ndarray) -> str:
    return " ".join(f"{float(c):.12g}" for c in np.ravel(a))


def model_xml(inertias: np.ndarray, positions: np.ndarray) -> str:
    """MJCF of n free bodies with principal inertias (n, 3) kg m^2 at ``positions`` (n, 3)
    m, no gravity, no contacts, RK4, and three body-axis torque motors each."""
    bodies, motors = [], []
    for i, (J, p) in enumerate(zip(inertias, positions, strict=True)):
        mass = float(np.max(J))  # any positive mass: no force acts on the centre
        bodies.append(f'<body name="sc{i}" pos="{_v(p)}"><freejoint/>'
                      f'<inertial pos="0 0 0" mass="{mass:.12g}" diaginertia="{_v(J)}"/>'
                      f'<site name="s{i}"/></body>')
        for axis in range(3):
            gear = np.zeros(6)
            gear[3 + axis] = 1.0
            motors.append(f'<motor site="s{i}" gear="{_v(gear)}"/>')
    return ('<mujoco model="spacecraft"><option gravity="0 0 0" integrator="RK4">'
            '<flag contact="disable"/></option>'
            f'<worldbody>{"".join(bodies)}</worldbody><actuator>{"".join(motors)}'
            "</actuator></mujoco>")


def fly_torques(t: np.ndarray, q0: np.ndarray, w0: np.ndarray, tau: np.ndarray,
                inertias: np.ndarray, positions: np.ndarray | None = None,
                max_physics_dt: float = MAX_PHYSICS_DT) -> BodiesFlight:
    """Integrate n free bodies through the torque plan.

    Parameters
    ----------
    t
        Plan times (K,), seconds, nondecreasing.
    q0, w0
        Initial attitudes (n, 4) scalar-last and body rates (n, 3) rad/s.
    tau
        Body torques (K, n, 3) or (K-1, n, 3), N m; ``tau[k]`` acts from t[k] to t[k+1].
    inertias
        Principal inertias (n, 3), kg m^2.
    positions
        Body centres (n, 3), metres (default: on the x axis, 1 m apart).
    max_physics_dt
        Largest physics step, seconds.
    """
    mujoco = require()
    t = np.asarray(t, float)
    n = len(q0)
    pos = np.c_[np.arange(n, dtype=float), np.zeros((n, 2))] if positions is None \
        else np.asarray(positions, float)
    m = mujoco.MjModel.from_xml_string(model_xml(np.asarray(inertias, float), pos))
    d = mujoco.MjData(m)
    qpos, qvel = d.qpos.reshape(n, 7), d.qvel.reshape(n, 6)
    qpos[:, 3:] = np.asarray(q0, float)[:, [3, 0, 1, 2]]
    qvel[:, 3:] = np.asarray(w0, float)
    mujoco.mj_forward(m, d)
    K = len(t)
    q, w, L = np.empty((K, n, 4)), np.empty((K, n, 3)), np.empty((K, n, 3))
    J = np.asarray(inertias, float)
    steps = 0
    t0 = time.perf_counter()
    for k in range(K):
        q[k] = qpos[:, [4, 5, 6, 3]]
        w[k] = qvel[:, 3:]
        R = d.xmat[1:n + 1].reshape(n, 3, 3)
        L[k] = (R @ (J * w[k])[:, :, None])[:, :, 0]
        if k == K - 1:
            break
        span = t[k + 1] - t[k]
        if span < _MIN_INTERVAL:
            continue
        deadline.check()
        sub = max(1, math.ceil(span / max_physics_dt - 1e-9))
        m.opt.timestep = span / sub
        d.ctrl[:] = np.asarray(tau[k], float).ravel()
        for _ in range(sub):
            mujoco.mj_step(m, d)
        steps += sub
    return BodiesFlight(t=t, q=q, w=w, momentum=L, physics_steps=steps,
                        sim_wall_s=time.perf_counter() - t0)


#: Relative slack of the rigid-body triangle inequality (MuJoCo's own test is exact).
_TRIANGLE_SLACK = 1e-12


def check_inertias(p: object) -> None:
    """A :class:`ProblemError` naming the spacecraft whose principal inertias break the
    triangle inequality J_a + J_b >= J_c that every rigid body's moments satisfy (the
    loader accepts them; a free body in MuJoCo cannot have them)."""
    for i, J in enumerate(np.asarray(p.inertias, float)):
        a, b, c = np.sort(J)
        if a + b < c * (1 - _TRIANGLE_SLACK):
            raise ProblemError(
                f"inertia {J.tolist()} of '{p.spacecraft[i].name}' is no rigid body's: its "
                f"two smaller moments sum to {a + b:g} < {c:g}, so MuJoCo cannot fly it",
                file=getattr(p, "source", None), field=f"spacecraft[{i}].inertia",
                fix="give principal moments with J1 + J2 >= J3 for every ordering")


def fly_plan(plan: Result) -> Result:
    """An attitude plan's torques flown on free bodies (the problem's inertias, positions,
    q0 and w0): an unjudged :class:`Result` of method ``<plan method>-mujoco`` whose ``q``
    is the flown attitudes at the plan's times, ``arrays`` the flown ``w``, the plan's
    ``tau``, ``q_plan`` and ``w_plan``, ``parts["plan"]`` the plan, and ``stats["engine"]
    = "mujoco"`` (the attitudes judge then adds the drift fields)."""
    p = plan.problem
    tau = plan.arrays.get("tau")
    if plan.q is None or tau is None:
        raise SolverError(f"the '{plan.method}' plan of {p.name} holds no torques to fly "
                          "(arrays['tau'])")
    check_inertias(p)
    t0 = time.perf_counter()
    flight = fly_torques(plan.t, plan.q[0], np.asarray(p.w0, float), np.asarray(tau, float),
                         np.asarray(p.inertias, float), np.asarray(p.positions, float))
    stats = {"steps": len(plan.t) - 1, "engine": "mujoco", "plan_method": plan.method,
             "sim_real_time_factor": flight.real_time_factor,
             "sim_physics_steps": flight.physics_steps, "sim_wall_s": flight.sim_wall_s}
    return Result(problem=p, method=f"{plan.method}-mujoco", outcome=plan.outcome,
                  t=np.asarray(plan.t, float), q=flight.q, targets=plan.targets,
                  solve_wall_s=plan.solve_wall_s + time.perf_counter() - t0, stats=stats,
                  message=plan.message, parts={"plan": plan},
                  arrays={"w": flight.w, "tau": np.asarray(tau, float),
                          "q_plan": np.asarray(plan.q, float),
                          "w_plan": np.asarray(plan.arrays.get("w", flight.w), float)})
