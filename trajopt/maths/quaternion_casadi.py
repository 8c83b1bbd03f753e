"""CasADi-symbolic twins of :mod:`trajopt.maths.quaternion` for nonlinear programs.

Same conventions as the NumPy module (scalar-last ``[x, y, z, w]``, Hamilton product,
``q`` maps body vectors to the inertial frame, ``rotation_matrix`` is the attitude matrix
``A(q)`` inertial -> body). Arguments are CasADi column vectors (``SX``/``MX``/``DM`` of
shape (4, 1) or (3, 1)); NumPy arrays are accepted and converted. ``tests/test_quaternion``
checks every function here against its NumPy twin.
"""

from __future__ import annotations

from typing import Any

import casadi as ca

Sym = Any  #: a CasADi SX/MX/DM expression


def _col(v: Sym) -> Sym:
    if isinstance(v, ca.SX | ca.MX | ca.DM):
        return v
    return ca.DM(v)


def conjugate(q: Sym) -> Sym:
    """``[-qbar, q4]``, shape (4, 1)."""
    q = _col(q)
    return ca.vertcat(-q[0], -q[1], -q[2], q[3])


def multiply(p: Sym, q: Sym) -> Sym:
    """Hamilton product ``p ⊗ q``, shape (4, 1)."""
    p, q = _col(p), _col(q)
    pv, qv = p[0:3], q[0:3]
    vec = p[3] * qv + q[3] * pv + ca.cross(pv, qv)
    return ca.vertcat(vec, p[3] * q[3] - ca.dot(pv, qv))


def difference(p: Sym, q: Sym) -> Sym:
    """Thesis difference ``p ⊖ q = conj(q) ⊗ p`` (4.3.1), shape (4, 1)."""
    return multiply(conjugate(q), p)


def skew(v: Sym) -> Sym:
    """``[v x]``, shape (3, 3)."""
    v = _col(v)
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0)
    )


def omega_matrix(w: Sym) -> Sym:
    """``Ω(w)`` of (4.3.1), shape (4, 4)."""
    w = _col(w)
    return ca.vertcat(
        ca.horzcat(0, w[2], -w[1], w[0]),
        ca.horzcat(-w[2], 0, w[0], w[1]),
        ca.horzcat(w[1], -w[0], 0, w[2]),
        ca.horzcat(-w[0], -w[1], -w[2], 0),
    )


def pi_matrix(q: Sym) -> Sym:
    """``Π(q)`` of (4.3.1), shape (4, 3)."""
    q = _col(q)
    return ca.vertcat(
        ca.horzcat(q[3], -q[2], q[1]),
        ca.horzcat(q[2], q[3], -q[0]),
        ca.horzcat(-q[1], q[0], q[3]),
        ca.horzcat(-q[0], -q[1], -q[2]),
    )


def rotation_matrix(q: Sym) -> Sym:
    """Attitude matrix ``A(q) = (q4² − q̄ᵀq̄) I + 2 q̄ q̄ᵀ − 2 q4 [q̄×]``, shape (3, 3)."""
    q = _col(q)
    v = q[0:3]
    return (q[3] ** 2 - ca.dot(v, v)) * ca.DM.eye(3) + 2 * (v @ v.T) - 2 * q[3] * skew(v)


def rotate(q: Sym, v: Sym) -> Sym:
    """Body vector ``v`` in the inertial frame, ``A(q)ᵀ v``, shape (3, 1)."""
    return rotation_matrix(q).T @ _col(v)


def camera_vector(q: Sym, camera_body: Sym = (1.0, 0.0, 0.0)) -> Sym:
    """Inertial direction of a body-fixed camera axis (default ``e1``: thesis 4.4.6)."""
    return rotate(q, camera_body)


def kinematics_residual(q: Sym, q_next: Sym, w: Sym, dt: float) -> Sym:
    """Three equations that, with ``|q_next| = 1``, make ``q_next`` the normalised Euler
    step ``(I + dt/2 Ω(w)) q / |...|`` of (4.3.1), shape (3, 1).

    ``conj(q) ⊗ q_next`` must be ``[dt/2 w s, s]`` for some scalar ``s > 0``: the relative
    rotation about ``w`` with ``tan(angle/2) = |w| dt / 2``. Polynomial, and not
    redundant with the unit-norm equality (unlike a norm-preserving 4-vector update).
    """
    d = difference(q_next, q)
    return d[0:3] - (dt / 2) * _col(w) * d[3]
