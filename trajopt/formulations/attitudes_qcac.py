"""Consensus-based Q-CAC (4.4.4): one small convex program per spacecraft and step.

Given the spacecraft's ``q(k+1)`` (already fixed by ``w(k)``), ``w(k)`` and a guidance
attitude ``q_N`` (the look-ahead consensus attitude), the unknowns
``z = [τ(k), w(k+1), q(k+2)]`` (10 variables) solve::

    minimise    a ‖w(k+1) − w_N‖² + ‖q(k+2) − q_N‖² + ε ‖τ(k)‖²
    subject to  F(k) z = y(k)                                  (4.3.4)/(4.3.5), 7 rows
                |w_j(k+1)| <= w_max,  |τ_j(k)| <= τ_max          (per axis), 12 rows
                q(k+2)ᵀ (mu I + Ã_c) q(k+2) <= mu               (4.4.14), one per cone
                |q(k+2) · q_o| <= cos(φ/2)       attitude separation from q_o (4.5.2)

``‖q(k+2) − q_N‖`` equals ``‖q(k+2) ⊖ q_N − [0,0,0,1]‖`` (``Q(q_N)`` is orthogonal), the
thesis's ``q(k+2) ⊖ q_N`` objective with ``q_N`` taken on ``q(k+1)``'s side; ``w_N = 0``.
The cone constraint is posed as the SOC ``‖S q‖ <= √mu`` (default) or as the LMI
(4.4.14) with a PSD cone of order 5; both describe the same set (tested). ``q(k+2)`` is
the unnormalised Euler step of a unit ``q(k+1)``, so ``|q(k+2)| >= 1`` and the convex
constraint implies ``q̂ᵀ Ã q̂ <= 0`` for the normalised ``q̂`` (see :mod:`trajopt.maths.qcac`):
every sample of the flown trajectory meets the cone it was planned against.

The rate weight ``a`` is set from a time constant ``T`` (s): without limits the program
commands ``w ≈ e / T`` for a small rotation error ``e``, i.e. ``a = dt T / 4 − dt² / 4``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from trajopt.backends import (
    Backend,
    ConicProgram,
    Solution,
    csc_from_dense,
    solve_conic,
    svec,
    svec_operator,
)
from trajopt.maths import qcac
from trajopt.maths import quaternion as qt
from trajopt.models import dynamics as dyn

#: Regularisation of the torques in the objective (keeps the minimiser unique).
TORQUE_WEIGHT = 1e-6
N_VARS = 10  #: τ (3), w(k+1) (3), q(k+2) (4)


@dataclass
class Cone:
    """One active keep-out constraint: body camera (3,), inertial obstacle (3,), angle
    (rad, the required angle plus any planning margin)."""

    camera: np.ndarray
    obstacle: np.ndarray
    angle: float


def rate_weight(dt: float, time_constant: float) -> float:
    """``a`` of the module docstring, clipped to stay positive."""
    return max(dt * time_constant / 4 - dt * dt / 4, 1e-6)


def program(J: np.ndarray, q_next: np.ndarray, w: np.ndarray, q_goal: np.ndarray,
            cones: list[Cone], dt: float, max_rate: float, max_torque: float,
            weight: float, cone_form: str = "soc", mu_margin: float = 0.1,
            separations: list[tuple[np.ndarray, float]] = ()) -> ConicProgram:
    """The program of the module docstring in standard conic form (variables ``z``): the
    one :class:`ProgramBuilder` program (a relax run builds its constant parts once and
    reuses them; this builds them for a single program)."""
    return ProgramBuilder(J, dt, max_rate, max_torque, weight, cone_form,
                          mu_margin).build(q_next, w, q_goal, cones, separations)


class ProgramBuilder:
    """The Q-CAC program of one spacecraft over a whole run (the only construction of
    it; :func:`program` is a one-off builder): the parts that do not change between
    steps (the bounds, ``P``, the constant blocks of ``F(k)`` and of the LMI operator)
    are built once; each :meth:`build` only writes the numbers of the step into a dense
    array and converts it once. tests/test_fast_paths.py checks it bit for bit against
    the program written out block by block from the module docstring. The programs
    share one ``P`` matrix: do not modify it in place.

    Parameters are those of :func:`program` that stay fixed during a run: ``J`` (3,)
    kg m², ``dt`` s, ``max_rate`` rad/s, ``max_torque`` N m, the rate ``weight``,
    ``cone_form`` (``"soc"`` or ``"lmi"``) and ``mu_margin``.
    """

    def __init__(self, J: np.ndarray, dt: float, max_rate: float, max_torque: float,
                 weight: float, cone_form: str = "soc", mu_margin: float = 0.1) -> None:
        self.J = np.asarray(J, float)
        F, _ = dyn.dynamics_constraint(self.J, qt.IDENTITY, np.zeros(3), dt)
        self.dt, self.cone_form, self.mu_margin = dt, cone_form, mu_margin
        self._half_dt = -0.5 * dt  # F(k)[3:7, 3:6] = -dt/2 Π(q(k+1))
        self._head = np.zeros((19, N_VARS))  # dynamics (7) and bound (12) rows
        self._head[0:7] = F
        self._head[7:10, 3:6] = np.eye(3)
        self._head[10:13, 3:6] = -np.eye(3)
        self._head[13:16, 0:3] = np.eye(3)
        self._head[16:19, 0:3] = -np.eye(3)
        self._bounds = np.r_[np.full(6, max_rate), np.full(6, max_torque)]
        P = np.diag(np.r_[np.full(3, 2 * TORQUE_WEIGHT), np.full(3, 2 * weight),
                          np.full(4, 2.0)])
        self.P = sp.csc_matrix(P)
        self._cone_rows = 5 if cone_form == "soc" else 15
        if cone_form == "lmi":
            _, Fs = qcac.attitude_cone_lmi_terms(np.zeros((4, 4)), 1.0)
            self._lmi_op = -svec_operator([(Fk, 6 + k) for k, Fk in enumerate(Fs)],
                                          N_VARS, 5)

    def build(self, q_next: np.ndarray, w: np.ndarray, q_goal: np.ndarray,
              cones: list[Cone], separations: list[tuple[np.ndarray, float]] = ()
              ) -> ConicProgram:
        """The program of step ``k`` (arguments as in :func:`program`)."""
        q_next = np.asarray(q_next, float)
        w = np.asarray(w, float)
        q_goal = -q_goal if q_goal @ q_next < 0 else q_goal
        nc, ns = len(cones), len(separations)
        m = 19 + self._cone_rows * nc + 2 * ns
        A = np.zeros((m, N_VARS))
        b = np.empty(m)
        A[:19] = self._head
        A[3:7, 3:6] = self._half_dt * qt.pi_matrix(q_next)
        b[0:3] = (np.eye(3) + self.dt * dyn.upsilon(self.J, w)) @ w
        b[3:7] = q_next
        b[7:19] = self._bounds
        cone_list: list[tuple[str, int]] = [("zero", 7), ("nonneg", 12)]
        r = 19
        for c in cones:
            At = qcac.attitude_cone_matrix(c.camera, c.obstacle, c.angle)
            mu = qcac.attitude_cone_shift(c.angle, self.mu_margin)
            if self.cone_form == "soc":
                a, bb = qcac.attitude_cone_soc_rows(At, mu)
                A[r:r + 5, 6:10] = a
                b[r:r + 5] = bb
                cone_list.append(("soc", 5))
            else:
                F0, _ = qcac.attitude_cone_lmi_terms(At, mu)
                A[r:r + 15] = self._lmi_op
                b[r:r + 15] = svec(F0)
                cone_list.append(("psd", 5))
            r += self._cone_rows
        for q_o, angle in separations:
            A[r, 6:10], A[r + 1, 6:10] = q_o, -np.asarray(q_o)
            b[r:r + 2] = np.cos(angle / 2)
            r += 2
        if ns:
            cone_list.append(("nonneg", 2 * ns))
        q = np.zeros(N_VARS)
        q[6:10] = -2 * q_goal
        return ConicProgram(P=self.P, q=q, A=csc_from_dense(A), b=b, cones=cone_list)


def solve(prog: ConicProgram, solver: str | Backend = "clarabel"
          ) -> tuple[Solution, dict]:
    """Solve with a backend name or an already resolved :class:`Backend` (faster in a
    loop); returns the solution and ``{"tau", "w", "q"}`` (None entries on failure)."""
    sol = solve_conic(prog, solver) if isinstance(solver, str) else solver.solve(prog, {})
    if not sol.status.ok or sol.x is None:
        return sol, {"tau": None, "w": None, "q": None}
    x = sol.x
    return sol, {"tau": x[0:3], "w": x[3:6], "q": x[6:10]}


def size(n_cones: int, cone_form: str = "soc") -> tuple[int, int]:
    """(decision variables, constraints) of one program with ``n_cones`` active cones:
    7 dynamics equalities + 12 bound inequalities + one constraint per cone (Table 4.1
    counts each LMI or inequality as one constraint)."""
    return N_VARS, 7 + 12 + n_cones
