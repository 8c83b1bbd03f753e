"""Obstacle vectors of the attitude keep-out cones (thesis 4.4.2-4.4.3).

For a constraint of kind ``plume`` the obstacle vector of camera owner ``i`` is found by
intersecting the ray of thruster ``k`` of spacecraft ``j`` -- from ``j``'s position along
the thruster's inertial direction ``rotate(q_j, t_k)`` -- with the sphere of radius
``r_i`` around ``i``'s position (4.4.3). The entry point ``e`` gives the unit vector
``(e - x_i) / r_i``. No intersection (the ray misses, or the sphere lies behind the
thruster) means no constraint at that instant: the thesis's "set v_obs = -v_cam".
``camera`` constraints use the other spacecraft's camera direction itself (same frame,
4.5.2) and ``inertial`` ones a fixed vector.

Angles in radians, positions in metres, quaternions scalar-last (:mod:`trajopt.quaternion`).
"""

from __future__ import annotations

import numpy as np

from .. import quaternion as qt
from ..families.attitudes import AttitudesProblem, ConeSpec


def ray_sphere_entry(origin: np.ndarray, direction: np.ndarray, centre: np.ndarray,
                     radius: float) -> np.ndarray | None:
    """Unit vector from ``centre`` to where the ray ``origin + s d`` (s >= 0) enters the
    sphere, or None when it misses (Eberly 2001). Shapes (3,); ``d`` need not be unit.

    An origin inside the sphere gives the exit point (the plume leaves through it).
    """
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    m = np.asarray(origin, float) - np.asarray(centre, float)
    b = float(m @ d)
    c = float(m @ m) - radius**2
    disc = b * b - c
    if disc < 0:
        return None
    root = np.sqrt(disc)
    s = -b - root if c > 0 else -b + root
    if s < 0:
        return None
    return (m + s * d) / radius


def obstacle_vector(p: AttitudesProblem, cone: ConeSpec, q: np.ndarray, inflate: float = 1.0
                    ) -> np.ndarray | None:
    """The inertial unit obstacle vector of ``cone`` for team attitudes ``q`` (n, 4), or
    None when the constraint is inactive. ``inflate`` > 1 intersects plume rays with a
    sphere that many times larger (a planner's anticipation of plumes about to arrive)."""
    if cone.kind == "inertial":
        return np.asarray(cone.vector, float)
    src = p.spacecraft[cone.j]
    if cone.kind == "camera":
        return qt.rotate(q[cone.j], src.cameras[cone.source])
    own = p.spacecraft[cone.i]
    d = qt.rotate(q[cone.j], src.thrusters[cone.source].direction)
    return ray_sphere_entry(src.position, d, own.position, own.sphere_radius * inflate)


def active_cones(p: AttitudesProblem, q: np.ndarray, i: int | None = None,
                 inflate: float = 1.0) -> list[tuple[ConeSpec, np.ndarray]]:
    """(cone, obstacle vector) for every active constraint (of spacecraft ``i`` only, when
    given) at attitudes ``q`` (n, 4). With ``inflate`` > 1 a plume that meets the
    inflated sphere adds its (anticipated) obstacle vector as well."""
    out = []
    for cone in p.cones:
        if (i is not None and cone.i != i) or cone.kind == "attitude":
            continue
        y = obstacle_vector(p, cone, q)
        if y is not None:
            out.append((cone, y))
        if inflate > 1.0 and cone.kind == "plume":
            ya = obstacle_vector(p, cone, q, inflate)
            if ya is not None and (y is None or np.abs(ya - y).max() > 1e-12):
                out.append((cone, ya))
    return out


def separations(p: AttitudesProblem, q: np.ndarray, i: int
                ) -> list[tuple[ConeSpec, np.ndarray]]:
    """(cone, other spacecraft's attitude (4,)) for the ``attitude`` constraints of ``i``."""
    return [(c, q[c.j]) for c in p.cones if c.kind == "attitude" and c.i == i]


def cone_margins(p: AttitudesProblem, q: np.ndarray) -> np.ndarray:
    """Angle between camera and obstacle vector (or, for ``attitude`` constraints, the
    rotation angle between the two attitudes) minus the required angle, per cone, rad,
    shape (len(p.cones),); ``+inf`` for an inactive constraint."""
    out = np.full(len(p.cones), np.inf)
    for k, cone in enumerate(p.cones):
        if cone.kind == "attitude":
            out[k] = float(qt.angle_between(q[cone.i], q[cone.j])) - cone.angle
            continue
        y = obstacle_vector(p, cone, q)
        if y is None:
            continue
        cam = qt.rotate(q[cone.i], p.spacecraft[cone.i].cameras[cone.camera])
        out[k] = np.arccos(np.clip(cam @ y, -1.0, 1.0)) - cone.angle
    return out
