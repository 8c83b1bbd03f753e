"""The per-step semidefinite program of chapter 5 (consensus + Q-CAC on the unit sphere).

At step k, with unit positions x_k^i and consensus directions y^i (the rows of
``(L ⊗ I3) x_k`` plus any virtual-leader term, times the gain), the program synthesises
Λ^i ∈ S^3 (5.4.1) and the tangent steps u^i for all vehicles at once (the thesis's single
SDP, section 5.4)::

    minimise    sum_i w_u |u^i - u_nom^i|^2 + rho |svec(Λ^i - Λ_nom^i)|^2
    subject to  u^i = -dt Λ^i y^i                                      (5.4.1)-(5.4.2)
                x_k^iᵀ u^i = 0                                          (5.4.3)
                Λ^i ⪰ 0                                     (real 3x3 PSD cone)
                |u^i| <= tan δ                               (step of at most δ rad)
                (x_k^i + u^i)ᵀ c_o <= cos(α_o + δ/2)     obstacle cones (5.4.4)-(5.4.9)
                vᵀ (μ I6 + G) v <= 2 (μ + cos(β^ij + δ)),
                    v = [x_k^i + u^i; x_k^j + u^j]        pairwise angles (5.4.10)

and the next positions are x_{k+1}^i = (x_k^i + u^i) / |x_k^i + u^i|. The nominal step is
the projected consensus step u_nom = -dt P_i y^i (P_i = I - x x^T, Λ_nom = P_i) scaled down
to the step bound.

Why these constraints are exact enough:

- the μ-shifted form (3.4.8) is, for unit vectors, exactly x^iᵀx^j <= cos β; it is the
  Schur-complement LMI (3.4.9) ``[[2(μ + cos β), vᵀ], [v, M]] ⪰ 0``, M = (μI + G)^-1,
  posed here (through :mod:`trajopt.maths.qcac`) as the equivalent second-order cone
  ``|R v| <= sqrt(2(μ + cos β))``, RᵀR = μI + G, in rotated form (the tests check it
  against ``qcac.lmi_holds``);
- after the tangent step |x + u| >= 1, and both the linear cone constraint and the
  μ-shifted one imply the same inequality for the *normalised* vectors when the cosine
  bound is positive (``x̂ᵀc = xᵀc/|x|``), so the constraints hold at the samples;
- the margins δ/2 (cones) and δ (pairs) make them hold on the whole great-circle arc
  between samples: every point of a step of at most δ is within δ/2 of one of its ends,
  and for a pair the arc minimum is at least (θ_k + θ_{k+1} - 2δ)/2 (triangle inequality);
- u = 0, Λ = 0 is always feasible (a bound the current state already misses by the last
  solve's rounding is relaxed to the current value), so the program never becomes
  infeasible, and Λ ⪰ 0 keeps the Lyapunov decrease of Theorem 4.1/5.1 (yᵀu <= 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from trajopt.backends import ConicProgram, smat, svec
from trajopt.maths import qcac

#: Variables of Λ^i in svec form.
NSV = 6
#: svec basis matrices of S^3.
_BASIS = [smat(np.eye(NSV)[k]) for k in range(NSV)]
#: Tightening of every cosine bound in the program, so that a solution accurate to the
#: solver's tolerance (~1e-8) still meets the exact bound, dimensionless.
COS_TIGHTEN = 1e-7


def _skew(v: np.ndarray) -> np.ndarray:
    """[v x], shape (3, 3)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def lambda_operator(y: np.ndarray) -> np.ndarray:
    """B (3, 6) with ``Λ @ y == B @ svec(Λ)`` for symmetric Λ."""
    return np.stack([E @ y for E in _BASIS], axis=1)


@dataclass
class StepData:
    """One step's data (positions, directions, constraints in play).

    Attributes
    ----------
    x
        Unit positions (n, 3).
    y
        Consensus directions (n, 3) (gain included), 1/s.
    dt
        Time step, s.
    max_step
        δ, rad.
    pairs
        Index pairs (P, 2) whose angle constraint is in play, with ``pair_cos`` (P,)
        the cosine bounds cos(β^ij + δ).
    obstacles
        (vehicle, axis (3,), cosine bound cos(α + δ/2)) triples in play.
    mu
        The μ of the shift (3.4.8), > 1.
    skew
        Add a skew-symmetric part [k x] to each Λ^i (3 more variables): sideways motion
        without changing the Lyapunov decrease yᵀΛy of Theorem 4.1 (not in the thesis).
    """

    x: np.ndarray
    y: np.ndarray
    dt: float
    max_step: float
    pairs: np.ndarray
    pair_cos: np.ndarray
    obstacles: list[tuple[int, np.ndarray, float]]
    mu: float = 2.0
    skew: bool = False


def nominal_step(x: np.ndarray, y: np.ndarray, dt: float, max_step: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Projected consensus step and its saturation factor: (u_nom (n, 3), σ (n,))."""
    P = np.eye(3)[None] - x[:, :, None] * x[:, None, :]
    u = -dt * np.einsum("nij,nj->ni", P, y)
    nrm = np.linalg.norm(u, axis=1)
    lim = np.tan(max_step)
    sig = np.where(nrm > lim, lim / np.maximum(nrm, 1e-300), 1.0)
    return u * sig[:, None], sig


def build(d: StepData, rho: float = 1.0) -> ConicProgram:
    """The conic program of the module docstring for one step.

    The variables are, per vehicle, ``svec(Λ^i)`` (6) and, with ``d.skew``, the 3
    entries k^i of the skew part ``[k^i x]``; the steps are eliminated,
    ``u^i = C_i [svec(Λ^i); k^i]`` with ``C_i = -dt [B(y^i), -[y^i x]]``
    (:func:`lambda_operator`), which keeps the program small and well conditioned.
    """
    n = d.x.shape[0]
    nb = NSV + (3 if d.skew else 0)
    nv = nb * n
    u_nom, sig = nominal_step(d.x, d.y, d.dt, d.max_step)
    tan_d = np.tan(d.max_step)
    w_u = 1.0 / tan_d**2
    C = [-d.dt * (np.hstack([lambda_operator(d.y[i]), -_skew(d.y[i])]) if d.skew
                  else lambda_operator(d.y[i])) for i in range(n)]

    def cols(i: int) -> slice:
        return slice(nb * i, nb * (i + 1))

    def lam_cols(i: int) -> slice:
        return slice(nb * i, nb * i + NSV)

    blocks: list[tuple[str, int, np.ndarray, np.ndarray]] = []  # (cone, size, A, b)
    # zero cone: tangent x_kᵀ u = 0 (5.4.3)
    Az = np.zeros((n, nv))
    for i in range(n):
        Az[i, cols(i)] = d.x[i] @ C[i]
    blocks.append(("zero", n, Az, np.zeros(n)))
    # nonnegative cone: obstacle cones, c·u <= cos - c·x
    if d.obstacles:
        An = np.zeros((len(d.obstacles), nv))
        bn = np.zeros(len(d.obstacles))
        for r, (i, c, cb) in enumerate(d.obstacles):
            An[r, cols(i)] = c @ C[i]
            # never ask more than u = 0 gives (a state on the bound, met by the last
            # step only to the solver's accuracy, keeps u = 0 feasible)
            bn[r] = max(cb - COS_TIGHTEN - c @ d.x[i], 0.0)
        blocks.append(("nonneg", len(d.obstacles), An, bn))
    # second-order cones: step bounds |u| <= tan δ
    for i in range(n):
        A = np.zeros((4, nv))
        A[1:, cols(i)] = -C[i]
        blocks.append(("soc", 4, A, np.array([tan_d, 0.0, 0.0, 0.0])))
    # second-order cones: pairwise angles vᵀQv <= r², Q = μI + G, v = xv + E u, written
    # as the rotated cone |S E u|² <= t·1 with t = r² - xvᵀQxv - 2 xvᵀQ E u (scaled by
    # γ = tan δ: |[2 S E u; t/γ - γ]| <= t/γ + γ), which keeps every entry of the size
    # of the step and so stays well conditioned when the constraint is active
    if len(d.pairs):
        S = qcac.soc_factor(3, d.mu)
        Q = qcac.shifted_matrix(3, d.mu)
        gam = tan_d
        for (i, j), cb in zip(d.pairs, d.pair_cos, strict=True):
            xv = np.concatenate([d.x[i], d.x[j]])
            SEu = np.zeros((6, nv))
            SEu[:, cols(i)] = S[:, :3] @ C[i]
            SEu[:, cols(j)] = S[:, 3:] @ C[j]
            g = np.zeros(nv)
            g[cols(i)] = 2 * (Q @ xv)[:3] @ C[i]
            g[cols(j)] = 2 * (Q @ xv)[3:] @ C[j]
            t0 = max(2 * (d.mu + cb - COS_TIGHTEN) - xv @ Q @ xv, 0.0)  # t = t0 - g·z
            A = np.zeros((8, nv))
            A[0] = g / gam  # s0 = (t0 - g z)/γ + γ
            A[1:7] = -2 * SEu
            A[7] = g / gam  # s7 = (t0 - g z)/γ - γ
            b = np.concatenate([[t0 / gam + gam], np.zeros(6), [t0 / gam - gam]])
            blocks.append(("soc", 8, A, b))
    # PSD cones: Λ^i ⪰ 0, s = svec(Λ^i)
    for i in range(n):
        A = np.zeros((NSV, nv))
        A[:, lam_cols(i)] = -np.eye(NSV)
        blocks.append(("psd", 3, A, np.zeros(NSV)))

    P = np.zeros((nv, nv))
    q = np.zeros(nv)
    for i in range(n):
        lam_nom = np.zeros(nb)
        lam_nom[:NSV] = svec(sig[i] * (np.eye(3) - np.outer(d.x[i], d.x[i])))
        P[cols(i), cols(i)] = 2 * (w_u * C[i].T @ C[i] + rho * np.eye(nb))
        q[cols(i)] = -2 * (w_u * C[i].T @ u_nom[i] + rho * lam_nom)
    A = sp.csc_matrix(np.vstack([blk[2] for blk in blocks]))
    b = np.concatenate([blk[3] for blk in blocks])
    return ConicProgram(q=q, A=A, b=b, cones=[(k, s) for k, s, _, _ in blocks],
                        P=sp.csc_matrix(P))


def decode(d: StepData, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(next unit positions (n, 3), Λ (n, 3, 3)) from a solution vector; the step is
    projected on the tangent plane (the solver meets (5.4.3) only to its tolerance)."""
    n = d.x.shape[0]
    nb = NSV + (3 if d.skew else 0)
    lam = np.array([smat(z[nb * i:nb * i + NSV]) + (_skew(z[nb * i + NSV:nb * (i + 1)])
                                                    if d.skew else 0.0) for i in range(n)])
    u = -d.dt * np.einsum("nij,nj->ni", lam, d.y)
    # (5.4.3) exactly: remove the radial part the solver left at its tolerance, so that
    # |x + u| >= 1 and normalising can only widen the angles
    u = u - np.einsum("ni,ni->n", u, d.x)[:, None] * d.x
    x = d.x + u
    return x / np.linalg.norm(x, axis=1, keepdims=True), lam
