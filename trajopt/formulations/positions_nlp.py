"""The positions family as one nonlinear program over a horizon of N steps (CasADi + Ipopt).

Notation: n vehicles in d = 2 or 3 dimensions, knots k = 0..N a stride S of time steps
apart (S dt seconds; S = 1 puts a knot on every step of the problem's dt grid), x_k^i (d,)
metres; x_0 is the parameter ``p`` (the current state), x_1..x_N are decision variables.
Vehicles are single integrators, as in the thesis: the step x_{k+1} - x_k is the control
u_k dt (Algorithm 1), so the dynamics are the steps themselves. Between two knots a vehicle
moves on the straight segment at constant speed, and the trajectory on the dt grid is the
knots with every segment split into S equal parts (:func:`resample`). x*^i are the targets
(``consensus_targets``: the goals, or where a goal-less protocol settles), s_i the step
bound per dt (r*/2 by default, section 3.4.4), L_i = max(|x_0^i - x*^i|, s_i) a length
scale, Delta_k^i = x_{k+1}^i - x_k^i a knot segment and e_k^i = x_k^i - x*^i.

The program::

    minimise    w_len  sum_{k,i} (sqrt(|Delta_k^i|^2 + (S delta_i)^2) - S delta_i)  (path length)
              + w_eff  sum_{k,i} |Delta_k^i|^2 / (S s_i)                          (effort)
              + w_time sum_{k,i} sum_{j=1..S} |(1 - j/S) e_k^i + (j/S) e_{k+1}^i|^2 / L_i
                                                                                  (time)
              + V(x_N)                                                   (cost to go, below)
    subject to  |Delta_k^i|^2 <= (S s_i)^2 (1 - 1e-6)           k = 0..N-1   (step bound)
                |x_k^i - x_k^j|^2 >= kappa_ij^2                 k = 1..N     (pairs)
                |x_k^i - c_o|^2 >= kappa_io^2                   k = 1..N     (spheres)
                |a|^2 <= 1,  a^T v - b <= 0  for every vertex v of a convex piece P,
                a^T x_k^i - b >= rho_i,  a^T x_{k+1}^i - b >= rho_i  k = 0..N-1 (polygons,
                                                                              boxes)
                x_N = x*                                          (``terminal="equality"``)

The objective is the fine one evaluated on the resampled trajectory, in closed form: a
knot segment is S sub-steps of length |Delta|/S, so S (sqrt(|Delta|^2/S^2 + delta^2) -
delta) and S |Delta|^2 / (S^2 s) are its length and effort terms, and the sub-samples
(1 - j/S) x_k + (j/S) x_{k+1}, j = 1..S, are the time term's samples. Hence the program's
value at any knots equals :func:`objective` of ``resample(knots, S)``, and S = 1 is the
program on the dt grid. The step bound per knot is S s_i, so every sub-step is <= s_i.

The separations are the exact nonconvex form of the thesis's conflict test
D^ij = |x^i - x^j| <= r^i + r^j (section 3.4.3; r = r* + E the safety radius). They are
imposed on the knots with an inflated radius that guards the straight segments between
them. Two vehicles move on x^i(tau) = (1 - tau) x_k^i + tau x_{k+1}^i, tau in [0, 1], at
the same tau (the resampled sub-samples are tau = j/S for both), so their relative
position r(tau) = x^i(tau) - x^j(tau) = (1 - tau) r_k + tau r_{k+1} runs along one straight
segment, of length |Delta_k^i - Delta_k^j| <= S s_i + S s_j =: l. If both ends lie outside
the ball of radius kappa = sqrt(sigma^2 + (l/2)^2), every point of the segment lies
outside the ball of radius sigma: the closest point y to the origin is an end (|y| >=
kappa) or the foot of the perpendicular, at distances a and b from the two ends along the
segment with a + b <= l, so min(a, b) <= l/2 and |y|^2 = |r_end|^2 - min(a, b)^2 >=
kappa^2 - (l/2)^2 = sigma^2. The bound is tight (ends at +-l/2 on a tangent at distance
sigma). The metrics check the segments between consecutive resampled samples, which are
pieces of the same relative segment, so they judge what is guaranteed. For an obstacle,
l = S s_i (the obstacle does not move). The wanted separation sigma is the sum of safety
radii (plus the sphere's radius), and kappa is capped at the start and target distances so
that the boundary knots are feasible; the guaranteed segment clearance
sqrt(kappa^2 - l^2/4) is reported and is never below the physical radii unless the file's
starts or goals already are (or the stride is so long that the cap eats the margin:
:func:`guaranteed_margin` tells, and the automatic stride never lets that happen). Polygons
(split into convex pieces) and boxes get one separating hyperplane (a, b) per vehicle,
piece and knot segment: a segment and a convex set are at distance >= rho exactly when such
a unit a exists (the two ends being on the far side implies the whole segment is, and with
it every sub-segment of the resampled trajectory), so that guard is exact for any S, with
rho_i = r*_i + E_i.

V is a lower bound of the cost still to pay from x_N when moving straight at full speed
(ignoring the others), zero at the target; it keeps a short horizon (receding mode, or
``terminal="cost"``) from stopping short::

    V(x) = (w_len + w_eff) sum_i (sqrt(|e_i|^2 + delta_i^2) - delta_i)
         + w_time sum_i ((|e_i|^2 + delta_i^2)^(3/2) - delta_i^3) / (3 s_i L_i),  e = x - x*

:func:`objective` evaluates the same cost on any sampled trajectory (NumPy), so every
method's answer can be scored in it; it does not change when a trajectory that has arrived
is padded with copies of its last sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trajopt.models.geometry import close_pairs, convex_pieces, point_obstacle_distance
from trajopt.models.problem import (
    Obstacle,
    SphereObstacle,
)

#: Smoothing length delta of the path-length and time terms, as a fraction of the step
#: bound (smaller values make Ipopt slow on teams that wait at their targets).
DELTA_FRACTION = 0.1
#: The step bound is imposed as |u|^2 / s^2 <= 1 - STEP_MARGIN, so that a point Ipopt
#: accepts (constraint violation ~1e-9) still meets the metrics' relative tolerance 1e-6.
STEP_MARGIN = 1e-6


@dataclass(frozen=True)
class Weights:
    """Objective weights: path length (1), effort (1), time (1/m); see the module docstring."""

    length: float = 0.1
    effort: float = 0.1
    time: float = 1.0


@dataclass(frozen=True)
class Scales:
    """Per-agent constants of the objective: step bounds s (n,), length scales L (n,),
    smoothing lengths delta (n,), metres."""

    s: np.ndarray
    L: np.ndarray
    delta: np.ndarray

    @classmethod
    def of(cls, starts: np.ndarray, targets: np.ndarray, step_limits: np.ndarray) -> Scales:
        """Scales for a team starting at ``starts`` (n, d) bound for ``targets`` (n, d)."""
        s = np.asarray(step_limits, float)
        L = np.maximum(np.linalg.norm(starts - targets, axis=1), s)
        return cls(s=s, L=L, delta=DELTA_FRACTION * s)


def resample(knots: np.ndarray, stride: int) -> np.ndarray:
    """Knots (M+1, n, d) a stride of ``stride`` steps apart as the trajectory on the dt grid,
    shape (M stride + 1, n, d): every knot segment split into ``stride`` equal parts (the
    samples lie on the straight segments, so the segments between them are pieces of the
    knot segments). ``stride = 1`` returns the knots."""
    knots = np.asarray(knots, float)
    if stride == 1 or knots.shape[0] < 2:
        return knots
    tau = (np.arange(stride) / stride)[None, :, None, None]
    a, b = knots[:-1, None], knots[1:, None]
    fine = ((1 - tau) * a + tau * b).reshape(-1, *knots.shape[1:])
    return np.concatenate([fine, knots[-1:]])


def subsample(traj: np.ndarray, stride: int) -> np.ndarray:
    """A trajectory (K, n, d) on the dt grid as knots every ``stride`` steps, shape
    (ceil((K-1)/stride) + 1, n, d): samples 0, stride, 2 stride, ... and the last sample
    (consecutive knots are at most ``stride`` steps of the trajectory apart)."""
    traj = np.asarray(traj, float)
    idx = np.arange(0, traj.shape[0], stride)
    if idx[-1] != traj.shape[0] - 1:
        idx = np.append(idx, traj.shape[0] - 1)
    return traj[idx]


def _time_coefficients(stride: int) -> tuple[float, float, float]:
    """(A, B, C) with sum_{j=1..S} |(1 - t_j) a + t_j b|^2 = A |a|^2 + B a.b + C |b|^2,
    t_j = j/S: the time term of a knot segment's S sub-samples ((0, 0, 1) at S = 1)."""
    t = np.arange(1, stride + 1) / stride
    return float(np.sum((1 - t) ** 2)), float(np.sum(2 * t * (1 - t))), float(np.sum(t**2))


def objective(x: np.ndarray, targets: np.ndarray, scales: Scales, weights: Weights
              ) -> float:
    """The NLP's cost of a sampled trajectory ``x`` (K, n, d), metres (NumPy twin of the
    symbolic objective built by :class:`HorizonNLP`; both include the cost to go V)."""
    s, L, dl = scales.s, scales.L, scales.delta
    sq = np.sum(np.diff(x, axis=0) ** 2, axis=-1)  # (K-1, n)
    length = np.sum(np.sqrt(sq + dl**2) - dl)
    effort = np.sum(sq / s)
    time = np.sum(np.sum((x[1:] - targets) ** 2, axis=-1) / L)
    ef = np.sqrt(np.sum((x[-1] - targets) ** 2, axis=-1) + dl**2) - dl
    v = np.sum((weights.length + weights.effort) * ef + weights.time * ef**3 / (3 * s * L))
    return float(weights.length * length + weights.effort * effort + weights.time * time + v)


# -- separations -------------------------------------------------------------------------
@dataclass(frozen=True)
class Separation:
    """One knot separation: agent ``i`` from agent ``j`` (``center`` None) or from a
    sphere's ``center``; ``kappa`` the knot radius, ``guaranteed`` the clearance it
    guarantees on the segments (centre distance), ``physical`` the radii sum, ``sigma`` the
    wanted segment separation and ``ell`` the segment length bound, metres."""

    i: int
    j: int | None
    center: np.ndarray | None
    kappa: float
    guaranteed: float
    physical: float
    sigma: float
    ell: float


def guaranteed_margin(seps: list[Separation]) -> float | None:
    """Smallest guaranteed segment clearance minus the physical separation, metres (None
    without separations); negative means a cap ate the inflation (see the docstring)."""
    return min([s.guaranteed - s.physical for s in seps], default=None)


@dataclass(frozen=True)
class HyperplaneGuard:
    """Agent ``i`` keeps ``rho`` metres from the convex piece with ``vertices`` (m, d)."""

    i: int
    vertices: np.ndarray
    rho: float
    #: the knot segments k (0..N-1) it guards; None: every one
    knots: tuple[int, ...] | None = None

    def segments(self, N: int) -> np.ndarray:
        """Indices of the knot segments it guards in a program of N segments."""
        return np.arange(N) if self.knots is None else np.asarray(self.knots, int)


def _knot_radius(sigma: float, ell: float, caps: list[float]) -> tuple[float, float]:
    """(kappa, guaranteed) for wanted segment separation ``sigma``, segment bound ``ell``
    and boundary distances ``caps``; ``guaranteed`` is sqrt(kappa^2 - ell^2/4)."""
    kappa = float(np.sqrt(sigma**2 + (ell / 2) ** 2))
    kappa = min([kappa, *caps])
    guaranteed = float(np.sqrt(max(kappa**2 - (ell / 2) ** 2, 0.0)))
    return kappa, guaranteed


def _caps(start: float, target: float, physical: float) -> list[float]:
    """Boundary distances that cap a knot radius: the start's always, the target's when it
    is reachable at all (not below the physical separation; see :func:`unreachable`)."""
    return [float(start)] + ([float(target)] if target >= physical else [])


def unreachable(targets: np.ndarray, radii: np.ndarray, obstacles: tuple[Obstacle, ...]
                ) -> list[str]:
    """Why no collision-free trajectory can end at ``targets`` (n, d): pairs of targets
    closer than the radii sum, targets inside an obstacle (empty list when none). The
    candidate pairs come from a k-d tree (pairs within the largest radii sum), so a team of
    thousands is checked in milliseconds, not in n^2 / 2 Python steps."""
    out = []
    n = targets.shape[0]
    close: dict[int, list[int]] = {}
    if n > 1:
        reach = 2.0 * float(np.max(radii))
        for i, j in sorted(map(tuple, close_pairs(targets, reach).tolist())):
            close.setdefault(int(i), []).append(int(j))
    for i in range(n):
        for j in close.get(i, ()):
            dist = float(np.linalg.norm(targets[i] - targets[j]))
            if dist < radii[i] + radii[j]:
                out.append(f"targets of agents {i} and {j} are {dist:.4g} m apart, less than "
                           f"their radii sum {radii[i] + radii[j]:.4g} m")
        for ob in obstacles:
            if point_obstacle_distance(targets[i], ob) < radii[i]:
                out.append(f"target of agent {i} lies inside obstacle '{ob.name}'")
    return out


def separations(starts: np.ndarray, targets: np.ndarray, radii: np.ndarray,
                safety_radii: np.ndarray, step_limits: np.ndarray,
                obstacles: tuple[Obstacle, ...], stride: int = 1, pairs: bool = True
                ) -> tuple[list[Separation], list[HyperplaneGuard]]:
    """The knot separations and hyperplane guards of the program (module docstring).

    Parameters
    ----------
    starts, targets
        Shape (n, d), metres: the boundary states that cap the knot radii.
    radii, safety_radii, step_limits
        Shape (n,), metres: r*, r* + E and s (per dt step).
    obstacles
        The problem's static obstacles.
    stride
        Steps per knot segment S: the segments' length bound is S s.
    pairs
        Whether to list the pair separations (False: only the obstacles'; the candidate
        pairs of a crowd are :func:`pair_rows`).
    """
    n = starts.shape[0]
    step_limits = stride * np.asarray(step_limits, float)
    seps: list[Separation] = []
    for i in range(n if pairs else 0):
        for j in range(i + 1, n):
            sigma = safety_radii[i] + safety_radii[j]
            if sigma <= 0:
                continue
            caps = _caps(np.linalg.norm(starts[i] - starts[j]),
                         np.linalg.norm(targets[i] - targets[j]), radii[i] + radii[j])
            ell = float(step_limits[i] + step_limits[j])
            kappa, g = _knot_radius(sigma, ell, caps)
            if kappa > 0:
                seps.append(Separation(i, j, None, kappa, g, float(radii[i] + radii[j]),
                                       float(sigma), ell))
    guards: list[HyperplaneGuard] = []
    for ob in obstacles:
        for i in range(n):
            if isinstance(ob, SphereObstacle):
                sigma = ob.radius + safety_radii[i]
                caps = _caps(np.linalg.norm(starts[i] - ob.center),
                             np.linalg.norm(targets[i] - ob.center), ob.radius + radii[i])
                kappa, g = _knot_radius(sigma, step_limits[i], caps)
                seps.append(Separation(i, None, np.asarray(ob.center, float), kappa, g,
                                       float(ob.radius + radii[i]), float(sigma),
                                       float(step_limits[i])))
            else:
                rho = min([float(safety_radii[i]), *_caps(
                    point_obstacle_distance(starts[i], ob),
                    point_obstacle_distance(targets[i], ob), radii[i])])
                guards.extend(HyperplaneGuard(i, v, rho) for v in convex_pieces(ob))
    return seps, guards


@dataclass(frozen=True)
class PairRows:
    """Candidate pair separations, one row per (pair, knot): agents ``i[r] < j[r]`` keep
    ``|x_k^i - x_k^j| >= kappa[r]`` at knot ``k[r]`` (1..N), the knot radius of
    :func:`_knot_radius` (``guaranteed[r]`` on the segments, ``physical[r]`` the radii
    sum), metres. The sparse form of the pair :class:`Separation` list: a crowd's program
    holds only the pairs that come near, at the knots where they do (:func:`pair_rows`)."""

    i: np.ndarray
    j: np.ndarray
    k: np.ndarray
    kappa: np.ndarray
    guaranteed: np.ndarray
    physical: np.ndarray

    def __len__(self) -> int:
        return int(self.k.size)

    def keys(self, n: int) -> np.ndarray:
        """One integer per row, (k, i, j) packed for a team of ``n`` (for set
        operations), shape (R,)."""
        return _pack(self.k, self.i, self.j, n)

    def margin(self) -> float | None:
        """Smallest guaranteed segment clearance minus the physical separation, metres
        (None without rows; :func:`guaranteed_margin` of the dense form)."""
        return float((self.guaranteed - self.physical).min()) if len(self) else None


def _pack(k: np.ndarray, i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """(k, i, j) as one int64 key each (n agents)."""
    return (np.asarray(k, np.int64) * n + np.asarray(i, np.int64)) * n + np.asarray(j,
                                                                                    np.int64)


def pair_rows(k: np.ndarray, i: np.ndarray, j: np.ndarray, starts: np.ndarray,
              targets: np.ndarray, radii: np.ndarray, safety_radii: np.ndarray,
              step_limits: np.ndarray, stride: int = 1) -> PairRows:
    """The :class:`PairRows` of the (knot, pair) list ``k``, ``i``, ``j`` (shape (R,),
    duplicates and order of i, j free), with the knot radii of :func:`separations`
    (vectorised): sigma = r_i + r_j (``safety_radii``, the wanted radii), l = S (s_i +
    s_j), kappa = min(sqrt(sigma^2 + l^2/4), start distance, target distance when not
    below the ``radii`` sum), metres."""
    k, i, j = (np.asarray(v, np.int64).ravel() for v in (k, i, j))
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    n = starts.shape[0]
    keys = np.unique(_pack(k, lo, hi, n)[lo != hi])
    k, rest = np.divmod(keys, n * n)
    lo, hi = np.divmod(rest, n)
    s = stride * np.asarray(step_limits, float)
    sigma = safety_radii[lo] + safety_radii[hi]
    ell = s[lo] + s[hi]
    phys = radii[lo] + radii[hi]
    kappa = np.sqrt(sigma**2 + (ell / 2) ** 2)
    start = np.linalg.norm(starts[lo] - starts[hi], axis=1)
    target = np.linalg.norm(targets[lo] - targets[hi], axis=1)
    kappa = np.minimum(kappa, start)
    kappa = np.where(target >= phys, np.minimum(kappa, target), kappa)
    g = np.sqrt(np.maximum(kappa**2 - (ell / 2) ** 2, 0.0))
    keep = (sigma > 0) & (kappa > 0)
    return PairRows(i=lo[keep], j=hi[keep], k=k[keep], kappa=kappa[keep],
                    guaranteed=g[keep], physical=phys[keep])


def _knot_vars(N: int, n: int, d: int) -> np.ndarray:
    """Index of x_k^i[c] in the decision vector, shape (N+1, n, d); the parameter x_0
    (k = 0) as -1 - (its index in ``p``)."""
    idx = np.arange(N * n * d, dtype=np.int64).reshape(N, n, d)
    return np.concatenate([-1 - np.arange(n * d, dtype=np.int64).reshape(1, n, d), idx])


@dataclass(frozen=True)
class SquareTerms:
    """Constraints g_m = coef_m sum_c (w[a_mc] - b_mc)^2, numbered ``first + m``, where
    b is w[b_mc] (a variable or a parameter, :func:`_knot_vars`) or the constant
    ``const_mc`` (a sphere's centre): the step bounds, pair and sphere separations of the
    program. Their gradients are linear and their Hessians constant in x, which
    :meth:`HorizonNLP.derivative_options` builds numerically."""

    a: np.ndarray
    b: np.ndarray | None
    const: np.ndarray | None
    coef: np.ndarray
    first: int


def _derivatives(terms: list[SquareTerms], nx: int) -> tuple[tuple, tuple]:
    """((Jacobian: rows, cols, w index, value, constant rows, constant cols, constant
    values), (Hessian: upper rows, cols, constraint, value)) triplets of ``terms``; ``w``
    is [x; p] (x has ``nx`` entries)."""
    jr, jc, jw, jv, kr, kc, kv = ([] for _ in range(7))
    hr, hc, hg, hv = ([] for _ in range(4))

    def w(v: np.ndarray) -> np.ndarray:  # variable id -> index in [x; p]
        return np.where(v >= 0, v, nx + (-1 - v))

    for t in terms:
        m, d = t.a.shape
        g = np.repeat(t.first + np.arange(m), d)
        c2 = np.repeat(2.0 * np.broadcast_to(np.asarray(t.coef, float), (m,)), d)
        a = t.a.ravel()
        ia = a >= 0
        if t.b is None:  # d g / d x_a = 2 coef (x_a - const)
            jr += [g[ia]]
            jc += [a[ia]]
            jw += [w(a)[ia]]
            jv += [c2[ia]]
            kr += [g[ia]]
            kc += [a[ia]]
            kv += [-c2[ia] * t.const.ravel()[ia]]
            hr += [a[ia]]
            hc += [a[ia]]
            hg += [g[ia]]
            hv += [c2[ia]]
            continue
        b = t.b.ravel()
        ib = b >= 0
        for col, sign, on in ((a, 1.0, ia), (b, -1.0, ib)):  # +-2 coef (w_a - w_b)
            jr += [g[on], g[on]]
            jc += [col[on], col[on]]
            jw += [w(a)[on], w(b)[on]]
            jv += [sign * c2[on], -sign * c2[on]]
        both = ia & ib
        hr += [a[ia], b[ib], np.minimum(a, b)[both]]
        hc += [a[ia], b[ib], np.maximum(a, b)[both]]
        hg += [g[ia], g[ib], g[both]]
        hv += [c2[ia], c2[ib], -c2[both]]
    cat = np.concatenate
    return ((cat(jr), cat(jc), cat(jw), cat(jv), cat(kr or [np.zeros(0, int)]),
             cat(kc or [np.zeros(0, int)]), cat(kv or [np.zeros(0)])),
            (cat(hr), cat(hc), cat(hg), cat(hv)))


def _pattern(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]
             ) -> tuple[Any, np.ndarray, int]:
    """(CasADi sparsity of the entries (rows, cols), the entry number of each given pair in
    its column-major order, number of entries)."""
    import casadi as ca

    keys, entry = np.unique(np.asarray(cols, np.int64) * shape[0] + rows,
                            return_inverse=True)
    cc, rr = np.divmod(keys, shape[0])
    colind = np.searchsorted(cc, np.arange(shape[1] + 1))
    return ca.Sparsity(shape[0], shape[1], colind.tolist(), rr.tolist()), entry, keys.size


def _sparse_dm(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray,
               shape: tuple[int, int]) -> Any:
    """A CasADi sparse DM from triplets (duplicates summed)."""
    import casadi as ca
    import scipy.sparse as sp

    m = sp.coo_matrix((vals, (rows, cols)), shape=shape).tocsc()
    m.sum_duplicates()
    return ca.DM(ca.Sparsity(shape[0], shape[1], m.indptr.tolist(), m.indices.tolist()),
                 m.data)


# -- the program ---------------------------------------------------------------------------
@dataclass
class HorizonNLP:
    """The program of the module docstring for N knot segments of ``stride`` steps each, as
    a CasADi ``nlpsol`` problem.

    Build once, solve many times with different initial states ``p = x_0`` (the receding
    horizon reuses one instance). ``scales`` are per dt step; the separations must have
    been made with the same ``stride`` (:func:`separations`).

    Attributes
    ----------
    nlp
        ``{"x", "p", "f", "g"}`` SX expressions for an NLP backend's ``build``.
    lbx, ubx, lbg, ubg
        Bounds, shape (nx,) and (ng,).
    n_knot_vars
        Number of position variables N n d (the hyperplane variables follow them).
    """

    N: int
    targets: np.ndarray
    scales: Scales
    weights: Weights
    seps: list[Separation]
    guards: list[HyperplaneGuard]
    terminal: str = "equality"
    stride: int = 1
    #: the pair separations as sparse rows (knots 1..N); then ``seps`` holds only spheres
    pairs: PairRows | None = None
    nlp: dict[str, Any] = field(init=False)
    lbx: np.ndarray = field(init=False)
    ubx: np.ndarray = field(init=False)
    lbg: np.ndarray = field(init=False)
    ubg: np.ndarray = field(init=False)
    n_knot_vars: int = field(init=False)
    #: the quadratic constraints (all of them unless hyperplane guards are present: None)
    square_terms: list[SquareTerms] | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        import casadi as ca

        N, (n, d) = self.N, self.targets.shape
        sc, tg = self.scales, self.targets
        X = ca.SX.sym("x", n * d, N)
        P = ca.SX.sym("x0", n * d)
        Z = ca.horzcat(P, X)
        segs = [gd.segments(N) for gd in self.guards]
        H = ca.SX.sym("h", d + 1, sum(len(s) for s in segs))
        first = np.concatenate([[0], np.cumsum([len(s) for s in segs])]).astype(int)
        rows = [slice(i * d, (i + 1) * d) for i in range(n)]
        g, lo, hi = [], [], []
        V = _knot_vars(N, n, d)
        hess: list[SquareTerms] = []  # the quadratic constraints

        def row0() -> int:  # number of the next constraint
            return int(sum(len(v) for v in lo))

        def add(expr: Any, lower: float, upper: float) -> None:
            g.append(ca.vec(expr))
            lo.append(np.full(expr.numel(), lower))
            hi.append(np.full(expr.numel(), upper))

        f = 0
        S = self.stride
        for i in range(n):
            zi = Z[rows[i], :]
            sq = ca.sum1((zi[:, 1:] - zi[:, :-1]) ** 2)
            hess.append(SquareTerms(V[1:, i], V[:-1, i], None, np.full(N, 1.0 / (
                S * sc.s[i]) ** 2), row0()))
            add(sq / (S * sc.s[i]) ** 2, -np.inf, 1.0 - STEP_MARGIN)
            f = self._agent_cost(f, zi, sq, tg[i], sc.s[i], sc.L[i], sc.delta[i])
        if self.pairs is not None and len(self.pairs):
            pr, nd = self.pairs, n * d
            z = ca.vec(Z)  # column-major: x_k^i[c] is z[k n d + i d + c]
            comp = np.arange(d)[None, :]
            ia = (pr.k[:, None] * nd + pr.i[:, None] * d + comp).ravel().tolist()
            ib = (pr.k[:, None] * nd + pr.j[:, None] * d + comp).ravel().tolist()
            diff = ca.reshape(z[ia] - z[ib], d, len(pr))
            hess.append(SquareTerms(V[pr.k, pr.i], V[pr.k, pr.j], None, 1.0 / pr.kappa**2,
                                    row0()))
            add(ca.sum1(diff**2) * ca.DM(1.0 / pr.kappa**2).T, 1.0, np.inf)
        for s in self.seps:
            if self.pairs is not None and s.j is not None:
                continue
            other = Z[rows[s.j], 1:] if s.j is not None else s.center
            hess.append(SquareTerms(
                V[1:, s.i], V[1:, s.j] if s.j is not None else None,
                None if s.j is not None else np.broadcast_to(s.center, (N, d)),
                np.full(N, 1.0 / s.kappa**2), row0()))
            add(ca.sum1((Z[rows[s.i], 1:] - other) ** 2) / s.kappa**2, 1.0, np.inf)
        for q, gd in enumerate(self.guards):
            if not len(segs[q]):
                continue
            h = H[:, int(first[q]):int(first[q + 1])]
            a, b = h[:d, :], h[d, :]
            ks = [int(k) for k in segs[q]]
            zi = Z[rows[gd.i], :]
            z0 = zi[:, ks] if gd.knots is not None else zi[:, :-1]
            z1 = zi[:, [k + 1 for k in ks]] if gd.knots is not None else zi[:, 1:]
            add(ca.sum1(a**2), -np.inf, 1.0)
            add(ca.mtimes(ca.DM(gd.vertices), a) - ca.repmat(b, gd.vertices.shape[0], 1),
                -np.inf, 0.0)
            add(ca.sum1(a * z0) - b, gd.rho, np.inf)
            add(ca.sum1(a * z1) - b, gd.rho, np.inf)
        self.n_knot_vars = n * d * N
        self.nlp = {"x": ca.vertcat(ca.vec(X), ca.vec(H)), "p": P, "f": f,
                    "g": ca.vertcat(*g)}
        nx = self.nlp["x"].numel()
        self.lbx, self.ubx = np.full(nx, -np.inf), np.full(nx, np.inf)
        if self.terminal == "equality":
            last = slice(n * d * (N - 1), n * d * N)
            self.lbx[last] = self.ubx[last] = tg.ravel()
        self.lbg, self.ubg = np.concatenate(lo), np.concatenate(hi)
        if not any(len(sg) for sg in segs):  # every constraint quadratic in x
            self.square_terms = hess

    def _agent_cost(self, f: Any, zi: Any, sq: Any, target: Any, s: Any, L: Any, dl: Any
                    ) -> Any:
        """``f`` plus agent i's terms of the objective (module docstring): knots ``zi``
        (d, N+1) with x_0 first, squared knot segments ``sq`` (1, N), its target (d,),
        step bound s, length scale L and smoothing length dl (numbers or symbols)."""
        import casadi as ca

        w, S, N = self.weights, self.stride, self.N
        ta, tb, tc = _time_coefficients(S)
        f += w.length * ca.sum2(ca.sqrt(sq + (S * dl) ** 2) - S * dl)
        f += w.effort * ca.sum2(sq) / (S * s)
        e = zi - target
        tm = tc * ca.sum1(e[:, 1:] ** 2)
        if S > 1:
            tm += ta * ca.sum1(e[:, :-1] ** 2) + tb * ca.sum1(e[:, :-1] * e[:, 1:])
        f += w.time * ca.sum2(tm) / L
        if self.terminal == "cost":
            ef = ca.sqrt(ca.sumsqr(zi[:, N] - target) + dl**2) - dl
            f += (w.length + w.effort) * ef + w.time * ef**3 / (3 * s * L)
        return f

    def _objective_derivatives(self, xm: Any, pm: Any) -> tuple[Any, Any, tuple]:
        """The objective's gradient (nx,) and upper-triangle Hessian non-zeros at MX
        ``xm``, ``pm``, from one agent's symbolic derivatives mapped over the team (the
        objective is a sum over agents): (gradient, Hessian non-zeros, (rows, cols) of
        those non-zeros in x)."""
        import casadi as ca
        import scipy.sparse as sp

        N, (n, d) = self.N, self.targets.shape
        sc = self.scales
        zv, z0 = ca.SX.sym("zv", d * N), ca.SX.sym("z0", d)
        tgt, prm = ca.SX.sym("t", d), ca.SX.sym("prm", 3)  # s, L, dl
        zi = ca.horzcat(z0, ca.reshape(zv, d, N))
        sq = ca.sum1((zi[:, 1:] - zi[:, :-1]) ** 2)
        fi = self._agent_cost(0, zi, sq, tgt, prm[0], prm[1], prm[2])
        hl = ca.triu(ca.hessian(fi, zv)[0])
        hr, hc = (np.asarray(v, np.int64) for v in hl.sparsity().get_triplet())
        one = ca.Function("agent", [zv, z0, tgt, prm],
                          [ca.gradient(fi, zv), ca.vertcat(*hl.nonzeros())])
        V = _knot_vars(N, n, d)[1:]  # (N, n, d)
        glob = V.transpose(1, 0, 2).reshape(n, d * N)  # agent i's local var -> global
        theta = ca.DM(np.stack([sc.s, sc.L, sc.delta]))
        zm = ca.reshape(xm[glob.ravel().tolist()], d * N, n)
        grads, hnz = one.map(n)(zm, ca.reshape(pm, d, n), ca.DM(self.targets.T), theta)
        nx = xm.numel()
        scatter = sp.coo_matrix((np.ones(glob.size), (glob.ravel(), np.arange(glob.size))),
                                shape=(nx, glob.size))
        grad = ca.mtimes(_sparse_dm(scatter.row, scatter.col, scatter.data, scatter.shape),
                         ca.vec(grads))
        rows, cols = glob[:, hr].ravel(), glob[:, hc].ravel()  # agent-major, as vec(hnz)
        return grad, ca.vec(hnz), (rows, cols)

    def derivative_program(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """The program as MX expressions (one call of the SX functions f, g) and the
        ``grad_f``, ``jac_g`` and ``hess_lag`` options of ``casadi.nlpsol``: the exact
        gradient, constraint Jacobian and Hessian of the Lagrangian (upper triangle). Every
        constraint is quadratic (steps, pairs, spheres: :class:`SquareTerms`), so the
        Jacobian is a constant sparse map of [x; p] and the constraints' Hessian the
        constant map sum_m lam_m H_m, both built numerically; only the objective's Hessian
        is symbolic, one agent's mapped over the team. CasADi's own symbolic derivatives
        of the whole Lagrangian cost most of the build on a crowd's program (the same
        values, tested). (:attr:`nlp`, no options) where hyperplane guards make the
        constraints bilinear."""
        import casadi as ca

        if self.square_terms is None:
            return self.nlp, {}
        x, p, f, g = self.nlp["x"], self.nlp["p"], self.nlp["f"], self.nlp["g"]
        nx, npar, ng = x.numel(), p.numel(), self.lbg.size
        (jr, jc, jw, jv, kr, kc, kv), (hr, hc, hg, hv) = _derivatives(self.square_terms,
                                                                      nx)
        jsp, jentry, jn = _pattern(np.concatenate([jr, kr]), np.concatenate([jc, kc]),
                                   (ng, nx))
        lin = _sparse_dm(jentry[:jr.size], jw, jv, (jn, nx + npar))
        const = _sparse_dm(jentry[jr.size:], np.zeros(kr.size, np.int64), kv, (jn, 1))
        xm, pm = ca.MX.sym("x", nx), ca.MX.sym("p", npar)
        lf, lg = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
        grad, fnz, (fr, fc) = self._objective_derivatives(xm, pm)
        hsp, hentry, hn = _pattern(np.concatenate([hr, fr]), np.concatenate([hc, fc]),
                                   (nx, nx))
        hmap = _sparse_dm(hentry[:hr.size], hg, hv, (hn, ng))
        fmap = _sparse_dm(hentry[hr.size:], np.arange(fr.size), np.ones(fr.size),
                          (hn, fr.size))
        fg = ca.Function("fg", [x, p], [f, g])
        fm, gm = fg(xm, pm)
        jac = ca.MX(jsp, ca.mtimes(lin, ca.vertcat(xm, pm)) + ca.densify(const))
        hess = ca.MX(hsp, lf * ca.mtimes(fmap, fnz) + ca.mtimes(hmap, lg))
        program = {"x": xm, "p": pm, "f": fm, "g": gm}
        return program, {"grad_f": ca.Function("nlp_grad_f", [xm, pm], [fm, grad], ["x", "p"],
                                      ["f", "grad_f_x"]),
                "jac_g": ca.Function("nlp_jac_g", [xm, pm], [gm, jac],
                                     ["x", "p"], ["g", "jac_g_x"]),
                "hess_lag": ca.Function("nlp_hess_l", [xm, pm, lf, lg], [hess],
                                        ["x", "p", "lam_f", "lam_g"],
                                        ["triu_hess_gamma_x_x"])}

    def pack(self, knots: np.ndarray, planes: list[np.ndarray] | None = None
             ) -> np.ndarray:
        """An initial point from a guess of the knots (N+1, n, d) (row 0 is x_0): the
        positions and, for each guard, the unit normal from the piece's centroid to the
        segment's midpoint with the tightest offset b -- or, when given, ``planes[q]``
        (one row (a, b) per guarded segment of guard q)."""
        N = self.N
        xs = knots[1:].reshape(N, -1).T.ravel(order="F")
        hs = []
        for q, gd in enumerate(self.guards):
            if planes is not None:
                hs.append(np.asarray(planes[q], float).ravel())
                continue
            ks = gd.segments(N)
            mid = 0.5 * (knots[ks, gd.i] + knots[ks + 1, gd.i])  # (m, d)
            a = mid - gd.vertices.mean(axis=0)
            a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
            b = (a @ gd.vertices.T).max(axis=1)
            hs.append(np.hstack([a, b[:, None]]).ravel())
        return np.concatenate([xs, *hs]) if hs else xs

    def decode(self, sol: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """The knots (N+1, n, d) of a solution vector, with ``x0`` (n, d) as row 0."""
        n, d = self.targets.shape
        X = np.asarray(sol[:self.n_knot_vars]).reshape(self.N, n * d)
        return np.concatenate([x0[None], X.reshape(self.N, n, d)], axis=0)

    def jacobian_sparsity(self) -> tuple[int, int, int]:
        """(rows, columns, structural non-zeros) of the constraint Jacobian dg/dx, as
        CasADi sees it."""
        import casadi as ca

        sp = ca.jacobian_sparsity(self.nlp["g"], self.nlp["x"])
        return sp.size1(), sp.size2(), sp.nnz()
