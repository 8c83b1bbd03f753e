"""Q-CAC cone constraints, once: the thesis's angle constraint in every form trajopt uses.

Quadratically constrained attitude control (thesis section 3.4.2) keeps a unit "attitude"
vector ``v`` (a vehicle's direction of motion) at an angle of at least ``phi`` from a unit
obstacle vector ``w``::

    v^T w <= cos(phi)                                                      (3.4.4)

With the stacked vector ``bv = [v; w]`` (length 2d) and ``G = [[0, I], [I, 0]]`` this is
``bv^T G bv <= 2 cos(phi)`` (3.4.7). ``G`` has eigenvalues -1 and +1, so for any
``mu > 1`` the matrix ``mu I + G`` is positive definite, and on unit vectors
(``bv^T bv = 2``)::

    bv^T (mu I + G) bv <= 2 (cos(phi) + mu)                                (3.4.8)

is the same constraint, now convex in ``bv``. With ``M = (mu I + G)^-1`` the Schur
complement gives the LMI::

    [[2 (mu + cos(phi)), bv^T],
     [bv,                M   ]]  >= 0                                      (3.4.9)

and, because the block ``M`` is constant and positive definite, the LMI is exactly the
second-order cone ``|| R bv || <= sqrt(2 (mu + cos(phi)))`` with ``R^T R = mu I + G``
(:func:`soc_factor`). Both forms describe the same convex set (tested).

**Norm preservation** (SPEC item 4, replacing the thesis's "v(k+1) = dt D v(k)", which
does not keep unit norm): the moving vector is sought on the tangent plane
``a^T v = 1`` of a unit anchor ``a`` (the discrete ``v^T vdot = 0``) and renormalised.
On that plane ``|v| >= 1``, and then the mu-shifted constraint with a fixed unit ``w``
implies (3.4.4) for ``v / |v|`` whenever ``mu >= -cos(phi)`` -- always true for ``mu > 1``
(:func:`normalised_constraint_holds` is the property tested).

**Closed form** (the fast path): for one cone the direction closest to a desired ``v``
with angle ``>= phi`` from ``w`` is the rotation of ``v`` away from ``w`` in the plane of
the two, :func:`smallest_rotation`.

Conventions: vectors are NumPy arrays of shape (d,), d = 2 or 3 (any d works for the
algebra); angles in radians. Attitude keep-out cones for quaternions (the ``A~`` matrices
of chapter 4) belong in this module too.
"""

from __future__ import annotations

import numpy as np

from trajopt.maths.quaternion import cross

#: Default eigenvalue shift of (3.4.8); must exceed max |eig(G)| = 1.
DEFAULT_MU = 1.5
#: Below this norm a vector counts as zero (parallel vectors, no motion).
_TINY = 1e-12


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, float)
    n = np.linalg.norm(v)
    if n < _TINY:
        raise ValueError("zero vector has no direction")
    return v / n


def check_mu(mu: float) -> float:
    """``mu`` itself, after checking that ``mu I + G`` is positive definite (mu > 1)."""
    if not mu > 1.0:
        raise ValueError(f"mu = {mu} must exceed 1, the largest |eigenvalue| of G (3.4.8)")
    return float(mu)


def g_matrix(d: int) -> np.ndarray:
    """``G = [[0, I_d], [I_d, 0]]`` of (3.4.7), shape (2d, 2d)."""
    z, i = np.zeros((d, d)), np.eye(d)
    return np.block([[z, i], [i, z]])


def shifted_matrix(d: int, mu: float = DEFAULT_MU) -> np.ndarray:
    """``mu I_2d + G`` of (3.4.8), shape (2d, 2d), positive definite for mu > 1."""
    return check_mu(mu) * np.eye(2 * d) + g_matrix(d)


def m_matrix(d: int, mu: float = DEFAULT_MU) -> np.ndarray:
    """``M = (mu I + G)^-1`` of (3.4.9), shape (2d, 2d).

    In closed form ``M = P+ / (mu + 1) + P- / (mu - 1)`` with the projectors
    ``P+- = (I +- G) / 2`` onto the eigenspaces of G.
    """
    check_mu(mu)
    eye, g = np.eye(2 * d), g_matrix(d)
    return (eye + g) / 2 / (mu + 1) + (eye - g) / 2 / (mu - 1)


def soc_factor(d: int, mu: float = DEFAULT_MU) -> np.ndarray:
    """Symmetric ``R`` with ``R^T R = R R = mu I + G``, shape (2d, 2d).

    ``R = sqrt(mu + 1) P+ + sqrt(mu - 1) P-``.
    """
    check_mu(mu)
    eye, g = np.eye(2 * d), g_matrix(d)
    return np.sqrt(mu + 1) * (eye + g) / 2 + np.sqrt(mu - 1) * (eye - g) / 2


def soc_radius(phi: float, mu: float = DEFAULT_MU) -> float:
    """Right-hand side ``sqrt(2 (mu + cos phi))`` of the SOC form of (3.4.8)."""
    return float(np.sqrt(2.0 * (check_mu(mu) + np.cos(phi))))


def angle_value(v: np.ndarray, w: np.ndarray, phi: float) -> float:
    """``v^T w - cos(phi)`` of (3.4.4) for unit v, w: <= 0 when the constraint holds."""
    return float(np.dot(v, w) - np.cos(phi))


def shifted_value(v: np.ndarray, w: np.ndarray, phi: float, mu: float = DEFAULT_MU) -> float:
    """``bv^T (mu I + G) bv - 2 (cos phi + mu)`` of (3.4.8): <= 0 when it holds."""
    bv = np.concatenate([v, w])
    return float(bv @ shifted_matrix(len(v), mu) @ bv - 2.0 * (np.cos(phi) + mu))


def lmi_matrix(v: np.ndarray, w: np.ndarray, phi: float, mu: float = DEFAULT_MU) -> np.ndarray:
    """The matrix of LMI (3.4.9), shape (2d+1, 2d+1); PSD exactly when (3.4.8) holds."""
    v, w = np.asarray(v, float), np.asarray(w, float)
    d = len(v)
    bv = np.concatenate([v, w])
    out = np.empty((2 * d + 1, 2 * d + 1))
    out[0, 0] = 2.0 * (mu + np.cos(phi))
    out[0, 1:] = bv
    out[1:, 0] = bv
    out[1:, 1:] = m_matrix(d, mu)
    return out


def lmi_holds(v: np.ndarray, w: np.ndarray, phi: float, mu: float = DEFAULT_MU,
              tol: float = 1e-9) -> bool:
    """True when the LMI (3.4.9) matrix is PSD (smallest eigenvalue >= -tol)."""
    return bool(np.linalg.eigvalsh(lmi_matrix(v, w, phi, mu)).min() >= -tol)


def soc_holds(v: np.ndarray, w: np.ndarray, phi: float, mu: float = DEFAULT_MU,
              tol: float = 1e-9) -> bool:
    """True when the SOC form ``|R [v; w]| <= sqrt(2 (mu + cos phi))`` holds."""
    bv = np.concatenate([v, w])
    return bool(np.linalg.norm(soc_factor(len(v), mu) @ bv) <= soc_radius(phi, mu) + tol)


def soc_rows(w: np.ndarray, phi: float, mu: float = DEFAULT_MU
             ) -> tuple[np.ndarray, np.ndarray]:
    """The SOC form of (3.4.8) for a variable ``v`` and a fixed ``w``, in the standard
    conic form ``s = b - A v``, ``s in SOC(2d+1)`` (s_0 >= |s_1..|).

    Returns
    -------
    (A, b): A of shape (2d+1, d), b of shape (2d+1,): ``s_0 = sqrt(2 (mu + cos phi))``,
    ``s_1.. = R [v; w] = R[:, :d] v + R[:, d:] w``.
    """
    w = np.asarray(w, float)
    d = len(w)
    R = soc_factor(d, mu)
    A = np.zeros((2 * d + 1, d))
    A[1:] = -R[:, :d]
    b = np.zeros(2 * d + 1)
    b[0] = soc_radius(phi, mu)
    b[1:] = R[:, d:] @ w
    return A, b


def lmi_terms(w: np.ndarray, phi: float, mu: float = DEFAULT_MU
              ) -> tuple[np.ndarray, list[np.ndarray]]:
    """LMI (3.4.9) as ``F0 + sum_k v_k F_k >= 0`` for a variable ``v`` and fixed ``w``.

    Returns
    -------
    (F0, [F_1..F_d]): symmetric matrices of shape (2d+1, 2d+1).
    """
    w = np.asarray(w, float)
    d = len(w)
    F0 = lmi_matrix(np.zeros(d), w, phi, mu)
    Fs = []
    for k in range(d):
        F = np.zeros((2 * d + 1, 2 * d + 1))
        F[0, 1 + k] = F[1 + k, 0] = 1.0
        Fs.append(F)
    return F0, Fs


def normalised_constraint_holds(v: np.ndarray, anchor: np.ndarray, w: np.ndarray, phi: float,
                                mu: float = DEFAULT_MU, tol: float = 1e-9) -> bool:
    """The norm-preservation property: if ``anchor^T v = 1`` (unit anchor) and ``[v; w]``
    meets (3.4.8), then ``v / |v|`` meets (3.4.4). Returns whether the conclusion holds
    (for property tests; it must whenever the premises do)."""
    vn = np.asarray(v, float) / np.linalg.norm(v)
    return angle_value(vn, w, phi) <= tol


# -- closed form: one cone ----------------------------------------------------------------
def smallest_rotation(v: np.ndarray, w: np.ndarray, phi: float, *,
                      fallback: np.ndarray | None = None, far_side: bool = False) -> np.ndarray:
    """The unit direction closest to ``v`` whose angle from ``w`` is at least ``phi``.

    If ``v`` already meets (3.4.4) it is returned. Otherwise ``v`` is rotated away from
    ``w`` in the plane of the two until the angle is exactly ``phi``:
    ``cos(phi) w + sin(phi) e`` with ``e`` the unit part of ``v`` orthogonal to ``w``.

    Parameters
    ----------
    v, w
        Unit vectors, shape (d,).
    phi
        Required angle, radians, in (0, pi].
    fallback
        Direction used for ``e`` when ``v`` is (anti)parallel to ``w`` (its part orthogonal
        to ``w``; the head-on case, where the rotation plane is undefined). Without one,
        a fixed perpendicular is used.
    far_side
        Rotate the other way round, through ``w`` (``e -> -e``): the boundary point on the
        far side of ``w``, used by the cross-path swap rule.

    Returns
    -------
    ndarray, shape (d,), unit.
    """
    v, w = _unit(v), _unit(w)
    c = float(v @ w)
    if c <= np.cos(phi) and not far_side:
        return v
    e = v - c * w
    if np.linalg.norm(e) < 1e-9:
        e = perpendicular(w) if fallback is None else np.asarray(fallback, float) - (
            np.asarray(fallback, float) @ w) * w
        if np.linalg.norm(e) < 1e-9:
            e = perpendicular(w)
    e = _unit(e)
    if far_side:
        e = -e
    return np.cos(phi) * w + np.sin(phi) * e


def perpendicular(w: np.ndarray) -> np.ndarray:
    """A fixed unit vector orthogonal to ``w`` (2D: ``w`` turned +90 deg; 3D: horizontal
    left of ``w`` when possible, else along x)."""
    w = _unit(w)
    if len(w) == 2:
        return np.array([-w[1], w[0]])
    e = np.cross([0.0, 0.0, 1.0], w) if len(w) == 3 else np.zeros(len(w))
    if np.linalg.norm(e) < 1e-9:
        e = np.eye(len(w))[0] - w[0] * w
    return _unit(e)


def feasible(v: np.ndarray, ws: np.ndarray, phis: np.ndarray, tol: float = 1e-9) -> bool:
    """True when unit ``v`` meets (3.4.4) for every row ``ws[k]`` with angle ``phis[k]``."""
    if len(ws) == 0:
        return True
    return bool((np.asarray(ws) @ v - np.cos(phis) <= tol).all())


def best_direction_2d(v: np.ndarray, ws: np.ndarray, phis: np.ndarray, *,
                      sense: int = 0, tol: float = 1e-9) -> np.ndarray | None:
    """Closed form in 2D for any number of cones: the feasible unit direction nearest in
    angle to ``v`` (or, with ``sense = +1 / -1``, the first feasible one met turning ``v``
    counter-clockwise / clockwise); ``v`` itself whenever it is feasible.

    Each cone allows an arc of half-width ``pi - phi`` centred on ``-w``; the feasible set
    is the intersection of the arcs, whose nearest point to ``v`` is ``v`` itself or an
    arc end point. Returns None when the arcs do not intersect.

    Parameters
    ----------
    v
        Desired unit direction, shape (2,).
    ws, phis
        Obstacle unit vectors, shape (m, 2), and their angles, shape (m,), radians.
    """
    v = _unit(v)
    ws = np.asarray(ws, float).reshape(-1, 2)
    phis = np.broadcast_to(np.asarray(phis, float), (len(ws),))
    if feasible(v, ws, phis, tol):
        return v
    centre = np.arctan2(-ws[:, 1], -ws[:, 0])
    half = np.pi - phis
    shrink = 1e-9  # end points are moved this far inside their own arc
    cand = np.concatenate([centre + half - shrink, centre - half + shrink])
    dirs = np.stack([np.cos(cand), np.sin(cand)], axis=1)
    ok = (dirs @ ws.T - np.cos(phis)[None, :] <= tol).all(axis=1)
    if not ok.any():
        return None
    t0 = np.arctan2(v[1], v[0])
    delta = np.mod(cand[ok] - t0 + np.pi, 2 * np.pi) - np.pi  # signed, in [-pi, pi)
    if sense == 0:
        k = int(np.argmin(np.abs(delta)))
    else:
        k = int(np.argmin(np.mod(sense * delta, 2 * np.pi)))
    return dirs[ok][k]


# -- attitude keep-out cones (chapter 4, 4.4.13 / 4.4.14) ---------------------------------
# A camera fixed in a spacecraft's body (unit ``c``, body frame) must stay at least
# ``theta`` from a unit obstacle vector ``y`` given in the inertial frame. With the
# quaternion conventions of trajopt.maths.quaternion (q maps body vectors to the inertial frame,
# A(q) the attitude matrix inertial -> body) the camera's inertial direction is A(q)^T c,
# and for unit q
#
#     (A(q)^T c) . y - cos(theta) = c^T A(q) y - cos(theta) q^T q = q^T At q     (4.4.13)
#
# with At = [[A, b], [b^T, d]] and, expanding A(q) = (q4^2 - qb.qb) I + 2 qb qb^T
# - 2 q4 [qb x] and using c^T (qb x y) = qb . (y x c):
#
#     A = c y^T + y c^T - (c . y + cos theta) I,   b = c x y,   d = c . y - cos theta.
#
# The thesis prints d without "- cos theta" and b = -(c x y): its b belongs to the opposite
# quaternion convention, its d is a typo (SPEC item 3; both are property-tested against the
# constraint's own value). The eigenvalues of At are 1 - cos theta and -1 - cos theta
# (each twice), so mu I + At is positive semidefinite for mu >= 1 + cos theta, and
#
#     q^T (mu I + At) q <= mu                                                    (4.4.14)
#
# (LMI [[mu, q^T], [q, (mu I + At)^-1]] >= 0, or exactly the SOC ||S q|| <= sqrt(mu) with
# S^T S = mu I + At) is convex in q. On unit q it is (4.4.13); for |q| >= 1 -- the
# unnormalised Euler step q + dt/2 Pi(q) w of a unit q -- it implies q^T At q <= 0, so
# the normalised q meets the cone too (attitude_normalised_cone_holds).


def attitude_cone_matrix(camera_body: np.ndarray, obstacle: np.ndarray, theta: float
                         ) -> np.ndarray:
    """``Ã`` of (4.4.13), shape (4, 4): ``qᵀ Ã q = rotate(q, c)·y − cos θ`` for unit q.

    Parameters
    ----------
    camera_body
        Unit camera axis in the body frame, shape (3,).
    obstacle
        Unit obstacle vector in the inertial frame, shape (3,).
    theta
        Required angle between the two, radians.
    """
    c, y = _unit(camera_body), _unit(obstacle)
    cy = float(c @ y)
    ct = float(np.cos(theta))
    out = np.empty((4, 4))
    out[:3, :3] = np.outer(c, y) + np.outer(y, c) - (cy + ct) * np.eye(3)
    out[:3, 3] = out[3, :3] = cross(c, y)  # same bits as np.cross, faster
    out[3, 3] = cy - ct
    return out


def attitude_cone_shift(theta: float, margin: float = 0.1) -> float:
    """A shift ``mu = 1 + cos θ + margin`` making ``mu I + Ã`` positive definite (4.4.14)."""
    if margin <= 0:
        raise ValueError("margin must be positive (mu I + At must be positive definite)")
    return float(1.0 + np.cos(theta) + margin)


def attitude_cone_factor(At: np.ndarray, mu: float) -> np.ndarray:
    """Symmetric ``S`` with ``S S = mu I + Ã`` (shape (4, 4)); raises if not PSD."""
    vals, vecs = np.linalg.eigh(mu * np.eye(4) + At)
    if vals.min() < -1e-12:
        raise ValueError(f"mu = {mu} is too small: mu I + At has eigenvalue {vals.min():.3g}")
    return (vecs * np.sqrt(np.clip(vals, 0.0, None))) @ vecs.T


def attitude_cone_soc_rows(At: np.ndarray, mu: float) -> tuple[np.ndarray, np.ndarray]:
    """(4.4.14) as the SOC ``s = b − A q ∈ SOC(5)``: ``s_0 = √mu``, ``s_1.. = S q``.

    Returns (A, b) of shapes (5, 4), (5,).
    """
    A = np.zeros((5, 4))
    A[1:] = -attitude_cone_factor(At, mu)
    b = np.zeros(5)
    b[0] = np.sqrt(mu)
    return A, b


def attitude_cone_lmi_terms(At: np.ndarray, mu: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """LMI (4.4.14) ``[[mu, qᵀ], [q, (mu I + Ã)⁻¹]] ⪰ 0`` as ``F0 + Σ q_k F_k ⪰ 0``.

    Returns (F0, [F_1..F_4]), symmetric (5, 5) matrices.
    """
    F0 = np.zeros((5, 5))
    F0[0, 0] = mu
    F0[1:, 1:] = np.linalg.inv(mu * np.eye(4) + At)
    Fs = []
    for k in range(4):
        F = np.zeros((5, 5))
        F[0, 1 + k] = F[1 + k, 0] = 1.0
        Fs.append(F)
    return F0, Fs


def attitude_cone_lmi_holds(q: np.ndarray, At: np.ndarray, mu: float, tol: float = 1e-9
                            ) -> bool:
    """True when the LMI (4.4.14) matrix at ``q`` is PSD."""
    F0, Fs = attitude_cone_lmi_terms(At, mu)
    M = F0 + sum(qk * F for qk, F in zip(np.asarray(q, float), Fs, strict=True))
    return bool(np.linalg.eigvalsh(M).min() >= -tol)


def attitude_cone_soc_holds(q: np.ndarray, At: np.ndarray, mu: float, tol: float = 1e-9
                            ) -> bool:
    """True when ``||S q|| <= sqrt(mu)`` (the SOC form of (4.4.14))."""
    return bool(np.linalg.norm(attitude_cone_factor(At, mu) @ q) <= np.sqrt(mu) + tol)
