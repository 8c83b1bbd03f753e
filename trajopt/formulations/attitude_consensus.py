"""Quaternion consensus (4.3.6) with ``P = Λ (L ⊗ I4)`` synthesised by an SDP each step.

Consensus runs on the offset-removed attitudes ``p^i = q^i ⊖ q_off^i`` (so that the team
settles at ``q^i = q_off^i ⊗ c``: the offsets rotate the common attitude ``c`` in the
inertial frame, which is what the thesis's 4.5.3 finals show). One Euler step of (4.4.1),
with the set-point term of the leader-follower / leaderless protocols, is::

    y^i   = gain (Σ_j l_ij p^j + k_i (p^i − p_d))          (known at step k)
    p^i+  = p^i − dt Λ^i y^i                                (4.4.1)

and, each step, the blocks ``Λ^i ∈ S⁴`` solve the SDP (real PSD cones)::

    minimise    Σ_i ‖Λ^i − I4‖_F²                 (the P nearest to Γ = L ⊗ I4)
    subject to  0 ⪯ Λ^i ⪯ I4                       (PSD cones of order 4)
                ‖Λ^i y^i‖ ≤ ρ / 2                  (the reference turns at most ρ rad/s)
                p^iᵀ Λ^i y^i = 0                   (4.4.2; mode "norm_constraint" only)
                Bᵀ Σ_i (I − p^i p^iᵀ) Λ^i y^i = 0  (average protocols: the sum keeps the
                                                   direction of the mean m; B ⊥ m)

In mode ``"normalize"`` (section 4.6, the thesis's choice for CURR) each ``p^i+`` is
renormalised after the step; in mode ``"norm_constraint"`` (4.4.2) it is not, and the
norm drifts by O(dt²) per step. The last constraint makes the step preserve, to first
order, the direction of ``Σ p^i``, so the consensus value is the chosen average ``m``
(normalised arithmetic mean, or the sign-aware one of the sign-aligned starts): norm
preservation and mean preservation cannot both hold exactly (the mean of unit vectors is
shorter than 1), which is why the thesis saw "erroneous averages" with (4.4.2) alone.
``Λ = 0`` is always feasible, so the SDP never fails for lack of a feasible point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .. import quaternion as qt
from ..backends import Backend, ConicProgram, smat, solve_conic, svec
from ..errors import SolverError
from ..families.attitudes import AttitudesProblem

_NSV = 10  #: svec length of a symmetric 4 x 4 matrix
_BASIS = np.array([smat(np.eye(_NSV)[k]) for k in range(_NSV)])  # (10, 4, 4)
_SVEC_I = svec(np.eye(4))


@dataclass
class ConsensusLaw:
    """The protocol in offset-removed attitudes.

    Attributes
    ----------
    laplacian
        L, shape (n, n).
    setpoint_gains
        k_i, shape (n,) (0 where agent i has no set-point term).
    setpoints
        p_d, shape (n, 4) (ignored where k_i = 0).
    gain
        Overall gain, 1/s.
    mean
        Unit direction m (4,) whose direction the sum must keep, or None.
    """

    laplacian: np.ndarray
    setpoint_gains: np.ndarray
    setpoints: np.ndarray
    gain: float
    mean: np.ndarray | None

    def drive(self, p: np.ndarray) -> np.ndarray:
        """``y`` (n, 4): the consensus-plus-set-point vector of every agent."""
        pd = self.setpoints
        pd = np.where(np.sum(pd * p, axis=1, keepdims=True) < 0, -pd, pd)
        return self.gain * (self.laplacian @ p + self.setpoint_gains[:, None] * (p - pd))


def law_for(problem: AttitudesProblem) -> tuple[ConsensusLaw, np.ndarray]:
    """The :class:`ConsensusLaw` of ``problem`` and the starting ``p(0)`` (n, 4).

    For the sign-aware average the starts are flipped into one hemisphere first (the same
    attitudes), so that consensus on them converges to :func:`quaternion.sign_aware_mean`.
    """
    n = problem.n
    off = problem.offsets
    p0 = np.array([qt.difference(q, o) for q, o in zip(problem.q0, off, strict=True)])
    L = problem.graph.laplacian if problem.protocol != "independent" else np.zeros((n, n))
    k = np.zeros(n)
    pd = np.tile(qt.IDENTITY, (n, 1))
    mean = None
    if problem.protocol in ("rendezvous", "formation"):
        if problem.average == "sign_aware":
            mean = qt.sign_aware_mean(p0)
            p0 = qt.align_signs(p0, mean)
        else:
            mean = qt.arithmetic_mean(p0)
    else:
        rows = [problem.leader] if problem.protocol == "leader_follower" else range(n)
        for i in rows:
            k[i] = 1.0
            pd[i] = qt.difference(problem.spacecraft[i].goal, off[i])
    return ConsensusLaw(laplacian=L, setpoint_gains=k, setpoints=pd, gain=problem.gain,
                        mean=mean), p0


def _complement(m: np.ndarray) -> np.ndarray:
    """Orthonormal basis (4, 3) of the complement of unit ``m``."""
    u, _, _ = np.linalg.svd(np.eye(4) - np.outer(m, m))
    return u[:, :3]


def sdp_program(p: np.ndarray, y: np.ndarray, rate_limit: float, mode: str,
                mean: np.ndarray | None) -> ConicProgram:
    """The SDP of the module docstring for one step, in standard conic form.

    ``p``, ``y`` have shape (n, 4); variables are ``svec(Λ^i)`` stacked, shape (10 n,).
    """
    n = len(p)
    nv = _NSV * n
    M = np.einsum("kab,ib->iak", _BASIS, y)  # (n, 4, 10): Λ^i y^i = M[i] @ svec(Λ^i)
    blocks: list[tuple[str, int, np.ndarray, np.ndarray]] = []  # (cone, size, A, b)

    def block(i: int, rows: np.ndarray) -> np.ndarray:
        a = np.zeros((rows.shape[0], nv))
        a[:, _NSV * i:_NSV * (i + 1)] = rows
        return a

    zero_rows = []
    if mode == "norm_constraint":
        zero_rows += [block(i, (p[i] @ M[i])[None]) for i in range(n)]
    if mean is not None:
        B = _complement(mean)
        tangent = np.eye(4)[None] - np.einsum("ia,ib->iab", p, p)
        zero_rows.append(np.hstack([B.T @ tangent[i] @ M[i] for i in range(n)]))
    if zero_rows:
        a = np.vstack(zero_rows)
        blocks.append(("zero", a.shape[0], a, np.zeros(a.shape[0])))
    eye10 = np.eye(_NSV)
    for i in range(n):
        blocks.append(("psd", 4, block(i, -eye10), np.zeros(_NSV)))
        blocks.append(("psd", 4, block(i, eye10), _SVEC_I))
        soc_a = np.zeros((5, nv))
        soc_a[1:] = block(i, -M[i])
        b = np.zeros(5)
        b[0] = rate_limit / 2
        blocks.append(("soc", 5, soc_a, b))
    A = sp.vstack([sp.csc_matrix(a) for _, _, a, _ in blocks], format="csc")
    b = np.concatenate([bb for _, _, _, bb in blocks])
    return ConicProgram(P=2 * sp.identity(nv, format="csc"), q=-2 * np.tile(_SVEC_I, n), A=A,
                        b=b, cones=[(k, s) for k, s, _, _ in blocks])


def synthesise(p: np.ndarray, law: ConsensusLaw, rate_limit: float, mode: str,
               solver: str | Backend = "clarabel") -> tuple[np.ndarray, np.ndarray]:
    """Solve the SDP at ``p`` (n, 4); returns (Λ blocks (n, 4, 4), y (n, 4)).

    Raises :class:`SolverError` when the conic solver fails (the problem is always
    feasible, so any failure is numerical).
    """
    y = law.drive(p)
    if np.abs(y).max() < 1e-14:
        return np.repeat(np.eye(4)[None], len(p), axis=0), y
    prog = sdp_program(p, y, rate_limit, mode, law.mean)
    sol = solve_conic(prog, solver) if isinstance(solver, str) else solver.solve(prog, {})
    if not sol.status.ok:
        name = solver if isinstance(solver, str) else solver.name
        raise SolverError(f"consensus SDP: {name} returned {sol.status} ({sol.raw_status})")
    lam = np.array([smat(v) for v in sol.x.reshape(len(p), _NSV)])
    return lam, y


def step(p: np.ndarray, law: ConsensusLaw, dt: float, rate_limit: float, mode: str,
         solver: str | Backend = "clarabel") -> tuple[np.ndarray, np.ndarray]:
    """One consensus step: returns (p(k+1) (n, 4), Λ (n, 4, 4))."""
    lam, y = synthesise(p, law, rate_limit, mode, solver)
    nxt = p - dt * np.einsum("iab,ib->ia", lam, y)
    if mode == "normalize":
        nxt = qt.normalize(nxt)
    return nxt, lam


def consensus_error(p: np.ndarray) -> float:
    """Largest rotation angle between any two rows of ``p`` (n, 4), rad."""
    n = len(p)
    if n < 2:
        return 0.0
    return float(max(qt.angle_between(p[i], p[j]) for i in range(n) for j in range(i + 1, n)))
