"""The reference keep-out geometry of attitude trajectories: the judge's
(:mod:`trajopt.metrics.attitudes`) and the loader's start checks
(:mod:`trajopt.families.attitudes.checks`), independent of the planners'.

The planners find obstacle vectors with :mod:`trajopt.formulations.attitudes_cones`; the
judge must not trust that code, so this module computes the same quantities from the
definitions with different formulas and libraries:

* attitudes act on body vectors through ``scipy.spatial.transform.Rotation.from_quat``
  (scalar-last, body -> inertial), not through :mod:`trajopt.maths.quaternion`;
* a plume ray ``x_j + s d`` (s >= 0, ``d`` the thruster's inertial direction) meets the
  sphere of radius ``r`` around ``x_i`` by closest approach: with ``s_c = (x_i − x_j)·d``
  and miss distance ``b² = |x_i − x_j|² − s_c²`` it misses when ``b > r``; otherwise the
  half chord is ``h = √(r² − b²)`` and the plume enters at ``s = s_c − h`` (or, from an
  origin inside the sphere, leaves at ``s = s_c + h``); ``s < 0`` means the sphere is behind
  the thruster. The obstacle vector is the unit vector from ``x_i`` to that point (4.4.3);
* motion between two samples is the shortest-arc slerp of every attitude (constant body
  rate), sampled finely enough that no attitude turns more than ``max_step`` per sub-step.

Everything works on plain arrays (a :class:`Cones` table built from a problem), so the
loader can use it too (:func:`inside_cones`). Angles in radians, lengths in metres,
quaternions scalar-last, shape (..., n, 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

#: Largest rotation of any attitude between two evaluated points of the motion, rad.
MAX_STEP = float(np.radians(0.2))


@dataclass(frozen=True)
class Cones:
    """Every camera/source pair of a team, as arrays (row ``k`` is one constraint).

    ``kind`` 0 = plume, 1 = camera of another spacecraft, 2 = inertial direction,
    3 = attitude separation (rotation angle between ``i`` and ``j``).
    ``i``/``j`` (m,) spacecraft, ``camera``/``source`` (m, 3) body vectors (``source``
    is the inertial vector for kind 2), ``origin``/``centre`` (m, 3) m, ``radius`` (m,)
    m, ``angle`` (m,) rad.
    """

    kind: np.ndarray
    i: np.ndarray
    j: np.ndarray
    camera: np.ndarray
    source: np.ndarray
    origin: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    angle: np.ndarray

    def __len__(self) -> int:
        return len(self.kind)


_KINDS = {"plume": 0, "camera": 1, "inertial": 2, "attitude": 3}


def cones_of(problem) -> Cones:
    """The :class:`Cones` of an ``attitudes`` problem, read from its spacecraft and
    ``cones`` specs (kinds, indices and angles only; the vectors from the spacecraft)."""
    sc = problem.spacecraft
    rows = []
    for c in problem.cones:
        own = sc[c.i]
        cam = own.cameras[c.camera] if c.kind != "attitude" else np.zeros(3)
        src, origin, centre = np.zeros(3), np.zeros(3), np.zeros(3)
        if c.kind == "plume":
            src = sc[c.j].thrusters[c.source].direction
            origin, centre = sc[c.j].position, own.position
        elif c.kind == "camera":
            src = sc[c.j].cameras[c.source]
        elif c.kind == "inertial":
            src = c.vector
        rows.append((_KINDS[c.kind], c.i, max(c.j, 0), cam, src, origin, centre,
                     own.sphere_radius, c.angle))
    if not rows:
        z = np.zeros((0, 3))
        return Cones(np.zeros(0, int), np.zeros(0, int), np.zeros(0, int), z, z, z, z,
                     np.zeros(0), np.zeros(0))
    cols = list(zip(*rows, strict=True))
    return Cones(*(np.array(col, dtype=int if k < 3 else float)
                   for k, col in enumerate(cols)))


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Body vectors ``v`` (..., 3) in the inertial frame for attitudes ``q`` (..., 4)."""
    q, v = np.asarray(q, float), np.asarray(v, float)
    shape = np.broadcast_shapes(q.shape[:-1], v.shape[:-1])
    qq = np.array(np.broadcast_to(q, shape + (4,)).reshape(-1, 4))
    vv = np.array(np.broadcast_to(v, shape + (3,)).reshape(-1, 3))
    return Rotation.from_quat(qq).apply(vv).reshape(shape + (3,))


def obstacle_vectors(cones: Cones, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit obstacle vectors (..., m, 3) and whether each is active (..., m) for team
    attitudes ``q`` (..., n, 4). Attitude separations are never "active" here."""
    q = np.asarray(q, float)
    kind = cones.kind
    turned = np.where(kind == 2, 0, cones.j)
    y = _rotate(q[..., turned, :], cones.source)
    y[..., kind == 2, :] = cones.source[kind == 2]
    active = np.broadcast_to(kind != 3, y.shape[:-1]).copy()
    pl = np.flatnonzero(kind == 0)
    if pl.size:
        d = y[..., pl, :]
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        rel = cones.centre[pl] - cones.origin[pl]  # x_i - x_j
        s_c = np.einsum("...k,...k->...", d, rel)
        b2 = np.einsum("...k,...k->...", rel, rel) - s_c ** 2
        r = cones.radius[pl]
        h = np.sqrt(np.maximum(r ** 2 - b2, 0.0))
        s = np.where(s_c - h >= 0, s_c - h, s_c + h)
        hit = (b2 <= r ** 2) & (s >= 0)
        point = cones.origin[pl] + s[..., None] * d  # where the plume crosses the sphere
        y[..., pl, :] = (point - cones.centre[pl]) / r[:, None]
        active[..., pl] = hit
    return y, active


def margins(cones: Cones, q: np.ndarray) -> np.ndarray:
    """Angle between camera and obstacle vector minus the required angle, per constraint,
    rad, shape (..., m) for attitudes ``q`` (..., n, 4); ``+inf`` where inactive. For an
    attitude separation: the rotation angle between the two attitudes minus its angle."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    y, active = obstacle_vectors(cones, q)
    cam = _rotate(q[..., cones.i, :], cones.camera)
    dots = np.einsum("...k,...k->...", cam, y) / np.maximum(
        np.linalg.norm(y, axis=-1) * np.linalg.norm(cam, axis=-1), 1e-300)
    out = np.where(active, np.arccos(np.clip(dots, -1.0, 1.0)) - cones.angle, np.inf)
    sep = np.flatnonzero(cones.kind == 3)
    if sep.size:
        a, b = q[..., cones.i[sep], :], q[..., cones.j[sep], :]
        # rotation angle of a* ⊗ b: 2 atan2(|vec|, |scal|), via scipy
        rel = (Rotation.from_quat(a.reshape(-1, 4)).inv()
               * Rotation.from_quat(b.reshape(-1, 4))).magnitude()
        out[..., sep] = rel.reshape(a.shape[:-1]) - cones.angle[sep]
    return out


def slerp_frames(q: np.ndarray, max_step: float = MAX_STEP) -> np.ndarray:
    """The motion between the samples ``q`` (K, n, 4): every interval cut into enough
    equal slerp sub-steps that no attitude turns more than ``max_step`` rad per sub-step.
    Returns the frames (F, n, 4), samples included, in time order."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    if len(q) < 2:
        return q
    a, b = q[:-1], q[1:]
    dot = np.einsum("kia,kia->ki", a, b)
    b = np.where(dot[..., None] < 0, -b, b)
    theta = np.arccos(np.clip(np.abs(dot), -1.0, 1.0))  # half the rotation angle
    out = [q[:1]]
    for k in range(len(a)):
        m = max(1, int(np.ceil(2 * theta[k].max() / max_step)))
        s = (np.arange(1, m + 1) / m)[:, None, None]
        th = theta[k][None, :, None]
        small = th < 1e-9
        sin = np.where(small, 1.0, np.sin(th))
        wa = np.where(small, 1 - s, np.sin((1 - s) * th) / sin)
        wb = np.where(small, s, np.sin(s * th) / sin)
        f = wa * a[k][None] + wb * b[k][None]
        out.append(f / np.linalg.norm(f, axis=-1, keepdims=True))
    return np.concatenate(out)


def min_margin_on_motion(cones: Cones, q: np.ndarray, max_step: float = MAX_STEP,
                         chunk: int = 2048) -> tuple[float, int]:
    """Smallest margin (rad) over the slerp motion through the samples ``q`` (K, n, 4),
    and the index of the constraint where it occurs (-1 when none was ever active)."""
    if not len(cones):
        return np.inf, -1
    frames = slerp_frames(q, max_step)
    best, where = np.inf, -1
    for s in range(0, len(frames), chunk):
        m = margins(cones, frames[s:s + chunk])
        k = int(np.argmin(m.min(axis=0)))
        v = float(m[:, k].min())
        if v < best:
            best, where = v, k
    return best, where


def inside_cones(cones: Cones, q: np.ndarray, tol: float = 0.0) -> list[tuple[int, float]]:
    """(constraint index, margin rad) of every constraint violated by more than ``tol``
    at the one team configuration ``q`` (n, 4)."""
    m = margins(cones, np.asarray(q, float)[None])[0]
    return [(int(k), float(m[k])) for k in np.flatnonzero(m < -tol)]
