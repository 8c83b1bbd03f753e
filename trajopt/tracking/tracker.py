"""A simulated PID tracker on the double integrator (thesis appendix A.2-A.4).

Every vehicle and axis is the point mass of (A.2.1), discretised exactly by zero-order hold
(A.2.2) with step ``dt``::

    x(k+1) = x(k) + b1 v(k) + b2 w(k),     v(k+1) = alpha v(k) + b3 w(k),
    w(k)   = u(k) + g(k)                    (command plus disturbance acceleration, m/s^2)

with alpha = 1, b1 = b3 = dt, b2 = dt^2/2 for the pure double integrator. An optional
linear drag ``c`` (1/s, x_ddot = w - c x_dot; 0 by default) models the damping of a real
quadrotor; the ZOH step is then alpha = exp(-c dt), b1 = b3 = (1 - alpha)/c,
b2 = (dt - b1)/c.

The controller of section A.4.2 runs per vehicle and axis on the measured error
e(k) = x_ref(k) - y(k)::

    I(k) = I(k-1) + e(k) dt,   D(k) = (e(k) - e(k-1)) / dt   (low-passed if asked)
    u(k) = sat( [a_ref(k) + c v_ref(k)] + Kp e(k) + Ki I(k) + Kd D(k) ),   |u_a| <= u_max_a

The thesis prints the sum and the difference without dt (A.4.2); with dt the discrete
loop converges to the continuous closed loop (A.4.3) as dt -> 0, so the gains mean the
same thing at every rate. The feed-forward of the model's inverse, a_ref + c v_ref, is
optional (the thesis treats u_d as a disturbance, A.3.1). Anti-windup is conditional
integration: an axis whose command is saturated in the direction of its error does not
integrate. The first sample has no previous error, so D(0) = 0.

Disturbances, all drawn up front from independent streams of one seed (so changing one
does not change the others): Gaussian measurement noise (std, m); measurement drop-outs,
each sample of a vehicle lost with probability p, the controller then holding the last
measurement (the first sample always arrives); gusts, a stationary Ornstein-Uhlenbeck
acceleration per axis (std, m/s^2; correlation time tau, s) plus the drones' own
downwash, a push ``A (1 - dist/R)`` (m/s^2) away from every other drone closer than R
(the thesis's drones "veered off in opposite directions" when closer than 3 m, A.6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trajopt.core import deadline

#: Below this c*dt the drag ZOH coefficients use their c -> 0 limit.
_DRAG_EPS = 1e-9


#: Named PID gain sets (kp 1/s^2, ki 1/s^3, kd 1/s). ``a42``: the thesis's step-response
#: gains of A.4.2, stable on the double integrator (Routh: kd kp = 0.9 > ki = 0.2), the
#: default. ``thesis_flight``: the gains the thesis flew in A.6 (0.5 / 0.5 / 0.8), which are
#: unstable on this model (kd kp = 0.4 < ki = 0.5): kept to reproduce the thesis, never a
#: default.
GAIN_SETS: dict[str, tuple[float, float, float]] = {
    "a42": (0.9, 0.2, 1.0),
    "thesis_flight": (0.5, 0.5, 0.8),
}
DEFAULT_GAINS = "a42"


@dataclass(frozen=True, kw_only=True)
class PID:
    """PID gains per axis and the command limit (defaults: the thesis's A.4.2 gains, which
    are stable on the double integrator; see :data:`GAIN_SETS`).

    Attributes
    ----------
    kp, ki, kd
        Gains, shape (d,) or scalars: 1/s^2, 1/s^3, 1/s (acceleration per metre of error,
        per metre-second, per metre per second).
    command_limit
        Per-axis bound on |u|, m/s^2 (``inf`` for none).
    anti_windup
        Conditional integration when saturated.
    derivative_filter
        Time constant of a first-order low-pass on D, seconds (0: none).
    feedforward
        Add the model inverse a_ref + c v_ref (reference acceleration plus drag) to the
        command.
    """

    kp: float | np.ndarray = 0.9
    ki: float | np.ndarray = 0.2
    kd: float | np.ndarray = 1.0
    command_limit: float | np.ndarray = 1.0
    anti_windup: bool = True
    derivative_filter: float = 0.0
    feedforward: bool = True


@dataclass(frozen=True, kw_only=True)
class Disturbances:
    """Noise, drop-outs and gusts (all zero by default), and the seed that draws them.

    Attributes
    ----------
    noise_std
        Std of the Gaussian position-measurement noise per axis, metres.
    dropout
        Probability that a vehicle's measurement is lost at a sample (held instead).
    gust_std, gust_tau
        Stationary std (m/s^2) and correlation time (s) of the random gust acceleration.
    proximity_accel, proximity_range
        Downwash push between drones: magnitude at contact (m/s^2) and range (m).
    seed
        Seed of :func:`numpy.random.default_rng` streams.
    """

    noise_std: float = 0.0
    dropout: float = 0.0
    gust_std: float = 0.0
    gust_tau: float = 1.0
    proximity_accel: float = 0.0
    proximity_range: float = 0.0
    seed: int = 0


@dataclass
class Flight:
    """A simulated flight of n vehicles in d axes over K samples (times ``t``, seconds).

    ``x``, ``v``: true positions (m) and velocities (m/s), (K, n, d); ``y``: measurements
    the controller used (after noise and hold), (K, n, d); ``dropped``: lost measurements,
    (K, n) bool; ``u``: saturated commands, (K-1, n, d) m/s^2; ``saturated``: where the
    command hit its limit, (K-1, n, d) bool; ``gust``: disturbance acceleration (random
    gust plus downwash), (K-1, n, d) m/s^2.
    """

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    y: np.ndarray
    dropped: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    gust: np.ndarray


def zoh(dt: float, drag: float = 0.0) -> tuple[float, float, float, float]:
    """ZOH coefficients (alpha, b1, b2, b3) of one axis (see the module docstring).

    With ``drag = 0`` this is (A.2.2): (1, dt, dt^2/2, dt).
    """
    if drag * dt < _DRAG_EPS:
        return 1.0, dt, dt * dt / 2, dt
    alpha = math.exp(-drag * dt)
    b = (1 - alpha) / drag
    return alpha, b, (dt - b) / drag, b


def closed_loop_poles(kp: float, ki: float, kd: float, drag: float = 0.0) -> np.ndarray:
    """Poles of the continuous closed loop (A.4.3): roots of s^3 + (Kd + c) s^2 + Kp s + Ki.

    With ``c = 0`` this is the denominator of (A.4.3) for G(s) = 1/s^2; with drag c the
    plant is 1/(s (s + c)). Routh-Hurwitz: stable iff all gains > 0 and (Kd + c) Kp > Ki.
    """
    return np.roots([1.0, kd + drag, kp, ki])


def loop_matrix(kp: float, ki: float, kd: float, dt: float, drag: float = 0.0,
                derivative_filter: float = 0.0) -> np.ndarray:
    """The sampled closed loop of one axis (no saturation, reference 0), 5 x 5.

    State z(k) = [x(k), v(k), I(k-1), e(k-1), Df(k-1)]; the loop is stable iff the
    spectral radius of this matrix is below 1. For small dt its eigenvalues approach
    exp(p dt) for the poles p of :func:`closed_loop_poles` (plus two near 0).
    """
    a, b1, b2, b3 = zoh(dt, drag)
    f = derivative_filter / (derivative_filter + dt)
    e = np.array([-1.0, 0, 0, 0, 0])
    integ = np.array([-dt, 0, 1, 0, 0])
    deriv = np.array([-1 / dt, 0, 0, -1 / dt, 0])
    df = f * np.array([0, 0, 0, 0, 1.0]) + (1 - f) * deriv
    u = kp * e + ki * integ + kd * df
    return np.array([np.array([1, b1, 0, 0, 0]) + b2 * u,
                     np.array([0, a, 0, 0, 0]) + b3 * u, integ, e, df])


def spectral_radius(kp: float, ki: float, kd: float, dt: float, drag: float = 0.0,
                    derivative_filter: float = 0.0) -> float:
    """Largest |eigenvalue| of :func:`loop_matrix` (< 1: the sampled loop is stable)."""
    return float(np.abs(np.linalg.eigvals(
        loop_matrix(kp, ki, kd, dt, drag, derivative_filter))).max())


def _streams(seed: int) -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)]


def _downwash(x: np.ndarray, accel: float, rng: float) -> np.ndarray:
    """Push (n, d) m/s^2 on every drone away from every other closer than ``rng``."""
    diff = x[:, None, :] - x[None, :, :]
    dist = np.linalg.norm(diff, axis=-1)
    np.fill_diagonal(dist, np.inf)
    w = accel * np.clip(1 - dist / rng, 0.0, None) / np.maximum(dist, 1e-12)
    return (w[..., None] * diff).sum(axis=1)


class PIDLoop:
    """The controller of section A.4.2 (module docstring) for n vehicles in d axes, one
    sample at a time: integral, (filtered) derivative, feed-forward, conditional
    integration and the per-axis command limit. The double integrator
    (:func:`simulate`) and the physics engine (:mod:`trajopt.tracking.mujoco_sim`) fly the
    same loop.

    Parameters
    ----------
    pid
        Gains (shape (d,) or scalars), command limit and options.
    dt
        Sample period, seconds.
    n, d
        Vehicles and axes.
    """

    def __init__(self, pid: PID, dt: float, n: int, d: int) -> None:
        self.kp, self.ki, self.kd = (np.broadcast_to(np.asarray(g, float), (d,))
                                     for g in (pid.kp, pid.ki, pid.kd))
        self.umax = np.broadcast_to(np.asarray(pid.command_limit, float), (d,))
        self.anti_windup = pid.anti_windup
        self.dt = dt
        self.f = pid.derivative_filter / (pid.derivative_filter + dt)
        self.integ = np.zeros((n, d))
        self.dfilt = np.zeros((n, d))
        self.e_prev: np.ndarray | None = None

    def command(self, e: np.ndarray, ff: np.ndarray | float = 0.0
                ) -> tuple[np.ndarray, np.ndarray]:
        """The saturated command (n, d) m/s^2 for the error ``e`` = reference - measured
        (n, d) metres plus feed-forward ``ff`` (m/s^2), and where it hit its limit."""
        dterm = np.zeros_like(e) if self.e_prev is None else (e - self.e_prev) / self.dt
        self.dfilt = self.f * self.dfilt + (1 - self.f) * dterm
        self.e_prev = e
        base = self.kp * e + self.kd * self.dfilt + ff
        cand = self.integ + e * self.dt
        raw = base + self.ki * cand
        if self.anti_windup:
            hold = (np.abs(raw) > self.umax) & (np.sign(e) == np.sign(raw))
            cand = np.where(hold, self.integ, cand)
            raw = base + self.ki * cand
        self.integ = cand
        return np.clip(raw, -self.umax, self.umax), np.abs(raw) > self.umax


def measurement_streams(dist: Disturbances, K: int, n: int, d: int
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noise (K, n, d) metres, unit white gust draws (K, n, d) and drop-outs (K, n) of
    ``dist``, drawn up front from its seed's independent streams (sample 0 never drops)."""
    g_noise, g_gust, g_drop = _streams(dist.seed)
    noise = dist.noise_std * g_noise.standard_normal((K, n, d))
    white = g_gust.standard_normal((K, n, d))
    dropped = g_drop.random((K, n)) < dist.dropout
    dropped[0] = False
    return noise, white, dropped


def downwash(x: np.ndarray, dist: Disturbances) -> np.ndarray | float:
    """The drones' downwash push (n, d) m/s^2 at positions ``x`` (n, d), or 0 if off."""
    if dist.proximity_accel > 0 and dist.proximity_range > 0 and len(x) > 1:
        return _downwash(x, dist.proximity_accel, dist.proximity_range)
    return 0.0


def simulate(x_ref: np.ndarray, dt: float, pid: PID, *,
             disturbances: Disturbances | None = None, v_ref: np.ndarray | None = None,
             a_ref: np.ndarray | None = None, x0: np.ndarray | None = None,
             v0: np.ndarray | None = None, drag: float = 0.0) -> Flight:
    """Fly the PID tracker along a sampled reference.

    Parameters
    ----------
    x_ref
        Reference positions at the K sample times k dt, shape (K, n, d), metres.
    dt
        Sample (and control) period, seconds.
    pid
        Gains, command limit and controller options.
    disturbances
        Noise, drop-outs, gusts and seed (none by default).
    v_ref, a_ref
        Reference velocities (m/s) and accelerations (m/s^2), (K, n, d), used when
        ``pid.feedforward`` (``v_ref`` only with drag). ``None``: a set-point reference
        (held between samples), whose velocity and acceleration are zero, so the
        feedforward adds nothing.
    x0, v0
        Initial true state (n, d); default x_ref[0] and rest.
    drag
        Linear drag c, 1/s (0: the pure double integrator (A.2.1)).

    Returns
    -------
    Flight
    """
    xr = np.asarray(x_ref, float)
    if xr.ndim != 3 or xr.shape[0] < 1:
        raise ValueError(f"x_ref must have shape (K, n, d), got {xr.shape}")
    dist = disturbances or Disturbances()
    K, n, d = xr.shape
    loop = PIDLoop(pid, dt, n, d)
    alpha, b1, b2, b3 = zoh(dt, drag)
    noise, white, dropped = measurement_streams(dist, K, n, d)
    rho = math.exp(-dt / dist.gust_tau)
    x = np.empty((K, n, d))
    v = np.empty((K, n, d))
    y = np.empty((K, n, d))
    u = np.zeros((max(K - 1, 0), n, d))
    sat = np.zeros(u.shape, bool)
    gust = np.zeros(u.shape)
    x[0] = xr[0] if x0 is None else x0
    v[0] = 0.0 if v0 is None else v0
    g = dist.gust_std * white[0]
    ff = np.zeros((K, n, d))
    if pid.feedforward and a_ref is not None:
        ff = ff + np.asarray(a_ref, float)
    if pid.feedforward and v_ref is not None and drag > 0:
        ff = ff + drag * np.asarray(v_ref, float)
    for k in range(K):
        if k % 512 == 0:
            deadline.check()  # the solve's time limit and Ctrl-C (trajopt.core.deadline)
        meas = x[k] + noise[k]
        y[k] = np.where(dropped[k][:, None], y[k - 1], meas) if k else meas
        if k == K - 1:
            break
        u[k], sat[k] = loop.command(xr[k] - y[k], ff[k])
        gust[k] = g + downwash(x[k], dist)
        w = u[k] + gust[k]
        x[k + 1] = x[k] + b1 * v[k] + b2 * w
        v[k + 1] = alpha * v[k] + b3 * w
        g = rho * g + dist.gust_std * math.sqrt(1 - rho * rho) * white[k + 1]
    return Flight(t=np.arange(K) * dt, x=x, v=v, y=y, dropped=dropped, u=u, saturated=sat,
                  gust=gust)
