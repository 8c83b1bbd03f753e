"""The inner loop of a quadrotor: a geometric attitude controller on SO(3) and the mixer.

The outer loop (the thesis's position PID, :class:`trajopt.tracking.tracker.PIDLoop`)
asks for an acceleration ``u`` (m/s^2, world frame, z up); the inner loop makes it, after
Lee, Leok and McClamroch, "Geometric tracking control of a quadrotor UAV on SE(3)"
(IEEE CDC 2010), eqs. (15)-(16), with the desired angular velocity taken as zero::

    a_d = u + g e3                          (desired acceleration plus gravity)
    f   = m a_d . R e3                      (collective thrust along body z, N)
    b3d = a_d / |a_d|,  b2d = b3d x b1c / |b3d x b1c|,  b1d = b2d x b3d,  R_d = [b1d b2d b3d]
    e_R = vee(R_d^T R - R^T R_d) / 2,       e_W = W           (W: body rates, rad/s)
    M   = -k_R e_R - k_W e_W + W x J W      (body torques, N m)

with b1c the heading (yaw 0: world x) and per-axis gains k_R = J w_a^2, k_W = 2 zeta J w_a
(w_a: :attr:`trajopt.tracking.airframes.Airframe.attitude_frequency`), so each axis of the
linearised attitude loop is theta'' = w_a^2 (theta_d - theta) - 2 zeta w_a theta'.

The mixer inverts the airframe's allocation (thrust and torques from the four rotor
thrusts) and clips every rotor to [0, max_rotor_thrust]; the motors then follow their
commands with a first-order lag, integrated exactly over a physics step.

Linearised about hover (small angles, thrust m g) the whole cascade from ``u`` to the
horizontal position is :func:`lateral_transfer`: x'' = g theta, and theta follows
theta_d = u / g through the attitude loop whose torques lag by tau, so
X(s) / U(s) = w_a^2 / (s^2 (tau s^3 + s^2 + 2 zeta w_a s + w_a^2)).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from trajopt.tracking.airframes import ATTITUDE_DAMPING, GRAVITY, Airframe

#: Below this |a_d| (m/s^2) the thrust direction is undefined: keep body z up.
_MIN_ACCEL = 1e-9
#: A rotor command this far (N) beyond its range counts as saturated.
SATURATION_TOL = 1e-12


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (n, 3) arrays (``numpy.cross`` without its axis
    handling, which dominates at the inner loop's rate)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


@lru_cache(maxsize=16)
def _allocation(frame: Airframe) -> tuple[np.ndarray, np.ndarray]:
    A = frame.allocation()
    return A, np.linalg.inv(A)


def vee(m: np.ndarray) -> np.ndarray:
    """The vector (..., 3) of skew-symmetric matrices (..., 3, 3)."""
    return np.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], axis=-1)


def desired_rotation(a_des: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """R_d (n, 3, 3) whose z axis is along ``a_des`` (n, 3) with heading ``yaw`` (rad)."""
    norm = np.linalg.norm(a_des, axis=-1, keepdims=True)
    b3 = np.where(norm > _MIN_ACCEL, a_des / np.maximum(norm, _MIN_ACCEL), [0.0, 0.0, 1.0])
    b1c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    b2 = cross(b3, np.broadcast_to(b1c, b3.shape))
    b2 /= np.linalg.norm(b2, axis=-1, keepdims=True)
    b1 = cross(b2, b3)
    return np.stack([b1, b2, b3], axis=-1)


def attitude_control(a_des: np.ndarray, R: np.ndarray, w: np.ndarray, frame: Airframe,
                     yaw: float = 0.0, Rd: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Collective thrust (n,) N and body torques (n, 3) N m for desired accelerations.

    Parameters
    ----------
    a_des
        Desired acceleration including gravity compensation, u + g e3, (n, 3) m/s^2.
    R
        Body-to-world rotations, (n, 3, 3).
    w
        Body angular velocities, (n, 3) rad/s.
    frame
        The airframe (mass, inertia, gains).
    yaw
        Desired heading, radians.
    Rd
        :func:`desired_rotation` of ``a_des`` and ``yaw`` if already known (the inner loop
        holds one outer-loop command over several physics steps).
    """
    J = np.asarray(frame.inertia, float)
    wa = frame.attitude_frequency
    f = frame.mass * (a_des * R[:, :, 2]).sum(axis=1)
    Rd = desired_rotation(a_des, yaw) if Rd is None else Rd
    E = Rd.transpose(0, 2, 1) @ R
    e_R = 0.5 * vee(E - E.transpose(0, 2, 1))
    M = -J * wa ** 2 * e_R - 2 * ATTITUDE_DAMPING * wa * J * w + cross(w, J * w)
    return f, M


def mix(thrust: np.ndarray, torque: np.ndarray, frame: Airframe
        ) -> tuple[np.ndarray, np.ndarray]:
    """Rotor thrust commands (n, 4) N, clipped to [0, max], and where clipping changed one
    (n, 4) bool, from collective thrusts (n,) and torques (n, 3)."""
    inv = _allocation(frame)[1]
    raw = thrust[:, None] * inv[:, 0] + torque @ inv[:, 1:].T
    cmd = np.clip(raw, 0.0, frame.max_rotor_thrust)
    return cmd, np.abs(raw - cmd) > SATURATION_TOL


def motor_step(actual: np.ndarray, command: np.ndarray, h: float, frame: Airframe
               ) -> np.ndarray:
    """Rotor thrusts after ``h`` seconds of the first-order lag toward ``command``
    (exact for a command held over the step), N."""
    k = 1.0 - math.exp(-h / frame.motor_time_constant)
    return actual + k * (command - actual)


def body_wrench(rotor: np.ndarray, R: np.ndarray, frame: Airframe
                ) -> tuple[np.ndarray, np.ndarray]:
    """World-frame force (n, 3) N and torque (n, 3) N m of rotor thrusts (n, 4)."""
    ft = rotor @ _allocation(frame)[0].T  # (n, 4): thrust, body torques
    force = R[:, :, 2] * ft[:, :1]
    torque = (R @ ft[:, 1:, None])[:, :, 0]
    return force, torque


def lateral_transfer(frame: Airframe) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator (highest power first) of X(s) / U(s), the linearised
    cascade from the commanded horizontal acceleration to the position (module docstring)."""
    wa = frame.attitude_frequency
    tau = frame.motor_time_constant
    inner = np.array([tau, 1.0, 2 * ATTITUDE_DAMPING * wa, wa ** 2])
    return np.array([wa ** 2]), np.polymul(inner, [1.0, 0.0, 0.0])


__all__ = ["GRAVITY", "attitude_control", "body_wrench", "cross", "desired_rotation",
           "lateral_transfer", "mix", "motor_step", "vee"]
