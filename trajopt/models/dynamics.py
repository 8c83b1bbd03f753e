"""Rigid-body attitude dynamics (thesis 4.3.1–4.3.4), NumPy and CasADi forms.

Units: inertia ``J`` (3,) principal moments in kg m²; body rates ``w`` (3,) in rad/s;
torques ``tau`` (3,) in N m; time step ``dt`` in s. Quaternions are scalar-last and
rotate body vectors into the inertial frame (see :mod:`trajopt.maths.quaternion`).

Discrete model, per step ``k`` (explicit Euler, as in the thesis)::

    q(k+1) = (I4 + dt/2 Ω(w(k))) q(k) = q(k) + dt/2 Π(q(k)) w(k)          (4.3.1)
    w(k+1) = (I3 + dt Υ(w(k))) w(k) + dt J⁻¹ τ(k)                           (4.3.3)

with ``Υ(w) w = J⁻¹(−w × J w)`` (Euler's equations, 4.3.2). Stacked for one program
step with unknowns ``z = [τ(k), w(k+1), q(k+2)]`` this is the linear equality
``F(k) z = y(k)`` of (4.3.4)/(4.3.5) given ``q(k+1)`` and ``w(k)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trajopt.maths import quaternion as qt


def _inertia(J: np.ndarray) -> np.ndarray:
    J = np.asarray(J, dtype=float)
    if J.shape != (3,) or np.any(J <= 0):
        raise ValueError("inertia must be three positive principal moments (kg m^2)")
    return J


def euler_rate(J: np.ndarray, w: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``ẇ = J⁻¹(τ − w × J w)`` (4.3.2), rad/s², shape (3,)."""
    J = _inertia(J)
    w = np.asarray(w, float)
    return (np.asarray(tau, float) - qt.cross(w, J * w)) / J


def upsilon(J: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The thesis's ``Υ(w)`` (4.3.2), shape (3, 3): ``Υ(w) w = J⁻¹(−w × J w)``."""
    J1, J2, J3 = _inertia(J)
    w1, w2, w3 = np.asarray(w, float)
    return np.array(
        [
            [0.0, J2 / J1 * w3, -J3 / J1 * w2],
            [J3 / J2 * w3, 0.0, -J1 / J2 * w1],
            [J1 / J3 * w2, -J2 / J3 * w1, 0.0],
        ]
    )


def step_rate(J: np.ndarray, w: np.ndarray, tau: np.ndarray, dt: float) -> np.ndarray:
    """``w(k+1) = (I + dt Υ) w + dt J⁻¹ τ`` (4.3.3), rad/s, shape (3,)."""
    return np.asarray(w, float) + dt * euler_rate(J, w, tau)


def step_attitude(q: np.ndarray, w: np.ndarray, dt: float, normalize: bool = True
                  ) -> np.ndarray:
    """``q(k+1) = q + dt/2 Π(q) w`` (4.3.1), renormalised unless ``normalize`` is False.

    The normalised step is the rotation about ``w`` by ``2 atan(|w| dt / 2)`` (the
    Euler step is ``q ⊗ [dt/2 w, 1]``), so it is what
    :func:`trajopt.maths.quaternion_casadi.kinematics_residual` encodes for the NLP.
    """
    q = np.asarray(q, float)
    out = q + 0.5 * dt * qt.pi_matrix(q) @ np.asarray(w, float)
    return qt.normalize(out) if normalize else out


def dynamics_constraint(J: np.ndarray, q_next: np.ndarray, w: np.ndarray, dt: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """``F(k)`` (7, 10) and ``y(k)`` (7,) of (4.3.4): ``F z = y`` for ``z = [τ(k), w(k+1),
    q(k+2)]`` given ``q(k+1) = q_next`` and ``w(k) = w``.

    Rows: ``w(k+1) − dt J⁻¹ τ(k) = (I + dt Υ(w)) w`` and
    ``q(k+2) − dt/2 Π(q(k+1)) w(k+1) = q(k+1)``.
    """
    J = _inertia(J)
    F = np.zeros((7, 10))
    F[0:3, 0:3] = -dt * np.diag(1.0 / J)
    F[0:3, 3:6] = np.eye(3)
    F[3:7, 3:6] = -0.5 * dt * qt.pi_matrix(q_next)
    F[3:7, 6:10] = np.eye(4)
    y = np.concatenate([(np.eye(3) + dt * upsilon(J, w)) @ np.asarray(w, float),
                        np.asarray(q_next, float)])
    return F, y


def simulate(J: np.ndarray, q0: np.ndarray, w0: np.ndarray, torques: np.ndarray, dt: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Roll out (4.3.1)/(4.3.3) under torques (K, 3): returns q (K+1, 4), w (K+1, 3)."""
    K = len(torques)
    q = np.empty((K + 1, 4))
    w = np.empty((K + 1, 3))
    q[0], w[0] = qt.normalize(q0), w0
    for k in range(K):
        q[k + 1] = step_attitude(q[k], w[k], dt)
        w[k + 1] = step_rate(J, w[k], torques[k], dt)
    return q, w


# -- CasADi twins ------------------------------------------------------------------------
def euler_rate_ca(J: np.ndarray, w: Any, tau: Any) -> Any:
    """CasADi ``ẇ = J⁻¹(τ − w × J w)``, shape (3, 1)."""
    import casadi as ca

    Jd = ca.DM(_inertia(J))
    return (tau - ca.cross(w, Jd * w)) / Jd


def step_rate_ca(J: np.ndarray, w: Any, tau: Any, dt: float) -> Any:
    """CasADi form of (4.3.3), shape (3, 1)."""
    return w + dt * euler_rate_ca(J, w, tau)
