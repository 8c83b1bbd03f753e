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
from trajopt.formulations.attitude_cones import obstacle_vector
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


def _cos_keep(angle: float, mu: ca.SX | float) -> ca.SX | float:
    """``cos(angle + mu)`` with the sum capped at π (a margin never wraps the cone)."""
    return ca.cos(ca.fmin(angle + mu, np.pi)) if isinstance(mu, ca.SX) else \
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


def _entry_root(raw: ca.SX, r2: float) -> ca.SX:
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
                      ca.if_else(raw > -dl, np.sqrt(dl) * (2 * u**2 - u**3), 0.0))


def _plume_expr(p: AttitudesProblem, cone: ConeSpec, qj: ca.SX, qi: ca.SX, angle: float,
                mu: ca.SX | float = 0.0, band: float = MISS_BAND) -> ca.SX:
    """``rotate(q_i, c) · y(q_j) − cos(angle + mu)`` with the smooth ray-sphere entry ``y``
    (``mu`` the knot margin, rad)."""
    own, src = p.spacecraft[cone.i], p.spacecraft[cone.j]
    m = ca.DM(src.position - own.position)
    d = qc.rotate(qj, src.thrusters[cone.source].direction)
    r2 = own.sphere_radius**2
    b = ca.dot(m, d)
    raw = b * b - float(m.T @ m) + r2
    s = -b - _entry_root(raw, r2)
    y = (m + s * d) / own.sphere_radius
    cam = qc.rotate(qi, own.cameras[cone.camera])
    miss = ca.fmax(-raw / r2 - band, 0.0) ** 2 + ca.fmax(b, 0.0) ** 2 / r2  # C1
    return ca.dot(cam, y) / ca.norm_2(y) - _cos_keep(angle, mu) - MISS_GAIN * miss


def cone_expr(p: AttitudesProblem, cone: ConeSpec, Q: list[list[ca.SX]], k: int,
              margin: float, sweep: tuple[ca.SX, ca.SX] | None = None,
              band: float = MISS_BAND) -> ca.SX:
    """The constraint ``g <= 0`` of ``cone`` at knot ``k`` (``Q[i][k]`` symbolic attitudes).

    ``sweep`` = (``f h · w^i``, ``f h · w^j``) of the segment the knot margin covers
    (``f`` its factor, ``w^j`` ignored for inertial and plume cones); None = no knot
    margin (a plume's source is not in it: module docstring)."""
    qi = Q[cone.i][k]
    angle = cone.angle + margin
    if sweep is not None:
        hi, hj = sweep
    if cone.kind == "attitude":  # rotation angle between q_i and q_j >= angle + μ
        if sweep is None:
            return ca.dot(qi, Q[cone.j][k]) ** 2 - np.cos(angle / 2) ** 2
        mu = ca.sqrt(ca.sumsqr(hi) + _SMOOTH**2) + ca.sqrt(ca.sumsqr(hj) + _SMOOTH**2)
        return ca.dot(qi, Q[cone.j][k]) ** 2 - ca.cos(ca.fmin((angle + mu) / 2,
                                                              np.pi / 2)) ** 2
    body = p.spacecraft[cone.i].cameras[cone.camera]
    cam = qc.rotate(qi, body)
    mu_i = 0.0 if sweep is None else _sweep(hi, body)
    if cone.kind == "inertial":
        return ca.dot(cam, ca.DM(cone.vector)) - _cos_keep(angle, mu_i)
    if cone.kind == "camera":
        other_body = p.spacecraft[cone.j].cameras[cone.source]
        other = qc.rotate(Q[cone.j][k], other_body)
        mu = mu_i if sweep is None else mu_i + _sweep(hj, other_body)
        return ca.dot(cam, other) - _cos_keep(angle, mu)
    return _plume_expr(p, cone, Q[cone.j][k], qi, angle, mu_i, band)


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


def unbanded_cones(p: AttitudesProblem, margin: float) -> frozenset[int]:
    """Plume cones whose grazing band (:data:`MISS_BAND`) the start or the targets
    violate: the band is not a cone, so a team may rest in it; those cones are imposed
    without it (else the program is infeasible at knot 1, which the start fixes)."""
    rest = np.zeros((p.n, 3))
    cones, g = _at_team_states(
        p, lambda Q, R: [(c, cone_expr(p, cone, Q, 0, margin))
                         for c, cone in enumerate(p.cones) if cone.kind == "plume"],
        [(p.q0, rest), (p.targets(), rest)])
    return frozenset(c for c, v in zip(cones, (g > 0.0).any(axis=0), strict=True) if v)


#: Knots over which a cone's allowance at the start (:func:`start_allowance`) fades to 0.
START_KNOTS = 4


def start_allowance(p: AttitudesProblem, h: float, margin: float,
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
    knots; the exact cone is still the judge's and the planner's dense check's."""
    def rows(Q, R):
        return [(c, cone_expr(p, cone, Q, 0, margin,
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
    knot, and plume cones whose ray meets the sphere inflated by ``inflate``."""
    out = set()
    for k in range(1, lay.N + 1):
        q = np.array([qt.normalize(x[lay.q[i, k]]) for i in range(p.n)])
        for c, cone in enumerate(p.cones):
            if cone.kind != "plume" or obstacle_vector(p, cone, q, inflate) is not None:
                out.add((c, k))
    return out


class Program:
    """The program of one horizon, built for a growing active set: the variables, the
    objective and the dynamics once, and every cone row once per (cone, knot, segment,
    margin, band), kept across the active-set rounds (only the rows a round adds are
    built; the program is the same expression :func:`build` makes)."""

    def __init__(self, p: AttitudesProblem, lay: Layout, h: float, weights: Weights,
                 knot_margin: bool = True) -> None:
        self.p, self.lay, self.h, self.knot_margin = p, lay, h, knot_margin
        X = self.X = ca.SX.sym("x", lay.size)
        Q = self.Q = [[X[lay.q[i, k].tolist()] for k in range(lay.N + 1)]
                      for i in range(p.n)]
        W = self.W = [[X[lay.w[i, k].tolist()] for k in range(lay.N + 1)]
                      for i in range(p.n)]
        T = [[X[lay.tau[i, k].tolist()] for k in range(lay.N)] for i in range(p.n)]
        targets = p.targets()
        f = 0
        g = []
        for i in range(p.n):
            J = p.inertias[i]
            t = ca.DM(targets[i])
            for k in range(lay.N):
                f += weights.attitude * (1 - ca.dot(Q[i][k + 1], t) ** 2) * h
                f += (weights.rate * ca.sumsqr(W[i][k]) * h
                      + weights.torque * ca.sumsqr(T[i][k]) * h)
                g += [ca.sumsqr(Q[i][k + 1]) - 1,
                      qc.kinematics_residual(Q[i][k], Q[i][k + 1], W[i][k], h),
                      W[i][k + 1] - dyn.step_rate_ca(J, W[i][k], T[i][k], h)]
            f += weights.terminal * ((1 - ca.dot(Q[i][lay.N], t) ** 2)
                                     + ca.sumsqr(W[i][lay.N]))
        self.f, self.dynamics = f, g
        self._rows: dict[tuple, ca.SX] = {}

    def _row(self, key: tuple, make) -> ca.SX:
        if key not in self._rows:
            self._rows[key] = make()
        return self._rows[key]

    def build(self, pairs: set[tuple[int, int]], margin: float,
              subs: dict[tuple[int, int], tuple[float, ...]] | None = None,
              unbanded: frozenset[int] = frozenset(),
              allowance: dict[int, float] | None = None
              ) -> tuple[dict, np.ndarray, np.ndarray]:
        """The NLP and its bounds for this active set (:func:`build`)."""
        p, lay, h, Q, W = self.p, self.lay, self.h, self.Q, self.W
        allowance = allowance or {}
        g = list(self.dynamics)
        lbg = [0.0] * (7 * p.n * lay.N)
        ubg = [0.0] * (7 * p.n * lay.N)
        for c, k in sorted(pairs):
            cone = p.cones[c]
            ub = _fade(allowance.get(c, 0.0), k)
            band = 0.0 if c in unbanded else MISS_BAND
            if not self.knot_margin:
                g.append(self._row((c, k, margin, band), lambda cone=cone, k=k, band=band:
                                   cone_expr(p, cone, Q, k, margin, band=band)))
                lbg.append(-np.inf)
                ubg.append(ub)
                continue
            for seg, factor in knot_sweeps(k, lay.N):
                def make(cone=cone, k=k, seg=seg, factor=factor, band=band):
                    wj = W[cone.j][seg] if cone.j >= 0 else W[cone.i][seg]
                    return cone_expr(p, cone, Q, k, margin,
                                     (factor * h * W[cone.i][seg], factor * h * wj), band)
                g.append(self._row((c, k, seg, factor, margin, band), make))
                lbg.append(-np.inf)
                ubg.append(ub)
        for (c, k), fracs in sorted((subs or {}).items()):
            cone = p.cones[c]
            parts = len(fracs) + 1
            band = 0.0 if c in unbanded else MISS_BAND
            for frac in fracs:
                def make(cone=cone, k=k, frac=frac, parts=parts, band=band):
                    own = [cone.i] + ([cone.j] if cone.j >= 0 else [])
                    Qs = {}
                    for i in own:
                        mid = (1 - frac) * Q[i][k] + frac * Q[i][k + 1]
                        Qs[i] = {0: mid / ca.norm_2(mid)}
                    wj = W[cone.j][k] if cone.j >= 0 else W[cone.i][k]
                    part = h / (2 * parts)
                    sweep = (part * W[cone.i][k], part * wj) if self.knot_margin else None
                    return cone_expr(p, cone, Qs, 0, margin, sweep, band)
                g.append(self._row(("sub", c, k, frac, parts, margin, band), make))
                lbg.append(-np.inf)
                ubg.append(_fade(allowance.get(c, 0.0), k + frac))
        return {"x": self.X, "f": self.f, "g": ca.vertcat(*g)}, np.array(lbg), np.array(ubg)


def build(p: AttitudesProblem, lay: Layout, h: float, pairs: set[tuple[int, int]],
          margin: float, weights: Weights, knot_margin: bool = True,
          subs: dict[tuple[int, int], tuple[float, ...]] | None = None,
          unbanded: frozenset[int] = frozenset(),
          allowance: dict[int, float] | None = None
          ) -> tuple[dict, np.ndarray, np.ndarray]:
    """The CasADi NLP ``{"x", "f", "g"}`` and the bounds (lbg, ubg) of ``g``; with
    ``knot_margin`` every cone pair carries the knot margins of its two segments
    (:class:`Program` builds the same, keeping its rows across calls).

    ``subs`` maps (cone, segment k) to fractions ``s`` in (0, 1): the cone is imposed also
    inside segment k, at the points ``((1 − s) q_k + s q_{k+1}) / |...|``, which lie on
    the slerp arc from ``q_k`` to ``q_{k+1}`` (a normalised chord point is on the great
    circle), each with the knot margin of ``1/(2(P+1))`` of the segment (``P``
    fractions). For a plume, whose source's motion no knot margin covers, this is what
    keeps a plan out of a cone its knots straddle. Cones in ``unbanded`` are imposed
    without the grazing band (:func:`unbanded_cones`); a cone in ``allowance`` has its
    bound raised near the start (:func:`start_allowance`)."""
    return Program(p, lay, h, weights, knot_margin).build(pairs, margin, subs, unbanded,
                                                          allowance)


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
