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
  posed here as the equivalent second-order cone ``|(μI + G)^½ v| <= sqrt(2(μ + cos β))``
  (:func:`pair_lmi` and :func:`pair_soc_factor` give both; the tests check they agree);
- after the tangent step |x + u| >= 1, and both the linear cone constraint and the
  μ-shifted one imply the same inequality for the *normalised* vectors when the cosine
  bound is positive (``x̂ᵀc = xᵀc/|x|``), so the constraints hold at the samples;
- the margins δ/2 (cones) and δ (pairs) make them hold on the whole great-circle arc
  between samples: every point of a step of at most δ is within δ/2 of one of its ends,
  and for a pair the arc minimum is at least (θ_k + θ_{k+1} - 2δ)/2 (triangle inequality);
- u = 0, Λ = 0 is feasible whenever x_k satisfies the constraints, so the program never
  becomes infeasible (recursive feasibility), and Λ ⪰ 0 keeps the Lyapunov decrease of
  Theorem 4.1/5.1 (yᵀu <= 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..backends import ConicProgram, smat, svec

#: Variables of Λ^i in svec form.
NSV = 6
#: svec basis matrices of S^3.
_BASIS = [smat(np.eye(NSV)[k]) for k in range(NSV)]
#: Extra tightening of every cosine bound (keeps the true bounds strict), dimensionless.
COS_TIGHTEN = 1e-9


def g_matrix() -> np.ndarray:
    """G = [[0, I3], [I3, 0]] of (3.4.7), shape (6, 6)."""
    z, i = np.zeros((3, 3)), np.eye(3)
    return np.block([[z, i], [i, z]])


def pair_soc_factor(mu: float) -> np.ndarray:
    """(μ I6 + G)^½, shape (6, 6); μ must exceed 1 = max |eig(G)| (3.4.8)."""
    if mu <= 1.0:
        raise ValueError("mu must be larger than 1, the largest |eigenvalue| of G")
    w, V = np.linalg.eigh(mu * np.eye(6) + g_matrix())
    return (V * np.sqrt(w)) @ V.T


def pair_lmi(v: np.ndarray, cos_bound: float, mu: float) -> np.ndarray:
    """The 7x7 matrix of the LMI (3.4.9)/(5.4.10) for a stacked pair v (6,)."""
    M = np.linalg.inv(mu * np.eye(6) + g_matrix())
    top = np.concatenate([[2 * (mu + cos_bound)], v])
    return np.block([[top[None, :]], [v[:, None], M]])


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
    """

    x: np.ndarray
    y: np.ndarray
    dt: float
    max_step: float
    pairs: np.ndarray
    pair_cos: np.ndarray
    obstacles: list[tuple[int, np.ndarray, float]]
    mu: float = 2.0


def nominal_step(x: np.ndarray, y: np.ndarray, dt: float, max_step: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Projected consensus step and its saturation factor: (u_nom (n, 3), σ (n,))."""
    P = np.eye(3)[None] - x[:, :, None] * x[:, None, :]
    u = -dt * np.einsum("nij,nj->ni", P, y)
    nrm = np.linalg.norm(u, axis=1)
    lim = np.tan(max_step)
    sig = np.where(nrm > lim, lim / np.maximum(nrm, 1e-300), 1.0)
    return u * sig[:, None], sig


def build(d: StepData, rho: float = 1e-6) -> ConicProgram:
    """The conic program of the module docstring for one step.

    Variable order: ``[u^1 .. u^n (3 each), svec(Λ^1) .. svec(Λ^n) (6 each)]``.
    """
    n = d.x.shape[0]
    nu, nv = 3 * n, 9 * n
    lam0 = nu
    u_nom, sig = nominal_step(d.x, d.y, d.dt, d.max_step)
    tan_d = np.tan(d.max_step)
    w_u = 1.0 / tan_d**2
    blocks: list[tuple[str, int, np.ndarray, np.ndarray]] = []  # (cone, size, A, b)

    # zero cone: dynamics u + dt Λ y = 0 (3n rows) and tangent xᵀu = 0 (n rows)
    Az = np.zeros((4 * n, nv))
    for i in range(n):
        Az[3 * i:3 * i + 3, 3 * i:3 * i + 3] = np.eye(3)
        Az[3 * i:3 * i + 3, lam0 + NSV * i:lam0 + NSV * (i + 1)] = d.dt * lambda_operator(d.y[i])
        Az[3 * n + i, 3 * i:3 * i + 3] = d.x[i]
    blocks.append(("zero", 4 * n, Az, np.zeros(4 * n)))
    # nonnegative cone: obstacle cones, c·u <= cos - c·x
    if d.obstacles:
        An = np.zeros((len(d.obstacles), nv))
        bn = np.zeros(len(d.obstacles))
        for r, (i, c, cb) in enumerate(d.obstacles):
            An[r, 3 * i:3 * i + 3] = c
            bn[r] = cb - COS_TIGHTEN - c @ d.x[i]
        blocks.append(("nonneg", len(d.obstacles), An, bn))
    # second-order cones: step bounds
    for i in range(n):
        A = np.zeros((4, nv))
        A[1:, 3 * i:3 * i + 3] = -np.eye(3)
        blocks.append(("soc", 4, A, np.array([tan_d, 0.0, 0.0, 0.0])))
    # second-order cones: pairwise angles, |S (xv + E u)| <= sqrt(2 (mu + cos))
    if len(d.pairs):
        S = pair_soc_factor(d.mu)
        for (i, j), cb in zip(d.pairs, d.pair_cos, strict=True):
            A = np.zeros((7, nv))
            A[1:, 3 * i:3 * i + 3] = -S[:, :3]
            A[1:, 3 * j:3 * j + 3] = -S[:, 3:]
            xv = np.concatenate([d.x[i], d.x[j]])
            b = np.concatenate([[np.sqrt(2 * (d.mu + cb - COS_TIGHTEN))], S @ xv])
            blocks.append(("soc", 7, A, b))
    # PSD cones: Λ^i ⪰ 0, s = svec(Λ^i)
    for i in range(n):
        A = np.zeros((NSV, nv))
        A[:, lam0 + NSV * i:lam0 + NSV * (i + 1)] = -np.eye(NSV)
        blocks.append(("psd", 3, A, np.zeros(NSV)))

    P_diag = np.concatenate([np.full(nu, 2 * w_u), np.full(NSV * n, 2 * rho)])
    lam_nom = np.concatenate([
        svec(s * (np.eye(3) - np.outer(xi, xi))) for xi, s in zip(d.x, sig, strict=True)])
    q = np.concatenate([-2 * w_u * u_nom.ravel(), -2 * rho * lam_nom])
    A = sp.csc_matrix(np.vstack([blk[2] for blk in blocks]))
    b = np.concatenate([blk[3] for blk in blocks])
    return ConicProgram(q=q, A=A, b=b, cones=[(k, s) for k, s, _, _ in blocks],
                        P=sp.diags(P_diag))


def decode(d: StepData, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(next unit positions (n, 3), Λ (n, 3, 3)) from a solution vector."""
    n = d.x.shape[0]
    u = z[:3 * n].reshape(n, 3)
    lam = np.array([smat(z[3 * n + NSV * i:3 * n + NSV * (i + 1)]) for i in range(n)])
    x = d.x + u
    return x / np.linalg.norm(x, axis=1, keepdims=True), lam
