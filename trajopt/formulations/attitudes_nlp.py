"""One nonlinear program over a horizon for the whole team (method ``nlp``), for Ipopt.

Knots ``k = 0..N`` with step ``h = horizon / N``; unknowns per spacecraft ``i``: attitudes
``q_k`` (4), body rates ``w_k`` (3), torques ``τ_k`` (3, k < N). The program::

    minimise  Σ_i Σ_k [ c_q (1 − (q_k^i · t^i)²) + c_w |w_k^i|² h + c_τ |τ_k^i|² h ]
              + c_N Σ_i [ (1 − (q_N^i · t^i)²) + |w_N^i|² ]
    s.t.      q_0 = q0, w_0 = w0
              |q_{k+1}|² = 1                                  exact unit norm
              vec(q_k* ⊗ q_{k+1}) = h/2 w_k scal(q_k* ⊗ q_{k+1})  (4.3.1), normalised
              w_{k+1} = w_k + h J⁻¹(τ_k − w_k × J w_k)         (4.3.3)
              |w_j| <= w_max, |τ_j| <= τ_max                   (bounds on the variables)
              rotate(q_k^i, c) · y_k − cos(θ + margin) <= 0     every active cone (4.2.1)
              (q_k^i · q_k^j)² <= cos²((φ + margin)/2)          attitude separation (4.5.2)

``t^i`` is the consensus target (the same as the relax method's; ``1 − (q·t)²`` is blind
to the sign of ``q``). The obstacle vector of a plume is the smooth entry point of the
thruster ray into the other spacecraft's sphere, ``y = (m + s d) / r`` with
``s = −m·d − sqrt((m·d)² − |m|² + r²)``, ``m`` the offset of the thruster's spacecraft and
``d = rotate(q_k^j, thruster)``, so it moves with the other spacecraft's attitude.

Where the ray misses the sphere there is no cone (the judge's and relax's geometry). The
smooth entry point extends to the ray's closest point, whose "cone" a feasible plan may
well cross (issue 17: relax's cone-free runs violated it by up to 0.15 in cosine, so the
warm start was infeasible and Ipopt stayed in restoration), so the constraint is relaxed
by ``MISS_GAIN`` times the squared miss beyond a grazing band ``MISS_BAND``: continuous
and once differentiable, exact while the ray meets the sphere, conservative in the band
(a ray first grazing a sphere makes its entry point appear at the tangent point and run
fast, which knots on either side cannot otherwise see), slack further out. Plume
constraints are imposed on an active set of (cone, knot) pairs: those whose ray meets a
slightly inflated sphere on the current iterate; after each solve the set grows by the
pairs the solution activates, and the
program is solved again from the previous solution (at most ``outer_iterations`` times).

**Safety between knots** (issue 11). Between knots every attitude moves on the slerp from
``q_k`` to ``q_{k+1}`` (the judge's motion), a rotation about the body axis ``w_k`` by
``φ = 2 atan(h |w_k| / 2)`` (the kinematics equation). A body vector ``v`` then runs along a
circle arc of length ``φ |w_k × v| / |w_k| <= h |w_k × v|``; every point of segment k lies
within half that length of one of its two ends. A keep-out ``angle(c, y) >= θ`` therefore
holds on the whole segment when it holds at both ends with the *knot margin*

    μ_k = (h / 2) (|w_k^i × c| + σ_k)

(the camera's half-sweep plus the source's, by the triangle inequality on the sphere):
``σ = 0`` for an inertial direction, ``|w_k^j × c_j|`` for another camera; for an attitude
separation the rotation-angle distance moves by at most ``h (|w^i| + |w^j|)/2`` per half
segment. These margins are exact bounds. A plume's obstacle vector (the entry point of the
thruster ray) turns ``s / (r cos ι)`` times faster than the plume (``s`` the entry
distance, ``ι`` the angle of incidence), without limit at grazing, so no finite margin in
the plume's rate bounds it; coupling even that first-order gain to the rate unknowns (or
fixing it at the previous solution's rates) made Ipopt stall on 4.5.4. Plume cones
therefore carry the camera's half-sweep only, and the source's motion is left to the
judge's dense check, which gates every answer: a plan that clips a plume between knots
gets the cone at every knot and a wider margin and is solved again, and is ``error`` if it
still clips one. Each (cone, knot k) pair is
imposed with the margin of segment k−1 and of segment k; knot 1 takes the *whole* sweep of
segment 0 (the start is only known to be outside the cone, not to have a margin). The
rates are unknowns, so the margin adapts: a plan may pass close to a cone slowly. Option
``knot_margin = false`` drops it (knots only, as before).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from trajopt.families.attitudes import AttitudesProblem, ConeSpec
from trajopt.formulations import local_hessian
from trajopt.formulations.attitudes_cones import geometry
from trajopt.maths import quaternion as qt
from trajopt.maths import quaternion_casadi as qc
from trajopt.models import dynamics as dyn


@dataclass
class Weights:
    """Objective weights (dimensionless; rates in rad/s, torques in N m)."""

    attitude: float = 1.0
    rate: float = 1.0
    torque: float = 10.0
    terminal: float = 50.0


@dataclass
class Layout:
    """Where every variable sits in the flat decision vector."""

    n: int
    N: int
    q: np.ndarray = field(init=False)  # (n, N+1, 4) indices
    w: np.ndarray = field(init=False)  # (n, N+1, 3)
    tau: np.ndarray = field(init=False)  # (n, N, 3)
    size: int = field(init=False)

    def __post_init__(self) -> None:
        n, N = self.n, self.N
        nq, nw, nt = n * (N + 1) * 4, n * (N + 1) * 3, n * N * 3
        self.q = np.arange(nq).reshape(n, N + 1, 4)
        self.w = nq + np.arange(nw).reshape(n, N + 1, 3)
        self.tau = nq + nw + np.arange(nt).reshape(n, N, 3)
        self.size = nq + nw + nt


def initial_guess(p: AttitudesProblem, lay: Layout, h: float) -> np.ndarray:
    """Slerp from each start to its target along the shorter arc; rates to match."""
    x = np.zeros(lay.size)
    targets = p.targets()
    for i in range(p.n):
        qs = np.array([qt.slerp(p.q0[i], targets[i], k / lay.N) for k in range(lay.N + 1)])
        qs = qt.align_signs(qs, p.q0[i])
        x[lay.q[i]] = qs
        for k in range(lay.N):
            d = qt.difference(qs[k + 1], qs[k])
            x[lay.w[i, k]] = np.clip(2 * d[:3] / (h * max(d[3], 1e-3)), -p.rate_limits[i],
                                     p.rate_limits[i])
        x[lay.w[i, 0]] = p.w0[i]
    return x


def guess_from_attitudes(p: AttitudesProblem, lay: Layout, h: float, q: np.ndarray
                         ) -> np.ndarray:
    """A start for the program from knot attitudes ``q`` (N+1, n, 4), scalar-last (e.g.
    another planner's run resampled): the start ``q0``/``w0`` at knot 0, each rate the one
    the kinematics needs to turn ``q_k`` into ``q_{k+1}`` (``vec(d) = h/2 w scal(d)``,
    ``d = q_k* ⊗ q_{k+1}``), each torque the one Euler's equations need for the next rate,
    both clipped to their boxes; the last rate is zero. Every dynamics equation then holds
    up to the clipping, so Ipopt starts near the feasible set instead of restoring it."""
    x = np.zeros(lay.size)
    for i in range(p.n):
        qs = qt.align_signs(np.asarray(q[:, i], float), p.q0[i])
        qs[0] = p.q0[i]
        W = np.zeros((lay.N + 1, 3))
        W[0] = p.w0[i]
        for k in range(1, lay.N):
            d = qt.difference(qs[k + 1], qs[k])
            d = -d if d[3] < 0 else d
            W[k] = np.clip(2 * d[:3] / (h * max(d[3], 1e-3)), -p.rate_limits[i],
                           p.rate_limits[i])
        J = np.asarray(p.inertias[i], float)
        T = np.clip(J * (W[1:] - W[:-1]) / h + np.cross(W[:-1], J * W[:-1]),
                    -p.torque_limits[i], p.torque_limits[i])
        x[lay.q[i]], x[lay.w[i]], x[lay.tau[i]] = qs, W, T
    return x


#: rad/s (times h/2): smooths |w × v| at rest (a sharper corner stalls Ipopt; it only
#: adds to the margin).
_SMOOTH = 1e-3


def _sweep(w: ca.SX, v: np.ndarray) -> ca.SX:
    """``|w × v|`` (rad/s) for body rate ``w`` and unit body vector ``v``, smoothed at 0."""
    c = ca.cross(w, ca.DM(np.asarray(v, float)))
    return ca.sqrt(ca.sumsqr(c) + _SMOOTH**2)


def _symbolic(*values: object) -> bool:
    """Whether any of ``values`` is a CasADi expression (else all are numbers)."""
    return any(isinstance(v, ca.SX) for v in values)


def _cos_keep(angle: ca.SX | float, mu: ca.SX | float) -> ca.SX | float:
    """``cos(angle + mu)`` with the sum capped at π (a margin never wraps the cone);
    ``angle`` or ``mu`` may be symbolic (a margin parameter, a knot margin)."""
    return ca.cos(ca.fmin(angle + mu, np.pi)) if _symbolic(angle, mu) else \
        np.cos(min(angle + mu, np.pi))


#: A plume ray that misses the sphere by less than this (``(dist² − r²)/r²``, ``dist``
#: the ray's distance from the sphere's centre: up to 1.2 r) still keeps the camera off
#: its closest point, as if it grazed: where a ray first grazes the sphere its entry point
#: (the tangent point) appears at once and then runs fast, so a cone entered there
#: between two knots is kept out by the knots on either side instead.
MISS_BAND = 0.44
#: Slack per squared unit of miss beyond the band (plus ``(b/r)²`` for a sphere behind
#: the thruster; squared, so the constraint stays once differentiable for Ipopt): 3.1
#: makes it hold whatever the camera does once the ray misses a sphere 1.5 times larger
#: (the planner's default ``inflate``).
MISS_GAIN = 3.1


#: Half-width of the grazing zone, as a fraction of ``r²`` of the discriminant ``raw =
#: (m·d)² − |m|² + r²`` of the ray-sphere intersection: ``sqrt(raw)`` is exact for ``raw
#: >= GRAZE r²`` (every ray passing within ``sqrt(1 − GRAZE) r`` = 0.975 r of the centre)
#: and a C1 cubic below (:func:`_entry_root`).
GRAZE = 0.05


def _entry_root(raw: ca.SX, r2: ca.SX | float) -> ca.SX:
    """``sqrt(raw)``, the half-chord of the ray in the sphere (``raw`` the discriminant,
    ``r2`` = r²), made once differentiable across grazing: exact for ``raw >= δ``
    (``δ = GRAZE r²``), ``sqrt(δ) (2u² − u³)`` with ``u = (raw/δ + 1)/2`` for ``|raw| < δ``
    (the cubic Hermite matching value and slope at ``raw = δ`` and flat at ``raw = −δ``),
    0 below (the ray's closest point, the grazing band's constraint). The exact root's
    slope ``1/(2 sqrt(raw))`` is unbounded at grazing and the clipped one has a kink at
    ``raw = 0``: from relax's cone-free warm start Ipopt then drove its barrier to 1e-11
    with inf_du 1e7 and spent every iteration in line search and restoration (issue 17:
    600 iterations without converging, where the C1 root converges in about 300)."""
    dl = GRAZE * r2
    u = (raw / dl + 1) / 2
    return ca.if_else(raw >= dl, ca.sqrt(ca.fabs(raw)),
                      ca.if_else(raw > -dl, ca.sqrt(dl) * (2 * u**2 - u**3), 0.0))


def _plume_base(p: AttitudesProblem, cone: ConeSpec, qj: ca.SX, qi: ca.SX,
                band: ca.SX | float = MISS_BAND) -> ca.SX:
    """``rotate(q_i, c) · y(q_j) − MISS_GAIN · miss`` with the smooth ray-sphere entry
    ``y``: the part of a plume row that does not depend on the kept angle."""
    own, src = p.spacecraft[cone.i], p.spacecraft[cone.j]
    return _plume_core(qi, qj, ca.DM(src.position - own.position),
                       ca.DM(src.thrusters[cone.source].direction),
                       ca.DM(own.cameras[cone.camera]), own.sphere_radius, band)


def _plume_core(qi: ca.SX, qj: ca.SX, m: ca.SX | ca.DM, thruster: ca.SX | ca.DM,
                camera: ca.SX | ca.DM, r: ca.SX | float, band: ca.SX | float) -> ca.SX:
    """:func:`_plume_base` from its constants (any of them symbolic): ``m`` the offset of
    the thruster's spacecraft from the camera's (m), ``thruster`` and ``camera`` body
    unit vectors, ``r`` the sphere radius (m)."""
    d = qc.rotate(qj, thruster)
    r2 = r**2
    b = ca.dot(m, d)
    raw = b * b - ca.dot(m, m) + r2
    s = -b - _entry_root(raw, r2)
    y = (m + s * d) / r
    cam = qc.rotate(qi, camera)
    miss = ca.fmax(-raw / r2 - band, 0.0) ** 2 + ca.fmax(b, 0.0) ** 2 / r2  # C1
    return ca.dot(cam, y) / ca.norm_2(y) - MISS_GAIN * miss


def _plume_expr(p: AttitudesProblem, cone: ConeSpec, qj: ca.SX, qi: ca.SX,
                angle: ca.SX | float, mu: ca.SX | float = 0.0,
                band: ca.SX | float = MISS_BAND) -> ca.SX:
    """``rotate(q_i, c) · y(q_j) − cos(angle + mu)`` with the smooth ray-sphere entry ``y``
    (``mu`` the knot margin, rad)."""
    return _plume_base(p, cone, qj, qi, band) - _cos_keep(angle, mu)


def cone_rows(p: AttitudesProblem, cone: ConeSpec, Q: list[list[ca.SX]], k: int,
              margin: ca.SX | float, sweeps: list[tuple[ca.SX, ca.SX]] | None = None,
              band: ca.SX | float = MISS_BAND) -> list[ca.SX]:
    """The constraints ``g <= 0`` of ``cone`` at knot ``k``, one per entry of ``sweeps``
    (:func:`cone_expr` with that sweep; None: one row without a knot margin). The rows
    share one expression of the cone's geometry (camera, obstacle vector), so a pair of
    rows costs about one in the program's derivatives. ``margin`` (rad) and ``band`` may
    be parameters."""
    qi = Q[cone.i][k]
    angle = cone.angle + margin
    if cone.kind == "attitude":  # rotation angle between q_i and q_j >= angle + μ
        c2 = ca.dot(qi, Q[cone.j][k]) ** 2
        if sweeps is None:
            half = ca.cos(angle / 2) if _symbolic(angle) else np.cos(angle / 2)
            return [c2 - half ** 2]
        return [c2 - ca.cos(ca.fmin((angle + ca.sqrt(ca.sumsqr(hi) + _SMOOTH**2)
                                     + ca.sqrt(ca.sumsqr(hj) + _SMOOTH**2)) / 2,
                                    np.pi / 2)) ** 2 for hi, hj in sweeps]
    body = p.spacecraft[cone.i].cameras[cone.camera]
    cam = qc.rotate(qi, body)
    if cone.kind == "inertial":
        base = ca.dot(cam, ca.DM(cone.vector))
    elif cone.kind == "camera":
        other_body = p.spacecraft[cone.j].cameras[cone.source]
        base = ca.dot(cam, qc.rotate(Q[cone.j][k], other_body))
    else:  # the plume's source moves are not in its knot margin (module docstring)
        base = _plume_base(p, cone, Q[cone.j][k], qi, band)
    if sweeps is None:
        return [base - _cos_keep(angle, 0.0)]
    out = []
    for hi, hj in sweeps:
        mu = _sweep(hi, body)
        if cone.kind == "camera":
            mu = mu + _sweep(hj, p.spacecraft[cone.j].cameras[cone.source])
        out.append(base - _cos_keep(angle, mu))
    return out


def cone_expr(p: AttitudesProblem, cone: ConeSpec, Q: list[list[ca.SX]], k: int,
              margin: ca.SX | float, sweep: tuple[ca.SX, ca.SX] | None = None,
              band: ca.SX | float = MISS_BAND) -> ca.SX:
    """The constraint ``g <= 0`` of ``cone`` at knot ``k`` (``Q[i][k]`` symbolic attitudes).

    ``sweep`` = (``f h · w^i``, ``f h · w^j``) of the segment the knot margin covers
    (``f`` its factor, ``w^j`` ignored for inertial and plume cones); None = no knot
    margin (a plume's source is not in it: module docstring)."""
    return cone_rows(p, cone, Q, k, margin, None if sweep is None else [sweep], band)[0]


def _at_team_states(p: AttitudesProblem, rows, states: list[tuple[np.ndarray, np.ndarray]]
                    ) -> tuple[list[int], np.ndarray]:
    """Cone constraint values at given team states, in one CasADi evaluation per state:
    ``rows(Q, R)`` gives (cone index, expression) pairs from symbolic attitudes ``Q[i][0]``
    and rates ``R[i]``; ``states`` are (attitudes (n, 4), rates (n, 3)). Returns the cone
    indices and the values, shape (len(states), len(indices))."""
    X, W = ca.SX.sym("x", 4 * p.n), ca.SX.sym("w", 3 * p.n)
    Q = [[X[4 * i:4 * i + 4]] for i in range(p.n)]
    R = [W[3 * i:3 * i + 3] for i in range(p.n)]
    pairs = rows(Q, R)
    if not pairs:
        return [], np.zeros((len(states), 0))
    f = ca.Function("g", [X, W], [ca.vertcat(*[e for _, e in pairs])])
    values = np.array([np.array(f(np.asarray(q, float).ravel(),
                                  np.asarray(w, float).ravel())).ravel()
                       for q, w in states])
    return [c for c, _ in pairs], values


def _of(margin: float | np.ndarray, c: int) -> float:
    """Cone ``c``'s margin (rad) from one margin for all or one per cone."""
    return float(margin) if np.ndim(margin) == 0 else float(margin[c])


def unbanded_cones(p: AttitudesProblem, margin: float | np.ndarray) -> frozenset[int]:
    """Plume cones whose grazing band (:data:`MISS_BAND`) the start or the targets
    violate: the band is not a cone, so a team may rest in it; those cones are imposed
    without it (else the program is infeasible at knot 1, which the start fixes).
    ``margin``: rad, one for every cone or one per cone."""
    rest = np.zeros((p.n, 3))
    cones, g = _at_team_states(
        p, lambda Q, R: [(c, cone_expr(p, cone, Q, 0, _of(margin, c)))
                         for c, cone in enumerate(p.cones) if cone.kind == "plume"],
        [(p.q0, rest), (p.targets(), rest)])
    return frozenset(c for c, v in zip(cones, (g > 0.0).any(axis=0), strict=True) if v)


#: Knots over which a cone's allowance at the start (:func:`start_allowance`) fades to 0.
START_KNOTS = 4


def start_allowance(p: AttitudesProblem, h: float, margin: float | np.ndarray,
                    unbanded: frozenset[int] = frozenset(), knot_margin: bool = True
                    ) -> dict[int, float]:
    """Cone index -> how far the *start* violates the program's form of that cone
    (``g(q0) > 0``, at knot 1's margin with the start's rates), for every cone it violates.

    The program's cones are conservative beyond the judge's (the margin, the knot margin,
    a plume's grazing band and its fading slack where the ray misses the sphere), so an
    admissible start may lie inside one of them; from rest ``q_1 = q_0`` (the kinematics),
    and the program was then infeasible at knot 1 (issue 17: Ipopt shrank ``|q_1|`` below 1
    to meet the cone and reported local infeasibility from every guess). Such a cone's
    bound at knot ``k`` is raised to ``allowance · max(0, 1 − (k − 1)/START_KNOTS)``: the
    start is admitted and must leave the conservative zone within :data:`START_KNOTS`
    knots; the exact cone is still the judge's and the planner's dense check's.
    ``margin``: rad, one for every cone or one per cone."""
    def rows(Q, R):
        return [(c, cone_expr(p, cone, Q, 0, _of(margin, c),
                              (h * R[cone.i], h * R[cone.j if cone.j >= 0 else cone.i])
                              if knot_margin else None,
                              0.0 if c in unbanded else MISS_BAND))
                for c, cone in enumerate(p.cones)]

    cones, g = _at_team_states(p, rows, [(p.q0, p.w0)])
    return {c: float(v) + 1e-9 for c, v in zip(cones, g[0], strict=True) if v > 0}


def _fade(allowance: float, t: float) -> float:
    """The bound of a cone with start ``allowance`` at knot position ``t`` (knot 1 = 1)."""
    return allowance * min(1.0, max(0.0, 1.0 - (t - 1.0) / START_KNOTS))


def knot_sweeps(k: int, N: int) -> list[tuple[int, float]]:
    """(segment, factor) whose sweep the knot margin of knot ``k`` (1..N) covers: the
    segment before (the whole sweep for segment 0, half otherwise) and the one after."""
    out = [(k - 1, 1.0 if k == 1 else 0.5)]
    if k < N:
        out.append((k, 0.5))
    return out


def active_pairs(p: AttitudesProblem, lay: Layout, x: np.ndarray, inflate: float
                 ) -> set[tuple[int, int]]:
    """(cone index, knot) pairs active at the point ``x``: every non-plume cone at every
    knot 1..N, and plume cones whose ray meets the sphere inflated by ``inflate``
    (:func:`~trajopt.formulations.attitudes_cones.obstacle_vector` is not None), for all
    knots and cones at once (:class:`~trajopt.formulations.attitudes_cones.ConeGeometry`:
    the same test, value for value)."""
    if not p.cones:
        return set()
    q = qt.normalize(np.transpose(x[lay.q[:, 1:]], (1, 0, 2)))  # (N, n, 4)
    g = geometry(p)
    _, on = g.obstacles(q, inflate)
    on = on | ~g.plume
    ks, cs = np.nonzero(on)
    return set(zip(cs.tolist(), (ks + 1).tolist(), strict=True))


def candidate_pairs(p: AttitudesProblem, lay: Layout, x: np.ndarray, inflate: float,
                    reach: float, window: int) -> set[tuple[int, int]]:
    """(cone, knot) pairs a solution near ``x`` may activate, for a program built once:
    every non-plume cone at every knot, and a plume cone at knot ``k`` when at some knot
    within ``window`` of ``k`` the thruster ray of ``x`` passes within ``reach`` (rad) of
    the sphere inflated by ``inflate`` (the angle between the ray and the direction to the
    sphere's centre, less the sphere's angular radius ``asin(inflate r / D)``, ``D`` the
    distance of the centre; ``reach = 0`` is :func:`active_pairs`' test for a sphere in
    front of the thruster), and every pair active at ``x``: a superset of
    :func:`active_pairs` for any ``reach`` and ``window``."""
    if not p.cones:
        return set()
    g = geometry(p)
    q = qt.normalize(np.transpose(x[lay.q], (1, 0, 2)))  # (N+1, n, 4)
    d = qt.rotate(q[:, g.j], g.source)  # (N+1, m, 3); rows of non-plume cones unused
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    to = g.centre - g.origin
    dist = np.maximum(np.linalg.norm(to, axis=-1), 1e-12)
    off = np.arccos(np.clip(np.sum(d * to, axis=-1) / dist, -1.0, 1.0))
    near = off - np.arcsin(np.minimum(1.0, inflate * g.radius / dist)) <= reach
    near |= ~g.plume | g.obstacles(q, inflate)[1]  # and every pair active at x
    # grow along the knots by ``window`` on either side (a running OR)
    grown = near.copy()
    for s in range(1, window + 1):
        grown[s:] |= near[:-s]
        grown[:-s] |= near[s:]
    ks, cs = np.nonzero(grown[1:])
    return set(zip(cs.tolist(), (ks + 1).tolist(), strict=True))


def segment_keys(pairs: set[tuple[int, int]], N: int) -> list[tuple[int, int]]:
    """(cone, segment k) whose knots both lie in ``pairs`` (segment 0: knot 1, the start
    being fixed), sorted: where a cone may be imposed inside a segment."""
    return sorted((c, k) for c, k in pairs if k < N and (c, k + 1) in pairs) + sorted(
        (c, 0) for c, k in pairs if k == 1)


def slot_parts(h: float, fracs: tuple[float, ...]) -> list[float]:
    """The knot-margin factor (s) of each point ``fracs`` inside a segment of ``h`` s: half
    the larger gap to its neighbours (the segment's ends included), so the points and the
    ends together cover the segment (``h / (2 (P + 1))`` for ``P`` equal gaps)."""
    pts = [0.0, *sorted(fracs), 1.0]
    return [h * max(pts[i] - pts[i - 1], pts[i + 1] - pts[i]) / 2
            for i in range(1, len(pts) - 1)]


class Program:
    """The program of one horizon, built once for a set of candidate (cone, knot) pairs and
    switched by its bounds and parameters (CasADi ``nlpsol`` is built once and re-solved).

    Rows of ``g``: the dynamics (``7 n N``), then for every candidate pair (sorted) its
    rows (one per segment of :func:`knot_sweeps`, or one without the knot margin), then
    ``slots[(c, k)]`` points inside segment ``k`` for cone ``c`` (sorted by key), each at
    a parametric fraction ``s`` (the chord point ``((1 − s) q_k + s q_{k+1}) / |…|``, on
    the slerp arc) with a parametric knot-margin factor (:func:`slot_parts`). A row is on
    when its upper bound is finite (:meth:`bounds`), off with ``ubg = +inf``.

    Parameters ``p``: the margin of every cone (rad, ``m`` values), the grazing band of
    every cone (:data:`MISS_BAND` or 0, :func:`unbanded_cones`), an extra margin of every
    candidate pair (rad, added to its cone's at that knot: a cone entered between two knots
    is kept further off at both), an extra band of every candidate pair (widening the
    grazing band there: the camera is kept off the ray's closest point as if the ray met
    the sphere, which is what a ray that grazes the sphere between two knots needs), then
    the fraction and the factor of every slot (:meth:`params`)."""

    def __init__(self, p: AttitudesProblem, lay: Layout, h: float, weights: Weights,
                 knot_margin: bool = True,
                 candidates: set[tuple[int, int]] | frozenset = frozenset(),
                 slots: dict[tuple[int, int], int] | None = None) -> None:
        self.p, self.lay, self.h, self.knot_margin = p, lay, h, knot_margin
        self.weights = weights
        n, N = p.n, lay.N
        X = self.X = ca.SX.sym("x", lay.size)
        Q = self.Q = [[X[lay.q[i, k].tolist()] for k in range(N + 1)] for i in range(n)]
        W = self.W = [[X[lay.w[i, k].tolist()] for k in range(N + 1)] for i in range(n)]
        targets = p.targets()
        m = len(p.cones)
        self.candidates = frozenset(candidates)
        self.slots = [(key, j) for key, count in sorted((slots or {}).items())
                      for j in range(count)]
        ns, nc = len(self.slots), len(self.candidates)
        self.pair_index = {key: r for r, key in enumerate(sorted(self.candidates))}
        P = self.P = ca.SX.sym("p", 2 * m + 2 * nc + 2 * ns)
        margin, band, extra = P[:m], P[m:2 * m], P[2 * m:2 * m + nc]
        wider = P[2 * m + nc:2 * m + 2 * nc]
        frac, part = P[2 * m + 2 * nc:2 * m + 2 * nc + ns], P[2 * m + 2 * nc + ns:]
        lam_f, lam_g_dyn = ca.SX.sym("lam_f"), ca.SX.sym("lam_dyn", 7 * n * N)
        # dynamics and running cost: one step function per spacecraft, mapped over knots
        f = 0
        g: list[ca.SX] = []
        hess_groups = []
        steps = np.concatenate([lay.q[:, :-1], lay.q[:, 1:], lay.w[:, :-1], lay.w[:, 1:],
                                lay.tau], axis=2)  # (n, N, 17)
        for i in range(n):
            F = self._step_function(np.asarray(p.inertias[i], float))
            z = ca.reshape(X[steps[i].ravel().tolist()], 17, N)
            t = np.repeat(targets[i][:, None], N, axis=1)
            out = ca.reshape(local_hessian.mapped(F, [z, t]), 8, N)
            f += ca.sum2(out[0, :])
            g.append(ca.vec(out[1:, :]))
            lam = ca.vertcat(ca.repmat(lam_f, 1, N),
                             ca.reshape(lam_g_dyn[7 * N * i:7 * N * (i + 1)], 7, N))
            hess_groups.append((steps[i], local_hessian.mapped(
                local_hessian.local_hessian(F), [z, t, lam])))
        terminal = 0
        for i in range(n):
            t = ca.DM(targets[i])
            terminal += weights.terminal * ((1 - ca.dot(Q[i][N], t) ** 2)
                                            + ca.sumsqr(W[i][N]))
        f += terminal
        self.f, self.n_dynamics = f, 7 * n * N
        # cone rows: grouped by row function, mapped, then put in the candidates' order
        self._functions: dict[tuple, tuple[ca.Function, ca.Function]] = {}
        by_key: dict[tuple, list] = {}
        offsets, row = [], 0
        for r, (c, k) in enumerate(sorted(self.candidates)):
            key, F, HF, idx, par = self._pair(c, k, margin[c] + extra[r],
                                              band[c] + wider[r])
            by_key.setdefault(key, []).append((row, idx, par))
            offsets.append(row)
            row += F.size1_out(0)
        n_cone = row
        self.row_pairs: list[tuple[int, int]] = []
        for r, (c, k) in enumerate(sorted(self.candidates)):
            end = offsets[r + 1] if r + 1 < len(offsets) else n_cone
            self.row_pairs += [(c, k)] * (end - offsets[r])
        lam_g_cone = ca.SX.sym("lam_cone", n_cone)
        values, where = [], []
        for key, items in by_key.items():
            F, HF = self._functions[key]
            rows = F.size1_out(0)
            idx = np.stack([it[1] for it in items])  # (count, kz)
            z = ca.reshape(X[idx.ravel().tolist()], idx.shape[1], len(items))
            par = ca.horzcat(*[it[2] for it in items])
            pos = np.array([[it[0] + s for s in range(rows)] for it in items])  # (count, rows)
            values.append(local_hessian.mapped(F, [z, par]))
            where.append(pos.ravel())
            lam = ca.reshape(lam_g_cone[pos.ravel().tolist()], rows, len(items))
            hess_groups.append((idx, local_hessian.mapped(HF, [z, par, lam])))
        if values:
            order = np.argsort(np.concatenate(where))
            g.append(ca.vertcat(*values)[order.tolist()])
        first_slot = self.n_dynamics + n_cone
        for r, ((c, k), _) in enumerate(self.slots):
            cone = p.cones[c]
            own = [cone.i] + ([cone.j] if cone.j >= 0 else [])
            Qs: dict[int, dict[int, ca.SX]] = {}
            for i in own:
                mid = (1 - frac[r]) * Q[i][k] + frac[r] * Q[i][k + 1]
                Qs[i] = {0: mid / ca.norm_2(mid)}
            wj = W[cone.j][k] if cone.j >= 0 else W[cone.i][k]
            sweep = (part[r] * W[cone.i][k], part[r] * wj) if knot_margin else None
            g.append(cone_expr(p, cone, Qs, 0, margin[c], sweep, band[c]))
        G = ca.vertcat(*g)
        self.nlp = {"x": X, "f": f, "g": G, "p": P}
        self.n_g = int(G.numel())
        # the Hessian of the Lagrangian from the local Hessians of the steps and the cone
        # rows (local_hessian.assemble), CasADi's own for the terminal cost and the slots
        lam_g = ca.vertcat(lam_g_dyn, lam_g_cone, ca.SX.sym("lam_slots", self.n_g - first_slot))
        aux = lam_f * terminal
        if self.n_g > first_slot:
            aux += ca.dot(lam_g[first_slot:], G[first_slot:])
        H = ca.triu(ca.hessian(aux, X)[0]) + local_hessian.assemble(lay.size, hess_groups)
        self.hess_lag = ca.Function("nlp_hess_l", [X, P, lam_f, lam_g], [H],
                                    ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])

    def _step_function(self, J: np.ndarray) -> ca.Function:
        """``(z, t) -> [running cost; the 7 dynamics rows]`` of one spacecraft and step,
        ``z = [q_k, q_k+1, w_k, w_k+1, τ_k]`` (17), ``t`` its target (4)."""
        h, wt = self.h, self.weights
        z, t = ca.SX.sym("z", 17), ca.SX.sym("t", 4)
        qk, qk1, wk, wk1, tk = z[0:4], z[4:8], z[8:11], z[11:14], z[14:17]
        cost = (wt.attitude * (1 - ca.dot(qk1, t) ** 2) * h + wt.rate * ca.sumsqr(wk) * h
                + wt.torque * ca.sumsqr(tk) * h)
        rows = ca.vertcat(cost, ca.sumsqr(qk1) - 1, qc.kinematics_residual(qk, qk1, wk, h),
                          wk1 - dyn.step_rate_ca(J, wk, tk, h))
        return ca.Function("step", [z, t], [rows])

    def _pair(self, c: int, k: int, margin: ca.SX, band: ca.SX
              ) -> tuple[tuple, ca.Function, ca.Function, np.ndarray, ca.SX]:
        """The key of the row function of cone ``c`` at knot ``k``, the function, its
        local Hessian, the indices
        of its variables in ``x`` and its parameters (SX): one function per kind and
        number of rows for plumes (the cone's geometry is a parameter), per cone
        otherwise (the few inertial, camera and attitude cones of a file)."""
        p, lay, h = self.p, self.lay, self.h
        cone = p.cones[c]
        sweeps = knot_sweeps(k, lay.N) if self.knot_margin else []
        segs = [seg for seg, _ in sweeps]
        factors = [factor * h for _, factor in sweeps]
        idx = [lay.q[cone.i, k]] + ([lay.q[cone.j, k]] if cone.j >= 0 else [])
        idx += [lay.w[cone.i, seg] for seg in segs]
        if cone.kind in ("camera", "attitude"):
            idx += [lay.w[cone.j, seg] for seg in segs]
        idx = np.concatenate(idx)
        if cone.kind == "plume":
            own, src = p.spacecraft[cone.i], p.spacecraft[cone.j]
            consts = np.concatenate([src.position - own.position,
                                     src.thrusters[cone.source].direction,
                                     own.cameras[cone.camera], [own.sphere_radius]])
            par = ca.vertcat(ca.DM(consts), cone.angle + margin, band, ca.DM(factors))
            key: tuple = ("plume", len(segs), self.knot_margin)
        else:
            par = ca.vertcat(margin, band)
            key = (c, tuple(factors), self.knot_margin)
        if key not in self._functions:
            F = (self._plume_function(len(segs)) if cone.kind == "plume"
                 else self._cone_function(cone, factors))
            self._functions[key] = (F, local_hessian.local_hessian(F))
        F, HF = self._functions[key]
        return key, F, HF, idx, par

    def _plume_function(self, nseg: int) -> ca.Function:
        """``(z, par) -> rows`` of a plume cone: ``z = [q_i, q_j, w_i of each segment]``,
        ``par = [m, thruster, camera, r, angle + margin, band, factor h of each segment]``
        (:func:`cone_rows`; no segment: one row without the knot margin)."""
        z = ca.SX.sym("z", 8 + 3 * nseg)
        par = ca.SX.sym("par", 12 + nseg)
        qi, qj = z[0:4], z[4:8]
        base = _plume_core(qi, qj, par[0:3], par[3:6], par[6:9], par[9], par[11])
        angle, camera = par[10], par[6:9]
        if not nseg:
            rows = [base - _cos_keep(angle, 0.0)]
        else:
            rows = [base - _cos_keep(angle, ca.sqrt(ca.sumsqr(ca.cross(
                par[12 + s] * z[8 + 3 * s:11 + 3 * s], camera)) + _SMOOTH**2))
                for s in range(nseg)]
        return ca.Function(f"plume_rows_{nseg}", [z, par], [ca.vertcat(*rows)])

    def _cone_function(self, cone: ConeSpec, factors: list[float]) -> ca.Function:
        """``(z, par) -> rows`` of a non-plume cone (:func:`cone_rows` on local symbols):
        ``z = [q_i, (q_j), w_i of each segment, (w_j of each segment)]``, ``par = [margin,
        band]``."""
        nseg, two = len(factors), cone.j >= 0
        z = ca.SX.sym("z", 4 * (1 + two) + 3 * nseg * (1 + (cone.kind in ("camera",
                                                                         "attitude"))))
        par = ca.SX.sym("par", 2)
        Q = {cone.i: {0: z[0:4]}}
        if two:
            Q[cone.j] = {0: z[4:8]}
        o = 4 * (1 + two)
        wi = [z[o + 3 * s:o + 3 * s + 3] for s in range(nseg)]
        wj = [z[o + 3 * (nseg + s):o + 3 * (nseg + s) + 3] for s in range(nseg)] \
            if cone.kind in ("camera", "attitude") else wi
        sweeps = [(f * wi[s], f * wj[s]) for s, f in enumerate(factors)] or None
        rows = cone_rows(self.p, cone, Q, 0, par[0], sweeps, par[1])
        return ca.Function("cone_rows", [z, par], [ca.vertcat(*rows)])

    def bounds(self, pairs: set[tuple[int, int]],
               subs: dict[tuple[int, int], tuple[float, ...]] | None = None,
               allowance: dict[int, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(lbg, ubg): the dynamics equalities; the rows of every pair in ``pairs`` (a
        subset of the candidates) and of the first ``len(fracs)`` slots of every
        ``subs`` entry on (upper bound 0, or the start's fading :func:`start_allowance`),
        every other cone row off (``+inf``)."""
        allowance = allowance or {}
        subs = subs or {}
        lbg = np.full(self.n_g, -np.inf)
        ubg = np.full(self.n_g, np.inf)
        lbg[:self.n_dynamics] = ubg[:self.n_dynamics] = 0.0
        r = self.n_dynamics
        for c, k in self.row_pairs:
            if (c, k) in pairs:
                ubg[r] = _fade(allowance.get(c, 0.0), k)
            r += 1
        for key, j in self.slots:
            fracs = subs.get(key, ())
            if j < len(fracs):
                ubg[r] = _fade(allowance.get(key[0], 0.0), key[1] + sorted(fracs)[j])
            r += 1
        return lbg, ubg

    def params(self, margins: np.ndarray, unbanded: frozenset[int] = frozenset(),
               subs: dict[tuple[int, int], tuple[float, ...]] | None = None,
               extra: dict[tuple[int, int], float] | None = None,
               wider: dict[tuple[int, int], float] | None = None) -> np.ndarray:
        """The parameter vector: ``margins`` (rad, one per cone), the bands (0 for the
        cones in ``unbanded``), the ``extra`` margin of candidate pairs (rad, 0 if not
        given), their ``wider`` band (0 if not given), each slot's fraction and factor
        (the slots of a ``subs`` entry take its sorted fractions; an unused slot sits at
        the midpoint, off)."""
        m = len(self.p.cones)
        bands = np.full(m, MISS_BAND)
        bands[list(unbanded)] = 0.0
        subs = subs or {}
        frac = np.full(len(self.slots), 0.5)
        part = np.zeros(len(self.slots))
        for r, (key, j) in enumerate(self.slots):
            fracs = tuple(sorted(subs.get(key, ())))
            if j < len(fracs):
                frac[r], part[r] = fracs[j], slot_parts(self.h, fracs)[j]
        more = np.zeros(len(self.pair_index))
        for key, v in (extra or {}).items():
            more[self.pair_index[key]] = v
        band_more = np.zeros(len(self.pair_index))
        for key, v in (wider or {}).items():
            band_more[self.pair_index[key]] = v
        return np.concatenate([np.broadcast_to(np.asarray(margins, float), (m,)), bands,
                               more, band_more, frac, part])

    def slot_count(self, key: tuple[int, int]) -> int:
        """How many points inside segment ``key = (cone, k)`` the program can impose."""
        return sum(1 for k, _ in self.slots if k == key)


def build(p: AttitudesProblem, lay: Layout, h: float, pairs: set[tuple[int, int]],
          margin: float, weights: Weights, knot_margin: bool = True,
          subs: dict[tuple[int, int], tuple[float, ...]] | None = None,
          unbanded: frozenset[int] = frozenset(),
          allowance: dict[int, float] | None = None
          ) -> tuple[dict, np.ndarray, np.ndarray]:
    """The CasADi NLP ``{"x", "f", "g"}`` of exactly these pairs and points, and the bounds
    (lbg, ubg) of ``g``: the :class:`Program` of candidates ``pairs`` with one slot per
    point of ``subs``, every row on, its parameters substituted (``margin`` for every
    cone). With ``knot_margin`` every cone pair carries the knot margins of its two
    segments.

    ``subs`` maps (cone, segment k) to fractions ``s`` in (0, 1): the cone is imposed also
    inside segment k, at the points ``((1 − s) q_k + s q_{k+1}) / |...|``, which lie on
    the slerp arc from ``q_k`` to ``q_{k+1}`` (a normalised chord point is on the great
    circle), each with the knot margin of half the larger gap to its neighbours
    (:func:`slot_parts`). For a plume, whose source's motion no knot margin covers, this
    is what keeps a plan out of a cone its knots straddle. Cones in ``unbanded`` are
    imposed without the grazing band (:func:`unbanded_cones`); a cone in ``allowance`` has
    its bound raised near the start (:func:`start_allowance`)."""
    subs = subs or {}
    prog = Program(p, lay, h, weights, knot_margin, pairs,
                   {key: len(v) for key, v in subs.items()})
    lbg, ubg = prog.bounds(set(pairs), subs, allowance)
    values = prog.params(np.full(len(p.cones), margin), unbanded, subs)
    g = ca.substitute(prog.nlp["g"], prog.P, ca.SX(ca.DM(values)))
    return {"x": prog.X, "f": prog.f, "g": g}, lbg, ubg


def bounds(p: AttitudesProblem, lay: Layout) -> tuple[np.ndarray, np.ndarray]:
    """(lbx, ubx): fixed starts, rate and torque boxes, |q_j| <= 1.1."""
    lbx = np.full(lay.size, -np.inf)
    ubx = np.full(lay.size, np.inf)
    for i in range(p.n):
        lbx[lay.q[i]], ubx[lay.q[i]] = -1.1, 1.1
        lbx[lay.w[i]], ubx[lay.w[i]] = -p.rate_limits[i], p.rate_limits[i]
        lbx[lay.tau[i]], ubx[lay.tau[i]] = -p.torque_limits[i], p.torque_limits[i]
        lbx[lay.q[i, 0]] = ubx[lay.q[i, 0]] = p.q0[i]
        lbx[lay.w[i, 0]] = ubx[lay.w[i, 0]] = p.w0[i]
    return lbx, ubx


def decode(lay: Layout, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q (N+1, n, 4), w (N+1, n, 3), τ (N+1, n, 3) (last torque row zero)."""
    q = np.transpose(x[lay.q], (1, 0, 2))
    w = np.transpose(x[lay.w], (1, 0, 2))
    tau = np.concatenate([np.transpose(x[lay.tau], (1, 0, 2)),
                          np.zeros((1, lay.n, 3))], axis=0)
    return q, w, tau
