"""Plume cones that never appear around a camera: both sides of every camera/plume pair.

The keep-out cone of camera ``c`` of spacecraft ``i`` against the plume of thruster ``t``
of spacecraft ``j`` exists only while the plume ray meets ``i``'s sphere (4.4.3), and its
obstacle vector moves several times faster than ``j`` turns (a ray at distance ``D``
sweeping at ``ω`` moves its entry point at about ``ω D / r``, unboundedly near grazing).
A cone can therefore *appear* with the camera already inside it, or sweep onto a camera
faster than any spacecraft can turn: no program of ``i`` alone can then be feasible
(issue 17). Two changes make holding or braking admissible again (docs/attitudes.md,
"Why relax does not give up"):

1. **Continuous cones for the camera (i's side).** The obstacle vector is extended past
   the grazing ray: for a ray that misses by ``r < b <= zone r`` (and whose sphere lies
   ahead) it is the unit vector from ``x_i`` towards the ray's closest approach, equal to
   the grazing entry point at ``b = r``; the required angle ramps from 0 at ``b = zone r``
   to its full value at ``b = r``. The constraint now varies continuously with ``j``'s
   attitude instead of switching on at full size.
2. **The plume's owner shares the duty (j's side).** ``j``'s program keeps its thruster
   out of the directions whose rays would put a cone on ``i``'s camera: the keep-out
   function ``G(d) = y(d)·c_i − cos(angle(d))`` (``y`` the extended obstacle vector of
   plume direction ``d``, ``c_i`` the camera's predicted inertial axis) is linearised at
   ``j``'s predicted direction ``d0``: ``g·d <= g·d0 − G(d0) − |g| β_j`` with ``β_j`` the
   angle ``j`` needs to stop. A linear bound on a body vector's inertial direction is a
   Q-CAC cone (``d·v <= cos φ`` with ``v = g/|g|``), so it enters ``j``'s convex program
   like any camera cone (body vector = the thruster).

Angles in radians, lengths in metres, quaternions scalar-last.
"""

from __future__ import annotations

import numpy as np

from trajopt.families.attitudes import AttitudesProblem, ConeSpec
from trajopt.maths import quaternion as qt

#: Points sampled along a plume's stopping path.
_PATH_SAMPLES = 8
#: Directions sampled on the ring ``span`` away from the plume (its motion may turn).
_TURN_RING = 8
#: Finite-difference step of the linearisation (rad of plume direction): a secant over
#: about a degree, which also smooths the square-root growth of the entry point at grazing.
FD_STEP = 0.01


def extended_obstacle(origin: np.ndarray, centre: np.ndarray, radius: float,
                      d: np.ndarray, zone: float) -> tuple[np.ndarray, float] | None:
    """(unit obstacle vector, ramp weight in [0, 1]) of the ray ``origin + s d`` for the
    sphere (``centre``, ``radius``), or None when no constraint applies (the sphere is
    behind the thruster, or the ray misses by more than ``zone * radius``).

    Inside the sphere's shadow (miss distance ``b <= r``) this is the entry point of
    4.4.3 (the exit point from an origin inside the sphere) with weight 1; for
    ``r < b < zone r`` it is the direction of closest approach with weight
    ``(zone r − b) / ((zone − 1) r)``.
    """
    d = np.asarray(d, float)
    d = d / np.linalg.norm(d)
    rel = np.asarray(centre, float) - np.asarray(origin, float)
    s_c = float(d @ rel)
    b2 = max(float(rel @ rel) - s_c * s_c, 0.0)
    inside = float(rel @ rel) < radius * radius
    if not inside and s_c <= 0:
        return None
    if b2 <= radius * radius:
        h = np.sqrt(radius * radius - b2)
        s = s_c - h if s_c - h >= 0 else s_c + h
        if s < 0:
            return None
        return (s * d - rel) / radius, 1.0
    b = np.sqrt(b2)
    if zone <= 1.0 or b >= zone * radius:
        return None
    return (s_c * d - rel) / b, float((zone * radius - b) / ((zone - 1.0) * radius))


def camera_cones(p: AttitudesProblem, q_pred: np.ndarray, i: int, zone: float
                 ) -> list[tuple[ConeSpec, np.ndarray, float]]:
    """(cone, obstacle vector, ramp weight) of every plume cone of spacecraft ``i`` at the
    team attitudes ``q_pred`` (n, 4), with the extended obstacle vectors (item 1)."""
    out = []
    me = p.spacecraft[i]
    for cone in p.cones:
        if cone.i != i or cone.kind != "plume":
            continue
        src = p.spacecraft[cone.j]
        d = qt.rotate(q_pred[cone.j], src.thrusters[cone.source].direction)
        hit = extended_obstacle(src.position, me.position, me.sphere_radius, d, zone)
        if hit is not None and hit[1] > 0:
            out.append((cone, hit[0], hit[1]))
    return out


def _keep_out_value(origin, centre, radius, d, cam, angle, zone) -> float | None:
    hit = extended_obstacle(origin, centre, radius, d, zone)
    if hit is None:
        return None
    y, w = hit
    return float(y @ cam - np.cos(w * angle))


def _tangent_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.eye(3)[int(np.argmin(np.abs(d)))]
    e1 = qt.cross(d, a)
    e1 /= np.linalg.norm(e1)
    return e1, qt.cross(d, e1)


def thruster_bound(origin: np.ndarray, centre: np.ndarray, radius: float, d0: np.ndarray,
                   cam: np.ndarray, angle: float, zone: float, brake: float
                   ) -> tuple[np.ndarray, float] | None:
    """The linearised keep-out of item 2 for plume direction ``d0`` (unit, inertial) of
    the thruster at ``origin`` against the camera ``cam`` (unit, inertial) of the
    spacecraft at ``centre``: (unit ``v``, ``cos φ``) meaning ``d·v <= cos φ``, or None
    when it cannot bind (the ray is far from the sphere, or the bound is slack on the
    whole sphere of directions). ``angle`` is the required angle (rad) and ``brake`` the
    thruster's stopping angle (rad)."""
    d0 = np.asarray(d0, float) / np.linalg.norm(d0)
    rel = np.asarray(centre, float) - np.asarray(origin, float)
    s_c = float(d0 @ rel)
    dist2 = float(rel @ rel)
    reach = zone * radius + np.sqrt(dist2) * FD_STEP  # the largest miss that can matter
    if dist2 > radius * radius and (s_c <= -reach or dist2 - s_c * s_c > reach * reach):
        return None
    e1, e2 = _tangent_basis(d0)
    g0 = _keep_out_value(origin, centre, radius, d0, cam, angle, zone)
    samples = []
    for e in (e1, e2):
        vals = [_keep_out_value(origin, centre, radius,
                                np.cos(FD_STEP) * d0 + sgn * np.sin(FD_STEP) * e, cam,
                                angle, zone) for sgn in (1.0, -1.0)]
        samples.append(vals)
    if g0 is None and all(v is None for pair in samples for v in pair):
        return None
    base = g0 if g0 is not None else -1.0 - np.cos(angle)
    grad = np.zeros(3)
    for e, (plus, minus) in zip((e1, e2), samples, strict=True):
        plus = base if plus is None else plus
        minus = base if minus is None else minus
        grad += (plus - minus) / (2 * np.sin(FD_STEP)) * e
    norm = float(np.linalg.norm(grad))
    if norm < 1e-9:
        return None
    cos_phi = (float(grad @ d0) - base) / norm - brake
    if cos_phi >= 1.0:
        return None
    return grad / norm, cos_phi


def thruster_bounds(p: AttitudesProblem, q_pred: np.ndarray, j: int, zone: float,
                    extra: np.ndarray, brake: float) -> list[tuple[ConeSpec, np.ndarray, float]]:
    """(cone, v, cos φ) for every plume cone whose thruster belongs to ``j`` (item 2),
    at the predicted attitudes ``q_pred`` (n, 4); ``extra[i]`` (rad) is added to the
    required angle of the cones of camera owner ``i``, ``brake`` (rad) is ``j``'s
    stopping angle."""
    out = []
    src = p.spacecraft[j]
    for cone in p.cones:
        if cone.kind != "plume" or cone.j != j:
            continue
        own = p.spacecraft[cone.i]
        d0 = qt.rotate(q_pred[j], src.thrusters[cone.source].direction)
        cam = qt.rotate(q_pred[cone.i], own.cameras[cone.camera])
        b = thruster_bound(src.position, own.position, own.sphere_radius, d0, cam,
                           cone.angle + float(extra[cone.i]), zone, brake)
        if b is not None:
            out.append((cone, b[0], b[1]))
    return out



def _extended_many(rel: np.ndarray, radius: np.ndarray, d: np.ndarray, zone: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`extended_obstacle` for many rays at once: ``rel`` (..., 3) = centre − origin,
    ``radius`` (...,), unit ``d`` (..., 3). Returns (y (..., 3), weight (...,), valid)."""
    s_c = np.einsum("...k,...k->...", d, rel)
    dist2 = np.einsum("...k,...k->...", rel, rel)
    b2 = np.maximum(dist2 - s_c * s_c, 0.0)
    r2 = radius * radius
    inside = dist2 < r2
    hit = b2 <= r2
    h = np.sqrt(np.maximum(r2 - b2, 0.0))
    s = np.where(s_c - h >= 0, s_c - h, s_c + h)
    b = np.sqrt(b2)
    near = ~hit & (zone > 1.0) & (b < zone * radius)
    valid = (inside | (s_c > 0)) & ((hit & (s >= 0)) | near)
    scale = np.where(hit, radius, np.maximum(b, 1e-300))
    y = (np.where(hit, s, s_c)[..., None] * d - rel) / scale[..., None]
    wt = np.where(hit, 1.0, (zone * radius - b) / max(zone - 1.0, 1e-300) / radius)
    return y, np.where(valid, wt, 0.0), valid


class PlumeField:
    """Every camera/plume pair of a problem as arrays, evaluated once per step: the
    vectorised twin of :func:`camera_cones` and :func:`thruster_bounds` (same values up
    to round-off, tested)."""

    def __init__(self, p: AttitudesProblem) -> None:
        self.problem = p
        self.index = [k for k, c in enumerate(p.cones) if c.kind == "plume"]
        cones = [p.cones[k] for k in self.index]
        self.cones = cones
        self.i = np.array([c.i for c in cones], int)
        self.j = np.array([c.j for c in cones], int)
        sc = p.spacecraft
        self.camera = np.array([sc[c.i].cameras[c.camera] for c in cones]).reshape(-1, 3)
        self.thruster = np.array([sc[c.j].thrusters[c.source].direction for c in cones]
                                 ).reshape(-1, 3)
        self.rel = np.array([sc[c.i].position - sc[c.j].position for c in cones]
                            ).reshape(-1, 3)
        self.radius = np.array([sc[c.i].sphere_radius for c in cones], float)
        self.angle = np.array([c.angle for c in cones], float)
        self.of_camera = [np.flatnonzero(self.i == i) for i in range(p.n)]
        self.of_owner = [np.flatnonzero(self.j == j) for j in range(p.n)]

    def update(self, q_pred: np.ndarray, zone: float) -> None:
        """Evaluate at the predicted team attitudes ``q_pred`` (n, 4)."""
        self.zone = zone
        if not self.cones:
            return
        d = qt.rotate(q_pred[self.j], self.thruster)
        self.d = d / np.linalg.norm(d, axis=1, keepdims=True)
        cam = qt.rotate(q_pred[self.i], self.camera)
        self.cam = cam / np.linalg.norm(cam, axis=1, keepdims=True)
        self.y, self.wt, self.valid = _extended_many(self.rel, self.radius, self.d, zone)

    def camera_cones(self, i: int) -> list[tuple[ConeSpec, np.ndarray, float]]:
        """:func:`camera_cones` ``(p, q_pred, i, zone)``."""
        ks = self.of_camera[i] if self.cones else []
        return [(self.cones[k], self.y[k], float(self.wt[k])) for k in ks
                if self.valid[k] and self.wt[k] > 0]

    def _owned(self, j: int, q_j: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        ks = self.of_owner[j]
        if q_j is None:
            return ks, self.d[ks]
        d = qt.rotate(q_j, self.thruster[ks])
        return ks, d / np.linalg.norm(d, axis=-1, keepdims=True)

    def owner_excess(self, j: int, q_j: np.ndarray, extra: float) -> float:
        """Largest keep-out value ``G`` (cosine; > 0 = a camera inside its ramped cone
        with ``extra`` rad added) over the plumes of ``j`` at its attitude ``q_j``."""
        if not self.cones or not self.of_owner[j].size:
            return -np.inf
        ks, d = self._owned(j, q_j)
        y, wt, valid = _extended_many(self.rel[ks], self.radius[ks], d, self.zone)
        g = np.einsum("kc,kc->k", y, self.cam[ks]) - np.cos(wt * (self.angle[ks] + extra))
        return float(np.max(np.where(valid, g, -np.inf)))

    def thruster_bounds(self, j: int, extra: np.ndarray, brake: float,
                        q_j: np.ndarray | None = None, w_inertial: np.ndarray | None = None,
                        span: float = 0.0) -> list[tuple[ConeSpec, np.ndarray, float]]:
        """:func:`thruster_bounds` ``(p, q_pred, j, zone, extra, brake)``; linearised at
        ``j``'s attitude ``q_j`` instead of its predicted one when given.

        With ``j``'s inertial rate ``w_inertial`` (3,) rad/s and a stopping ``span`` (rad),
        the value ``G`` is taken as its largest along the plume's stopping path (each
        plume turned up to ``span`` along its current motion, sampled), not at ``d0``:
        the entry point of a grazing ray swings by ``acos(b / r)`` as the ray enters the
        sphere, which no linearisation at ``d0`` sees coming. The bound then stops the
        plume before its stopping path reaches the camera's cone; ``brake`` is then 0."""
        if not self.cones:
            return []
        ks, d0 = self._owned(j, q_j)
        if not ks.size:
            return []
        rel, r = self.rel[ks], self.radius[ks]
        s_c = np.einsum("kc,kc->k", d0, rel)
        dist2 = np.einsum("kc,kc->k", rel, rel)
        reach = self.zone * r + np.sqrt(dist2) * FD_STEP
        keep = (dist2 <= r * r) | ((s_c > -reach) & (dist2 - s_c * s_c <= reach * reach))
        ks, d0, rel, r = ks[keep], d0[keep], rel[keep], r[keep]
        if not ks.size:
            return []
        cam = self.cam[ks]
        angle = self.angle[ks] + extra[self.i[ks]]
        pick = np.eye(3)[np.argmin(np.abs(d0), axis=1)]
        e1 = np.cross(d0, pick)
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(d0, e1)
        c, s = np.cos(FD_STEP), np.sin(FD_STEP)
        dirs = np.stack([d0, c * d0 + s * e1, c * d0 - s * e1, c * d0 + s * e2,
                         c * d0 - s * e2])  # (5, m, 3)
        y, wt, valid = _extended_many(rel[None], r[None], dirs, self.zone)
        g = np.einsum("pkc,kc->pk", y, cam) - np.cos(wt * angle[None])
        base = np.where(valid[0], g[0], -1.0 - np.cos(angle))
        g = np.where(valid, g, base[None])
        if w_inertial is not None and span > 0:
            vel = np.cross(w_inertial[None], d0)
            speed = np.linalg.norm(vel, axis=1)
            mv = vel / np.maximum(speed, 1e-300)[:, None]
            ss = np.linspace(0.0, span, _PATH_SAMPLES + 1)[1:, None, None]
            path = np.cos(ss) * d0[None] + np.sin(ss) * mv[None]
            if _TURN_RING:  # the motion may turn: a ring of directions span away too
                ph = np.linspace(0, 2 * np.pi, _TURN_RING, endpoint=False)[:, None, None]
                ring = np.cos(span) * d0[None] + np.sin(span) * (
                    np.cos(ph) * e1[None] + np.sin(ph) * e2[None])
                path = np.concatenate([path, ring])
            yp, wp, vp = _extended_many(rel[None], r[None], path, self.zone)
            gp = np.einsum("pkc,kc->pk", yp, cam) - np.cos(wp * angle[None])
            worst = np.max(np.where(vp & (speed[None] > 1e-9), gp, -np.inf), axis=0)
            any_path = np.isfinite(worst)
            base = np.where(any_path, np.maximum(base, worst), base)
            valid = valid | any_path[None]
        any_valid = valid.any(axis=0)
        grad = ((g[1] - g[2])[:, None] * e1 + (g[3] - g[4])[:, None] * e2) / (2 * s)
        norm = np.linalg.norm(grad, axis=1)
        cos_phi = (np.einsum("kc,kc->k", grad, d0) - base) / np.maximum(norm, 1e-300) - brake
        out = []
        for n_, k in enumerate(ks):
            if any_valid[n_] and norm[n_] >= 1e-9 and cos_phi[n_] < 1.0:
                out.append((self.cones[k], grad[n_] / norm[n_], float(cos_phi[n_])))
        return out
