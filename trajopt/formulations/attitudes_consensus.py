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

import functools
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from trajopt.backends import (
    Backend,
    ConicProgram,
    csc_from_dense,
    smat,
    solve_conic,
    svec,
    svec_indices,
)
from trajopt.core.errors import SolverError
from trajopt.families.attitudes import AttitudesProblem
from trajopt.maths import quaternion as qt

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
    # rows: the zero block, then per agent PSD(-Λ) 10, PSD(I - Λ) 10, SOC 5; assembled
    # densely and converted once (the same matrix as stacking the blocks as sparse ones)
    n_zero = (n if mode == "norm_constraint" else 0) + (3 if mean is not None else 0)
    per = 2 * _NSV + 5
    A = np.zeros((n_zero + per * n, nv))
    b = np.zeros(n_zero + per * n)
    r = 0
    if mode == "norm_constraint":
        for i in range(n):
            A[r, _NSV * i:_NSV * (i + 1)] = p[i] @ M[i]
            r += 1
    if mean is not None:
        B = _complement(mean)
        tangent = np.eye(4)[None] - np.einsum("ia,ib->iab", p, p)
        A[r:r + 3] = np.hstack([B.T @ tangent[i] @ M[i] for i in range(n)])
        r += 3
    cones: list[tuple[str, int]] = [("zero", n_zero)] if n_zero else []
    eye10 = np.eye(_NSV)
    for i in range(n):
        cols = slice(_NSV * i, _NSV * (i + 1))
        A[r:r + _NSV, cols] = -eye10
        A[r + _NSV:r + 2 * _NSV, cols] = eye10
        b[r + _NSV:r + 2 * _NSV] = _SVEC_I
        A[r + 2 * _NSV + 1:r + per, cols] = -M[i]
        b[r + 2 * _NSV] = rate_limit / 2
        cones += [("psd", 4), ("psd", 4), ("soc", 5)]
        r += per
    return ConicProgram(P=_objective_matrix(nv), q=-2 * np.tile(_SVEC_I, n),
                        A=csc_from_dense(A), b=b, cones=cones)


@functools.lru_cache(maxsize=16)
def _objective_matrix(nv: int) -> sp.csc_matrix:
    """``P = 2 I`` of the SDP's objective (shared by the programs: do not modify)."""
    return 2 * sp.identity(nv, format="csc")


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
    lam = _smat_rows(sol.x.reshape(len(p), _NSV))
    return lam, y


_ROWS, _COLS = svec_indices(4)
_SCALE = np.where(_ROWS == _COLS, 1.0, np.sqrt(2.0))


def _smat_rows(v: np.ndarray) -> np.ndarray:
    """:func:`~trajopt.backends.smat` of every row of ``v`` (n, 10): shape (n, 4, 4), the
    same operations (so the same bits) without a Python loop."""
    vals = v / _SCALE
    out = np.zeros((len(v), 4, 4))
    out[:, _ROWS, _COLS] = vals
    out[:, _COLS, _ROWS] = vals
    return out


def step(p: np.ndarray, law: ConsensusLaw, dt: float, rate_limit: float, mode: str,
         solver: str | Backend = "clarabel") -> tuple[np.ndarray, np.ndarray]:
    """One consensus step: returns (p(k+1) (n, 4), Λ (n, 4, 4))."""
    lam, y = synthesise(p, law, rate_limit, mode, solver)
    nxt = p - dt * np.einsum("iab,ib->ia", lam, y)
    if mode == "normalize":
        nxt = qt.normalize(nxt)
    return nxt, lam


#: Largest fraction of the way from p^i to its neighbours' average that one closed-form
#: step goes (dt gain s_i (L_ii + k_i) <= LAZY): the lazy Jacobi step is stable on every
#: graph (the eigenvalues of I - LAZY D^-1 L lie in [0, 1]); the SDP's Λ ⪯ I is not
#: (dt gain n > 2 on the complete graph of n > 10 spacecraft at dt = 0.2 s).
LAZY = 0.5


def closed_form_step(p: np.ndarray, law: ConsensusLaw, dt: float, rate_limit: float,
                     degrees: np.ndarray | None = None) -> np.ndarray:
    """One consensus step without an SDP (``consensus = "closed_form"``): p(k+1) (n, 4).

    Per agent, ``Λ^i = I − (1 − s_i) ŷ ŷᵀ`` (``ŷ = y^i/|y^i|``), so ``Λ^i y^i = s_i y^i``:
    without the mean constraint this is the SDP's exact minimiser (any ``Λ`` with
    ``|Λ y| <= |y| s`` has ``‖Λ − I‖_F >= |(I − Λ) ŷ| >= 1 − s``, attained here, and
    ``0 ⪯ Λ ⪯ I``). ``s_i = min(1, ρ / (2 |y^i|), LAZY / (dt gain d_i))``: the turn-rate
    bound, and no step beyond :data:`LAZY` of the way to the neighbours' average
    (``d_i = L_ii + k_i``, ``degrees`` if given), which keeps the reference from
    oscillating on dense graphs. The step is renormalised (mode ``"normalize"``). For an
    average protocol (``law.mean`` set) the team is then turned by the one rotation
    ``r`` with ``r ⊗ mean(p⁺) ∥ m``: left multiplication by a unit quaternion is an
    orthogonal linear map, so it keeps every norm and every pairwise angle and maps the
    normalised mean onto ``m`` exactly; the SDP's linear constraint keeps it to first
    order. The consensus value is therefore the same ``m`` (cross-checked against the SDP
    in tests/test_attitude_teams.py). O(n) work, no solver.
    """
    y = law.drive(p)
    if degrees is None:
        degrees = np.diag(np.asarray(law.laplacian)) + law.setpoint_gains
    ny = np.linalg.norm(y, axis=1)
    with np.errstate(divide="ignore"):
        s = np.minimum.reduce([np.ones(len(p)),
                               np.where(ny > 0, rate_limit / 2 / np.where(ny > 0, ny, 1), 1),
                               LAZY / (dt * law.gain * np.maximum(degrees, 1e-12))])
    nxt = qt.normalize(p - dt * s[:, None] * y)
    if law.mean is not None:
        mu = nxt.mean(axis=0)
        if np.linalg.norm(mu) > 1e-9:
            mu = mu / np.linalg.norm(mu)
            r = qt.multiply(law.mean, qt.conjugate(mu))
            nxt = qt.normalize(qt.multiply(np.broadcast_to(r, nxt.shape), nxt))
    return nxt


def consensus_error(p: np.ndarray) -> float:
    """Largest rotation angle between any two rows of ``p`` (n, 4), rad."""
    n = len(p)
    if n < 2:
        return 0.0
    return float(max(qt.angle_between(p[i], p[j]) for i in range(n) for j in range(i + 1, n)))
