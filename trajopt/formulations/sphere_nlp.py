"""The horizon NLP of the sphere family, with the exact nonconvex constraints.

Knots X_k^i ∈ R^3, k = 0..N, i = 1..n, with X_0 = x(0) fixed::

    minimise    sum_k sum_i |X_{k+1}^i - X_k^i|^2
                + w_f sum_{(i,j) in E} a_ij |X_N^i - X_N^j|^2        (formation only)
    subject to  |X_k^i|^2 = 1                                   exact unit norm (5.4.3)
                |X_{k+1}^i - X_k^i| <= ch(δ)                    steps of at most δ
                |X_k^i - c_o| >= ch(α_o + δ/2)             keep-out cones (5.4.4)-(5.4.9)
                |X_k^i - X_k^j| >= ch(β^ij + δ)               pairwise angles (5.4.10)
                X_N = target                     (rendezvous, reconfigure; free otherwise)

with the chord ``ch(θ) = 2 sin(θ/2)``: on unit vectors ``|x - y| >= ch(θ)`` is exactly
``xᵀy <= cos θ``, but the chord form, divided by ``ch(θ)^2``, stays well scaled for the
small angles of air traffic (5 nmi is 0.083°, where ``1 - cos θ`` is ~1e-6).

The margins δ/2 and δ are the ones of :mod:`trajopt.formulations.sphere_step`: with steps
of at most δ they make the angle constraints hold on the whole great-circle arcs between
knots, not only at the knots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trajopt.families.sphere import SphereProblem
from trajopt.maths.sphere_geometry import angle, normalize, slerp

#: Extra knots beyond the shortest feasible horizon, and its stretch factor.
_KNOT_SLACK, _KNOT_STRETCH = 10, 1.3


@dataclass
class SphereNLP:
    """A built NLP: the CasADi problem dict, bounds and the initial guess."""

    nlp: dict
    x0: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    knots: int
    n: int

    def decode(self, z: np.ndarray) -> np.ndarray:
        """Knots (N+1, n, 3) from the solution vector."""
        return np.asarray(z, float).reshape(self.knots + 1, self.n, 3)


def horizon(p: SphereProblem) -> int:
    """Knots needed to reach the target (or the normalised mean) at step δ, stretched."""
    goal = p.target if p.target is not None else np.tile(normalize(p.starts.mean(axis=0)),
                                                          (p.n, 1))
    need = float(angle(p.starts, goal).max()) / p.max_step
    return int(np.ceil(_KNOT_STRETCH * need)) + _KNOT_SLACK


def initial_guess(p: SphereProblem, N: int) -> np.ndarray:
    """Great-circle interpolation from the starts to the target (formation: towards the
    normalised mean, stopping short of it in proportion to the separation), (N+1, n, 3)."""
    s = np.linspace(0.0, 1.0, N + 1)[:, None]
    if p.target is not None:
        goal = p.target
    else:
        c = normalize(p.starts.mean(axis=0))
        goal = slerp(c, p.starts, np.minimum(1.0, 2 * float(p.separation.max()) /
                                             np.maximum(angle(p.starts, c), 1e-9)))
    return slerp(p.starts[None], goal[None], s)


def build(p: SphereProblem, knots: int = 0, formation_weight: float = 10.0) -> SphereNLP:
    """The NLP of the module docstring (``knots = 0``: :func:`horizon`)."""
    import casadi as ca

    N = knots or horizon(p)
    n = p.n
    d = p.max_step
    Z = ca.SX.sym("X", 3 * n * (N + 1))

    def X(k: int, i: int) -> ca.SX:
        o = 3 * (k * n + i)
        return Z[o:o + 3]

    def chord2(theta: float) -> float:
        return 4.0 * np.sin(theta / 2) ** 2  # |x - y|^2 of unit vectors theta apart

    def add(expr: ca.SX, lo: float, hi: float, scale: float = 1.0) -> None:
        g.append(expr / scale)
        lbg.append(lo / scale)
        ubg.append(hi / scale)

    f = 0
    g, lbg, ubg = [], [], []
    for k in range(N):
        for i in range(n):
            dx = X(k + 1, i) - X(k, i)
            f += ca.dot(dx, dx)
    if p.target is None:
        A = p.graph.adjacency
        for i, j in zip(*np.nonzero(A), strict=True):
            e = X(N, int(i)) - X(N, int(j))
            f += formation_weight * A[i, j] * ca.dot(e, e)
    f = f / chord2(d)
    iu, ju = np.triu_indices(n, 1)
    beta = p.separation[iu, ju]
    for k in range(1, N + 1):
        for i in range(n):
            add(ca.dot(X(k, i), X(k, i)), 1.0, 1.0)
            dx = X(k, i) - X(k - 1, i)
            add(ca.dot(dx, dx), 0.0, chord2(d), chord2(d))
            for ob in p.obstacles:
                e = X(k, i) - ca.DM(ob.axis)
                c2 = chord2(ob.half_angle + d / 2)
                add(ca.dot(e, e), c2, np.inf, c2)
        for a, b, bt in zip(iu, ju, beta, strict=True):
            if bt > 0:
                e = X(k, int(a)) - X(k, int(b))
                c2 = chord2(bt + d)
                add(ca.dot(e, e), c2, np.inf, c2)
    guess = initial_guess(p, N)
    lbx = np.full((N + 1, n, 3), -1.0)
    ubx = np.full((N + 1, n, 3), 1.0)
    lbx[0] = ubx[0] = p.starts
    if p.target is not None:
        lbx[N] = ubx[N] = p.target
    return SphereNLP(nlp={"x": Z, "f": f, "g": ca.vertcat(*g)}, x0=guess.ravel(),
                     lbx=lbx.ravel(), ubx=ubx.ravel(), lbg=np.array(lbg),
                     ubg=np.array(ubg), knots=N, n=n)
