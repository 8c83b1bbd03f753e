"""Unit quaternions for attitudes (NumPy, vectorised over leading axes).

Conventions (binding for the whole code base)
---------------------------------------------
* **Scalar-last** ``q = [x, y, z, w] = [q1, q2, q3 | q4]`` everywhere inside the code, as
  in the thesis text (section 4.3.1) and in :mod:`scipy.spatial.transform`. Problem files
  may print scalar-first; convert at the boundary with :func:`from_scalar_first`.
* **Meaning**: ``q`` rotates body-frame vectors into the inertial frame, exactly as
  ``scipy.spatial.transform.Rotation.from_quat(q)`` does: :func:`rotate` ``(q, v_body)`` is
  the inertial image of ``v_body``. The attitude matrix of the thesis (and of SPEC item 1)
  is the transpose, inertial -> body::

      A(q) = (q4^2 - qbar^T qbar) I + 2 qbar qbar^T - 2 q4 [qbar x]        (rotation_matrix)

  (the thesis's "((2 q4)^2 - 1) I" in 4.4.2 / (5.6.1) is a typo). The camera vector (4.4.6)
  of a body with camera axis ``e1`` is the first *row* of ``A(q)``, i.e. ``rotate(q, e1)``.
* **Product**: :func:`multiply` is the Hamilton product, ``multiply(p, q)`` composes like
  ``Rotation(p) * Rotation(q)`` (apply ``q`` first).
* **Difference** ``p ⊖ q`` (thesis 4.3.1) is ``Q(q) p = conj(q) ⊗ p``: the rotation that
  takes ``q`` to ``p`` expressed in ``q``'s body frame; ``p ⊖ p = [0, 0, 0, 1]``.
* **Kinematics** (4.3.1): ``q̇ = ½ Ω(w) q = ½ Π(q) w = ½ q ⊗ [w, 0]`` with ``w`` the
  body-frame angular velocity in rad/s.

Arrays of shape ``(..., 4)`` are accepted wherever a quaternion is; results keep the
leading shape. CasADi-symbolic twins live in :mod:`trajopt.maths.quaternion_casadi`.
"""

from __future__ import annotations

import numpy as np

#: The identity quaternion, scalar-last.
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])

#: Below this norm a vector is treated as zero (no direction).
_TINY = 1e-12
#: |q . e| below which an input is taken as orthogonal to the principal axis (its own
#: canonical sign is kept).
_HEMISPHERE_TOL = 1e-9


def _as(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, dtype=float)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of float arrays over the last axis (length 3), shape (..., 3).

    The same floating-point operations as ``np.cross``, so the same bits, but several
    times faster for single vectors and small stacks (``np.cross`` moves axes around).
    """
    a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2]
    b1, b2, b3 = b[..., 0], b[..., 1], b[..., 2]
    first = a2 * b3 - a3 * b2
    out = np.empty(np.shape(first) + (3,), first.dtype)
    out[..., 0] = first
    out[..., 1] = a3 * b1 - a1 * b3
    out[..., 2] = a1 * b2 - a2 * b1
    return out


_cross = cross


def normalize(q: np.ndarray) -> np.ndarray:
    """``q / |q|``, shape (..., 4). Raises ``ValueError`` on a zero quaternion."""
    q = _as(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < _TINY):
        raise ValueError("cannot normalise a zero quaternion")
    return q / n


def canonical(q: np.ndarray) -> np.ndarray:
    """The representative of ``±q`` with non-negative scalar part, shape (..., 4)."""
    q = _as(q)
    return np.where(q[..., 3:4] < 0, -q, q)


def conjugate(q: np.ndarray) -> np.ndarray:
    """``q* = [-qbar, q4]`` (the inverse of a unit quaternion), shape (..., 4)."""
    q = _as(q)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` (scalar-last), shape (..., 4).

    ``Rotation.from_quat(multiply(p, q)) == Rotation.from_quat(p) * Rotation.from_quat(q)``.
    """
    p, q = np.broadcast_arrays(_as(p), _as(q))
    pv, pw = p[..., :3], p[..., 3:]
    qv, qw = q[..., :3], q[..., 3:]
    vec = pw * qv + qw * pv + _cross(pv, qv)
    sca = pw * qw - np.sum(pv * qv, axis=-1, keepdims=True)
    return np.concatenate([vec, sca], axis=-1)


def difference(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Thesis difference ``p ⊖ q = Q(q) p = conj(q) ⊗ p`` (4.3.1), shape (..., 4).

    For unit quaternions it is the rotation from ``q`` to ``p`` in ``q``'s body frame, so
    ``multiply(q, difference(p, q)) == p``.
    """
    return multiply(conjugate(q), p)


def q_matrix(q: np.ndarray) -> np.ndarray:
    """The thesis's ``Q`` (4.3.1): ``Q(q) @ p == difference(p, q)``; shape (4, 4).

    ::

        Q = [[ q4,  q3, -q2, -q1],
             [-q3,  q4,  q1, -q2],
             [ q2, -q1,  q4, -q3],
             [ q1,  q2,  q3,  q4]]
    """
    x, y, z, w = _as(q)
    return np.array(
        [[w, z, -y, -x], [-z, w, x, -y], [y, -x, w, -z], [x, y, z, w]]
    )


def omega_matrix(w: np.ndarray) -> np.ndarray:
    """The thesis's ``Ω(w)`` (4.3.1), shape (4, 4): ``q̇ = ½ Ω(w) q``; ``w`` in rad/s, body frame."""
    a, b, c = _as(w)
    return np.array(
        [[0.0, c, -b, a], [-c, 0.0, a, b], [b, -a, 0.0, c], [-a, -b, -c, 0.0]]
    )


def pi_matrix(q: np.ndarray) -> np.ndarray:
    """The thesis's ``Π(q)`` (4.3.1), shape (4, 3): ``Π(q) w == Ω(w) q``."""
    x, y, z, w = _as(q)
    return np.array([[w, -z, y], [z, w, -x], [-y, x, w], [-x, -y, -z]])


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v x]`` with ``skew(v) @ u == cross(v, u)``, shape (3, 3)."""
    a, b, c = _as(v)
    return np.array([[0.0, -c, b], [c, 0.0, -a], [-b, a, 0.0]])


def rotation_matrix(q: np.ndarray) -> np.ndarray:
    """Attitude matrix ``A(q)`` (inertial -> body), shape (..., 3, 3).

    ``A(q) = (q4² − q̄ᵀq̄) I + 2 q̄ q̄ᵀ − 2 q4 [q̄×]`` — the corrected form of the thesis's
    4.4.2 / (5.6.1) matrix (SPEC item 1). It equals
    ``Rotation.from_quat(q).as_matrix().T``; for a non-unit ``q`` it is ``|q|²`` times a
    rotation (the formula is homogeneous of degree 2).
    """
    q = _as(q)
    v, w = q[..., :3], q[..., 3]
    eye = np.eye(3)
    vv = np.einsum("...i,...j->...ij", v, v)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    sk = np.stack(
        [
            np.stack([zero, -z, y], axis=-1),
            np.stack([z, zero, -x], axis=-1),
            np.stack([-y, x, zero], axis=-1),
        ],
        axis=-2,
    )
    s = (w**2 - np.sum(v * v, axis=-1))[..., None, None]
    return s * eye + 2 * vv - 2 * w[..., None, None] * sk


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Body-frame vector(s) ``v`` (..., 3) expressed in the inertial frame: ``A(q)ᵀ v``.

    Same as ``Rotation.from_quat(q).apply(v)`` for unit ``q``; computed as
    ``v + 2 q̄ × (q̄ × v + q4 v)``.
    """
    q, v = _as(q), _as(v)
    qv, w = q[..., :3], q[..., 3:]
    return v + 2 * _cross(qv, _cross(qv, v) + w * v)


def rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Inertial vector(s) ``v`` (..., 3) expressed in the body frame: ``A(q) v``."""
    return rotate(conjugate(q), v)


def camera_vector(q: np.ndarray, camera_body: np.ndarray | None = None) -> np.ndarray:
    """Inertial direction of a body-fixed camera axis, shape (..., 3).

    With the default ``camera_body = e1`` this is the thesis's (4.4.6),
    ``[2q1²+2q4²−1, 2q1q2+2q3q4, 2q1q3−2q2q4]`` (the first row of ``A(q)``).
    """
    c = np.array([1.0, 0.0, 0.0]) if camera_body is None else _as(camera_body)
    return rotate(q, c)


def from_axis_angle(axis: np.ndarray, angle: float | np.ndarray) -> np.ndarray:
    """Quaternion of a rotation by ``angle`` (rad) about ``axis`` (3,).

    Returns ``[a sin(θ/2), cos(θ/2)]`` with ``a`` the normalised axis.
    """
    a = _as(axis)
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(n < _TINY):
        raise ValueError("rotation axis must be non-zero")
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([a / n * np.sin(half), np.cos(half)], axis=-1)


def to_axis_angle(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis (..., 3) and angle (...,) in [0, π] of unit ``q`` (axis ``e3`` for identity)."""
    q = canonical(normalize(q))
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1)
    angle = 2 * np.arctan2(s, q[..., 3])
    safe = np.where(s[..., None] > _TINY, v / np.maximum(s, _TINY)[..., None], [0, 0, 1.0])
    return safe, angle


def angle_between(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation angle (rad, in [0, π]) between attitudes ``p`` and ``q``; sign-blind (±q)."""
    p, q = normalize(p), normalize(q)
    d = np.abs(np.sum(p * q, axis=-1))
    return 2 * np.arccos(np.clip(d, 0.0, 1.0))


def from_scalar_first(q: np.ndarray) -> np.ndarray:
    """``[w, x, y, z]`` -> scalar-last ``[x, y, z, w]`` (problem-file boundary)."""
    q = _as(q)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def to_scalar_first(q: np.ndarray) -> np.ndarray:
    """Scalar-last ``[x, y, z, w]`` -> ``[w, x, y, z]``."""
    q = _as(q)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def arithmetic_mean(qs: np.ndarray) -> np.ndarray:
    """Normalised arithmetic mean of quaternions (n, 4): the thesis's ``q_ave`` (4.2).

    Not sign-aware: ``q`` and ``-q`` cancel (SPEC item 10). Use it only where an experiment
    says the thesis's mean is meant.
    """
    return normalize(np.mean(_as(qs), axis=0))


def align_signs(qs: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Flip each quaternion of ``qs`` (n, 4) into the hemisphere of ``reference`` (4,)."""
    qs = _as(qs)
    return np.where((qs @ _as(reference))[:, None] < 0, -qs, qs)


def sign_aware_mean(qs: np.ndarray) -> np.ndarray:
    """Sign-invariant average attitude of quaternions (n, 4), shape (4,): the default.

    The inputs are first flipped into the hemisphere of the principal eigenvector ``e``
    of ``Σ q qᵀ`` (Markley et al. 2007), then averaged and normalised. Flipping the sign
    of any input leaves the result unchanged (SPEC item 10), and consensus on the aligned
    quaternions converges to exactly this point. The sign returned has ``e · mean >= 0``
    with ``w >= 0`` breaking a tie; the result is ``±`` the same attitude either way.
    """
    qs = normalize(_as(qs))
    # canonical sign first (largest component positive), so that an input (nearly)
    # orthogonal to e, which belongs to neither hemisphere, does not depend on its sign
    big = qs[np.arange(len(qs)), np.argmax(np.abs(qs), axis=1)]
    qs = np.where(big[:, None] < 0, -qs, qs)
    _, vecs = np.linalg.eigh(qs.T @ qs)
    e = vecs[:, -1]
    if e[3] < 0 or (abs(e[3]) < _TINY and e[np.argmax(np.abs(e))] < 0):
        e = -e
    dots = qs @ e
    aligned = np.where((dots < -_HEMISPHERE_TOL)[:, None], -qs, qs)
    return normalize(aligned.mean(axis=0))


def slerp(p: np.ndarray, q: np.ndarray, s: float) -> np.ndarray:
    """Shortest-arc spherical interpolation from ``p`` (s=0) to ``q`` (s=1), shape (4,)."""
    p, q = normalize(p), normalize(q)
    if p @ q < 0:
        q = -q
    d = float(np.clip(p @ q, -1.0, 1.0))
    theta = np.arccos(d)
    if theta < 1e-9:
        return normalize(p + s * (q - p))
    return (np.sin((1 - s) * theta) * p + np.sin(s * theta) * q) / np.sin(theta)


def propagate(q: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    """Exact attitude after constant body rate ``w`` (rad/s) for ``dt`` s: ``q ⊗ exp(½ w dt)``."""
    w = _as(w)
    rate = np.linalg.norm(w)
    if rate * dt < _TINY:
        return normalize(q)
    return normalize(multiply(q, from_axis_angle(w, rate * dt)))
