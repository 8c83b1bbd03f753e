"""Obstacle vectors of the attitude keep-out cones (thesis 4.4.2-4.4.3).

For a constraint of kind ``plume`` the obstacle vector of camera owner ``i`` is found by
intersecting the ray of thruster ``k`` of spacecraft ``j`` -- from ``j``'s position along
the thruster's inertial direction ``rotate(q_j, t_k)`` -- with the sphere of radius
``r_i`` around ``i``'s position (4.4.3). The entry point ``e`` gives the unit vector
``(e - x_i) / r_i``. No intersection (the ray misses, or the sphere lies behind the
thruster) means no constraint at that instant: the thesis's "set v_obs = -v_cam".
``camera`` constraints use the other spacecraft's camera direction itself (same frame,
4.5.2) and ``inertial`` ones a fixed vector.

Angles in radians, positions in metres, quaternions scalar-last (:mod:`trajopt.maths.quaternion`).
"""

from __future__ import annotations

import weakref

import numpy as np

from trajopt.families.attitudes import AttitudesProblem, ConeSpec
from trajopt.maths import quaternion as qt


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
    shape (..., len(p.cones)) for attitudes ``q`` of shape (..., n, 4) (any leading axes,
    e.g. the frames of a whole run); ``+inf`` for an inactive constraint."""
    return geometry(p).margins(q)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot products over the last axis, shape (...). Computed as stacked (1 x 3)(3 x 1)
    matrix products of contiguous rows, which NumPy hands to the same BLAS dot kernel as
    ``a @ b`` for two vectors: the vectorised cones get the same bits as the per-cone
    functions above (and so the relax method the same answers as before)."""
    a, b = np.broadcast_arrays(a, b)
    return np.matmul(np.ascontiguousarray(a)[..., None, :],
                     np.ascontiguousarray(b)[..., :, None])[..., 0, 0]


class ConeGeometry:
    """The keep-out constraints of a problem as arrays, evaluated for all cones (and any
    number of team attitudes) at once; the vectorised twin of :func:`obstacle_vector`
    and :func:`active_cones` (same values up to round-off, tested).

    Built once per problem (:func:`geometry` caches it). Row ``k`` of every array belongs
    to ``p.cones[k]``.
    """

    def __init__(self, p: AttitudesProblem) -> None:
        self.problem = p
        cones = p.cones
        m = len(cones)
        kinds = [c.kind for c in cones]
        self.plume = np.array([k == "plume" for k in kinds], bool)
        self.inertial = np.array([k == "inertial" for k in kinds], bool)
        self.attitude = np.array([k == "attitude" for k in kinds], bool)
        self.i = np.array([c.i for c in cones], int)
        self.j = np.array([c.j for c in cones], int)
        #: spacecraft whose attitude turns the source vector (its owner for inertial ones)
        self.turned_by = np.where(self.j >= 0, self.j, self.i)
        self.angle = np.array([c.angle for c in cones], float)
        self.camera = np.zeros((m, 3))  # camera axis of the owner, body frame
        self.source = np.zeros((m, 3))  # thruster / other camera (body) or inertial vector
        self.origin = np.zeros((m, 3))  # plume: the thruster's spacecraft's position
        self.centre = np.zeros((m, 3))  # plume: the camera owner's position
        self.radius = np.ones(m)  # plume: the owner's sphere radius
        for k, c in enumerate(cones):
            own = p.spacecraft[c.i]
            if c.kind != "attitude":
                self.camera[k] = own.cameras[c.camera]
            if c.kind == "inertial":
                self.source[k] = c.vector
            elif c.kind == "camera":
                self.source[k] = p.spacecraft[c.j].cameras[c.source]
            elif c.kind == "plume":
                src = p.spacecraft[c.j]
                self.source[k] = src.thrusters[c.source].direction
                self.origin[k], self.centre[k] = src.position, own.position
                self.radius[k] = own.sphere_radius
        self._any_plume, self._any_inertial = bool(self.plume.any()), bool(self.inertial.any())
        self._any_attitude = bool(self.attitude.any())
        self._plume_idx = np.flatnonzero(self.plume)
        self._mm = self.origin[self._plume_idx] - self.centre[self._plume_idx]  # m of 4.4.3
        self._mm2 = _dot(self._mm, self._mm)

    def subset(self, rows: np.ndarray) -> ConeGeometry:
        """The same geometry restricted to the cones ``rows`` (indices into ``p.cones``):
        row ``r`` of the subset is cone ``rows[r]``. Every evaluation is row by row, so
        the subset's values are the full geometry's bit for bit, at ``len(rows) / m`` of
        the work (relax judges one spacecraft's cones at a time)."""
        rows = np.asarray(rows, int)
        out = object.__new__(ConeGeometry)
        out.problem = self.problem
        for name in ("plume", "inertial", "attitude", "i", "j", "turned_by", "angle",
                     "camera", "source", "origin", "centre", "radius"):
            setattr(out, name, getattr(self, name)[rows])
        out._any_plume, out._any_inertial = bool(out.plume.any()), bool(out.inertial.any())
        out._any_attitude = bool(out.attitude.any())
        out._plume_idx = np.flatnonzero(out.plume)
        out._mm = out.origin[out._plume_idx] - out.centre[out._plume_idx]
        out._mm2 = _dot(out._mm, out._mm)
        return out

    def obstacles(self, q: np.ndarray, inflate: float = 1.0
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Obstacle vectors of every cone at attitudes ``q`` (..., n, 4): unit vectors
        (..., m, 3) and whether each constraint is active (..., m) (an ``attitude``
        constraint has no vector and counts as inactive here; see :meth:`margins`)."""
        q = np.asarray(q, float)
        return self.obstacles_rows(q[..., self.turned_by, :], inflate)

    def obstacles_rows(self, q_src: np.ndarray, inflate: float = 1.0
                       ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`obstacles` given, per cone, the attitude of the spacecraft that turns
        its source vector (``q_src`` (..., m, 4), row ``k`` = ``q[turned_by[k]]``)."""
        y = qt.rotate(q_src, self.source)
        if self._any_inertial:
            y[..., self.inertial, :] = self.source[self.inertial]
        active = np.broadcast_to(~self.attitude, y.shape[:-1]).copy()
        if self._any_plume:
            pl = self._plume_idx
            d = y[..., pl, :]
            d = d / np.sqrt(_dot(d, d))[..., None]
            r = self.radius[pl] * inflate
            b = _dot(self._mm, d)
            c = self._mm2 - r**2
            disc = b * b - c
            root = np.sqrt(np.maximum(disc, 0.0))
            s = np.where(c > 0, -b - root, -b + root)
            y[..., pl, :] = (self._mm + s[..., None] * d) / r[:, None]
            active[..., pl] = (disc >= 0) & (s >= 0)
        return y, active

    def margins(self, q: np.ndarray, inflate: float = 1.0) -> np.ndarray:
        """:func:`cone_margins` for attitudes ``q`` (..., n, 4): shape (..., m), rad; with
        ``inflate`` > 1 plume rays meet spheres that many times larger (a cone about to
        switch on)."""
        q = np.asarray(q, float)
        return self.margins_rows(q[..., self.i, :], q[..., self.turned_by, :], inflate)

    def margins_rows(self, q_own: np.ndarray, q_src: np.ndarray, inflate: float = 1.0
                     ) -> np.ndarray:
        """:meth:`margins` given, per cone ``k``, the attitude of its camera's owner
        (``q_own[..., k, :]`` = ``q[i[k]]``) and of the spacecraft that turns its source
        (``q_src[..., k, :]`` = ``q[turned_by[k]]``), shapes (..., m, 4): so every
        spacecraft's cones can be judged against a different team in one evaluation
        (relax judges each spacecraft's candidates with the others held)."""
        y, active = self.obstacles_rows(q_src, inflate)
        cam = qt.rotate(q_own, self.camera)
        dots = np.clip(_dot(cam, y), -1.0, 1.0)
        out = np.where(active, np.arccos(dots) - self.angle, np.inf)
        if self._any_attitude:
            a = self.attitude
            out[..., a] = qt.angle_between(q_own[..., a, :], q_src[..., a, :]) \
                - self.angle[a]
        return out

    def owner_trial_margins(self, q_own: np.ndarray, q_team: np.ndarray) -> np.ndarray:
        """Margins (..., m) of every cone when its camera's owner ``i`` takes its own
        trial attitude ``q_own[..., i, :]`` and every other spacecraft holds ``q_team``
        (both (..., n, 4)): row ``k`` is what :meth:`margins` gives for ``q_team`` with
        row ``i[k]`` replaced by ``q_own[..., i[k], :]``."""
        own = q_own[..., self.i, :]
        src = np.where((self.turned_by != self.i)[:, None],
                       q_team[..., self.turned_by, :], own)
        return self.margins_rows(own, src)

    def active(self, q: np.ndarray, inflate: float = 1.0
               ) -> list[list[tuple[ConeSpec, np.ndarray]]]:
        """:func:`active_cones` ``(p, q, i, inflate)`` for every spacecraft ``i`` at once
        (the obstacle vectors are found once): entry ``i`` is the same list, in the same
        order. ``q`` has shape (n, 4)."""
        y, on = self.obstacles(q)
        grow = inflate > 1.0 and self._any_plume
        if grow:
            ya, on_a = self.obstacles(q, inflate)
        out: list[list[tuple[ConeSpec, np.ndarray]]] = [[] for _ in self.problem.spacecraft]
        for k, cone in enumerate(self.problem.cones):
            if self.attitude[k]:
                continue
            if on[k]:
                out[cone.i].append((cone, y[k]))
            if grow and self.plume[k] and on_a[k] and (
                    not on[k] or np.abs(ya[k] - y[k]).max() > 1e-12):
                out[cone.i].append((cone, ya[k]))
        return out


_GEOMETRY: weakref.WeakKeyDictionary[AttitudesProblem, ConeGeometry] = \
    weakref.WeakKeyDictionary()


def geometry(p: AttitudesProblem) -> ConeGeometry:
    """The :class:`ConeGeometry` of ``p``, built on first use and kept while ``p`` lives
    (problems are frozen, so it never goes stale)."""
    g = _GEOMETRY.get(p)
    if g is None:
        g = _GEOMETRY[p] = ConeGeometry(p)
    return g


#: Largest rotation of any attitude between two points of the motion that
#: :func:`min_margin_on_motion` evaluates, rad.
MOTION_STEP = float(np.radians(0.2))


def segment_margins(p: AttitudesProblem, q: np.ndarray, max_step: float = MOTION_STEP
                    ) -> np.ndarray:
    """The smallest margin (rad, :func:`cone_margins`; inf where a cone is never active)
    of every cone on every interval of the shortest-arc slerp motion through the samples
    ``q`` (K, n, 4), both ends included: shape (K - 1, len(p.cones)). The sub-steps are
    those of :func:`min_margin_on_motion`, whose answer is this array's minimum."""
    g = geometry(p)
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    out = np.full((max(len(q) - 1, 0), len(p.cones)), np.inf)
    for k, (a, b) in enumerate(zip(q[:-1], q[1:], strict=True)):
        dot = np.sum(a * b, axis=-1)
        b = np.where(dot[:, None] < 0, -b, b)  # the shorter arc
        half = np.arccos(np.clip(np.abs(dot), 0.0, 1.0))  # half of each rotation angle
        m = max(1, int(np.ceil(2 * half.max() / max_step)))
        s = np.linspace(0.0, 1.0, m + 1)[:, None, None]
        h = half[None, :, None]
        tiny = h < 1e-9
        sin_h = np.where(tiny, 1.0, np.sin(h))
        frames = (np.where(tiny, 1 - s, np.sin((1 - s) * h) / sin_h) * a
                  + np.where(tiny, s, np.sin(s * h) / sin_h) * b)
        frames /= np.linalg.norm(frames, axis=-1, keepdims=True)
        out[k] = g.margins(frames).min(axis=0)
    return out


def min_margin_on_motion(p: AttitudesProblem, q: np.ndarray, max_step: float = MOTION_STEP
                         ) -> tuple[float, int]:
    """The planners' own check of a trajectory between its samples: the smallest cone
    margin (rad, :func:`cone_margins`) over the shortest-arc slerp motion through the
    samples ``q`` (K, n, 4), and the index into ``p.cones`` where it occurs (-1 when no
    cone is ever active). Each interval is cut into equal slerp sub-steps so that no
    attitude turns more than ``max_step`` rad between evaluated points.

    Independent of the judge's (:mod:`trajopt.maths.keep_out`) on purpose: the two are
    compared in the tests, and a planner never certifies its plan with the judge's code.
    """
    if not p.cones:
        return np.inf, -1
    q = np.asarray(q, float)
    seg = segment_margins(p, q if len(q) > 1 else np.stack([q[0], q[0]]), max_step)
    per_cone = seg.min(axis=0)
    where = int(np.argmin(per_cone))
    best = float(per_cone[where])
    return (best, where) if np.isfinite(best) else (np.inf, -1)
