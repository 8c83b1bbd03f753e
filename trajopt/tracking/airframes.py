"""Quadrotor airframes for the physics-engine flights (:mod:`trajopt.tracking.mujoco_sim`).

An :class:`Airframe` is the rigid body and its four rotors: mass, principal inertia, arm
length (centre to rotor axis), the largest thrust one rotor makes, the time constant of
the first-order motor lag, and the yaw moment a rotor makes per newton of thrust. The
rotors sit in an "X" at 45, 135, 225 and 315 degrees from the body x axis (forward); body
axes are x forward, y left, z up. After thesis A.4.1, the front-right and rear-left rotors
spin counter-clockwise seen from above (their reaction yaws the body clockwise, -z) and
the front-left and rear-right clockwise (+z).

Two sets, each with its provenance (docs/mujoco.md, "Airframes", has the references):

``ardrone2``
    Parrot AR.Drone 2.0, the thesis's platform (appendix A). From the thesis: the 30 Hz
    command and navdata rate (A.5.2.1, the tracking family's default ``sim.dt``), the
    660 mm hull diameter and the 1 m/s command limit (A.6), the 500 mm flight altitude
    (A.5.2.2, :data:`FLIGHT_ALTITUDE`). The thesis prints no mass or inertia: the mass is
    Parrot's published 420 g with the indoor hull; the inertia and arm length are those of
    Li (2014), a grey-box identification of the AR.Drone 2.0 (quoted, not re-measured
    here); thrust-to-weight 2 and a 50 ms motor lag are *assumed* (no published figure
    was found for either).
``crazyflie21``
    Bitcraze Crazyflie 2.1: 27 g (Bitcraze datasheet), arm 46 mm (92 mm motor-to-motor),
    inertia, full-throttle rotor thrust and yaw moment per thrust from Förster (2015),
    the system identification of the Crazyflie 2.0 (same frame, motors and propellers);
    the 72 ms motor time constant is RotorPy's Crazyflie value (Folk et al. 2023).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trajopt.core.errors import ProblemError

#: Standard gravity, m/s^2 (MuJoCo's default, the engine's weight).
GRAVITY = 9.81
#: Altitude the thesis flew its drones at, metres (A.5.2.2): a 2D plan is flown there.
FLIGHT_ALTITUDE = 0.5
#: Rotor azimuths from the body x axis, radians: the "X" layout.
ROTOR_AZIMUTHS = np.deg2rad([45.0, 135.0, 225.0, 315.0])
#: Spin of each rotor's reaction on the body about +z (A.4.1: front left and rear right
#: clockwise, +1; rear left and front right counter-clockwise, -1).
ROTOR_SPIN = np.array([1.0, -1.0, 1.0, -1.0])
#: The attitude loop's natural frequency is this share of 1 / motor lag: with damping 1
#: the linearised loop tau s^3 + s^2 + 2 w s + w^2 is Routh-stable with a 4x margin
#: (a2 a1 = 2 w = 1 / tau against a3 a0 = tau w^2 = 1 / (4 tau)), whatever tau is.
ATTITUDE_BANDWIDTH_PER_LAG = 0.5
#: Damping ratio of the attitude loop.
ATTITUDE_DAMPING = 1.0

_G_PER_KG = 1000.0


@dataclass(frozen=True, kw_only=True)
class Airframe:
    """One quadrotor's rigid body and rotors (see the module docstring).

    Attributes
    ----------
    name
        Key in :data:`AIRFRAMES`.
    mass
        kg.
    inertia
        Principal moments about body x, y, z, kg m^2, shape (3,).
    arm_length
        Centre to rotor axis, metres.
    max_rotor_thrust
        Largest thrust of one rotor, newtons (the smallest is 0).
    motor_time_constant
        First-order lag from commanded to produced rotor thrust, seconds.
    yaw_moment_per_thrust
        Reaction yaw moment of a rotor per newton of its thrust, N m / N = metres.
    provenance
        Where each figure comes from.
    """

    name: str
    mass: float
    inertia: tuple[float, float, float]
    arm_length: float
    max_rotor_thrust: float
    motor_time_constant: float
    yaw_moment_per_thrust: float
    provenance: str

    @property
    def weight(self) -> float:
        """m g, newtons."""
        return self.mass * GRAVITY

    @property
    def thrust_to_weight(self) -> float:
        """Four rotors' full thrust over the weight."""
        return 4 * self.max_rotor_thrust / self.weight

    @property
    def rotor_positions(self) -> np.ndarray:
        """Rotor centres in the body frame, shape (4, 3), metres."""
        c, s = np.cos(ROTOR_AZIMUTHS), np.sin(ROTOR_AZIMUTHS)
        return self.arm_length * np.c_[c, s, np.zeros(4)]

    @property
    def attitude_frequency(self) -> float:
        """Natural frequency of the attitude loop, rad/s (:data:`ATTITUDE_BANDWIDTH_PER_LAG`)."""
        return ATTITUDE_BANDWIDTH_PER_LAG / self.motor_time_constant

    def allocation(self) -> np.ndarray:
        """The 4 x 4 map from rotor thrusts (N) to [collective thrust N, body torques N m]:
        the torque of thrust f_i at r_i along body z is r_i x (0, 0, f_i) = (y_i f_i,
        -x_i f_i, 0), plus the reaction yaw spin_i c f_i."""
        r = self.rotor_positions
        return np.vstack([np.ones(4), r[:, 1], -r[:, 0],
                          ROTOR_SPIN * self.yaw_moment_per_thrust])


#: Förster (2015) thrust map of one Crazyflie 2.0 rotor, F(pwm) = a pwm^2 + b pwm + c, N.
_CF_THRUST_MAP = (2.130295e-11, 1.032633e-6, 5.484560e-4)
_CF_PWM_MAX = 65535
_AR_ASSUMED_THRUST_TO_WEIGHT = 2.0


def _cf_max_thrust() -> float:
    a, b, c = _CF_THRUST_MAP
    return a * _CF_PWM_MAX ** 2 + b * _CF_PWM_MAX + c


AIRFRAMES: dict[str, Airframe] = {
    "ardrone2": Airframe(
        name="ardrone2", mass=420 / _G_PER_KG, inertia=(2.2376e-3, 2.9852e-3, 4.8037e-3),
        arm_length=0.1785,
        max_rotor_thrust=_AR_ASSUMED_THRUST_TO_WEIGHT * 420 / _G_PER_KG * GRAVITY / 4,
        motor_time_constant=0.05, yaw_moment_per_thrust=0.01,
        provenance="thesis A.5-A.6 (30 Hz, 660 mm hull, 1 m/s, 500 mm altitude); mass: "
        "Parrot (420 g, indoor hull); inertia, arm: Li 2014 (quoted); thrust-to-weight 2, "
        "50 ms motor lag, 0.01 m yaw moment per thrust: assumed"),
    "crazyflie21": Airframe(
        name="crazyflie21", mass=27 / _G_PER_KG,
        inertia=(16.571710e-6, 16.655602e-6, 29.261652e-6), arm_length=0.046,
        max_rotor_thrust=_cf_max_thrust(), motor_time_constant=0.072,
        yaw_moment_per_thrust=0.005964552,
        provenance="mass, arm: Bitcraze Crazyflie 2.1 datasheet (27 g, 92 mm motor-to-motor); "
        "inertia, thrust map at full PWM, yaw moment per thrust: Förster 2015; motor lag: "
        "RotorPy (Folk et al. 2023)"),
}
DEFAULT_AIRFRAME = "ardrone2"


def airframe(name: str, *, file: str | None = None, field: str = "sim.airframe") -> Airframe:
    """The airframe called ``name``; a :class:`ProblemError` naming the choices otherwise."""
    try:
        return AIRFRAMES[name]
    except KeyError:
        raise ProblemError(f"'{name}' is not an airframe", file=file, field=field,
                           fix="use one of: " + ", ".join(AIRFRAMES)) from None


def hover_rotor_thrust(a: Airframe) -> float:
    """Each rotor's thrust in hover, m g / 4, newtons."""
    return a.weight / 4


def max_tilt(a: Airframe) -> float:
    """The largest tilt at which full thrust still holds the weight, radians."""
    return math.acos(min(1.0, 1.0 / a.thrust_to_weight))
