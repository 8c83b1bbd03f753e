"""Consensus protocols without avoidance (thesis sections 3.2 and 3.4), in NumPy.

States are arrays ``x`` of shape (n, d): one row per agent. ``L`` is the graph
Laplacian (see :mod:`trajopt.maths.graph`); ``L @ x`` is the thesis's ``Gamma x`` with
``Gamma = L kron I_d``. Velocities are in metres per second; a discrete step is
``x(k+1) = x(k) + saturate(dt * u, step_limits)`` (the thesis bounds every step at
``r*/2``, section 3.4.4).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from trajopt.maths import graph as _graph


def rendezvous(L: np.ndarray, x: np.ndarray, bias: float = 1.0) -> np.ndarray:
    """``u = -b L x`` (3.2.2); ``b`` is the input bias of (3.2.1), 1/s."""
    return -bias * (L @ x)


def formation(L: np.ndarray, x: np.ndarray, x_off: np.ndarray, bias: float = 1.0
              ) -> np.ndarray:
    """``u = -b L (x - x_off)`` (3.2.3)."""
    return -bias * (L @ (x - x_off))


def leader_follower(L: np.ndarray, x: np.ndarray, x_off: np.ndarray, eps: float,
                    bias: float = 1.0) -> np.ndarray:
    """``u = -b L (x - x_off) + eps (x_off - x)`` (3.4.1); converges to ``x_off``."""
    return -bias * (L @ (x - x_off)) + eps * (x_off - x)


def leaderless(L: np.ndarray, x: np.ndarray, x_off: np.ndarray, x_d: np.ndarray,
               eps: float, bias: float = 1.0) -> np.ndarray:
    """``u = -b L (x - x_off) + eps (x_d - x)`` (3.4.2); converges to the solution of
    ``(b L + eps I) x = b L x_off + eps x_d``, which is ``x_d`` exactly when
    ``x_d - x_off`` is the same for every agent (SPEC item 8)."""
    return -bias * (L @ (x - x_off)) + eps * (x_d - x)


def log_gain(k: int, dt: float, lambda2: float) -> float:
    """The step-dependent factor ``log10(k + 1) dt / (2 lambda2)`` of (3.4.12)/(3.4.13)."""
    return float(np.log10(k + 1) * dt / (2.0 * lambda2)) if lambda2 > 0 else 0.0


def leader_follower_log(L: np.ndarray, x: np.ndarray, x_off: np.ndarray, k: int, dt: float,
                        eta: float, beta: float, eps: float, lambda2: float) -> np.ndarray:
    """(3.4.12): ``-g(k) [eta L (x - x_off) + beta eps (x - x_off)]``, ``g = log_gain``."""
    g = log_gain(k, dt, lambda2)
    return -g * (eta * (L @ (x - x_off)) + beta * eps * (x - x_off))


def leaderless_log(L: np.ndarray, x: np.ndarray, x_off: np.ndarray, x_d: np.ndarray, k: int,
                   dt: float, eta: float, beta: float, eps: float, lambda2: float
                   ) -> np.ndarray:
    """(3.4.13): ``-g(k) [eta L (x - x_off) + beta eps (x - x_d)]``, ``g = log_gain``."""
    g = log_gain(k, dt, lambda2)
    return -g * (eta * (L @ (x - x_off)) + beta * eps * (x - x_d))


def saturate(step: np.ndarray, limits: np.ndarray | float) -> np.ndarray:
    """Scale each row of ``step`` (n, d) down to norm ``<= limits`` (n,) (direction kept)."""
    nrm = np.linalg.norm(step, axis=1)
    lim = np.broadcast_to(np.asarray(limits, float), nrm.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(nrm > lim, lim / nrm, 1.0)
    return step * scale[:, None]


def saturate_team(step: np.ndarray, limits: np.ndarray | float) -> np.ndarray:
    """Scale the whole team's ``step`` (n, d) by one factor so that every row has norm
    ``<= limits`` (n,).

    A common factor keeps the step a multiple of ``-L x``; since ``w^T L = 0`` for the
    consensus weights ``w``, the rendezvous value ``w @ x`` (and the formation centre) is
    then invariant, so saturation cannot move the point the team meets at.
    """
    nrm = np.linalg.norm(step, axis=1)
    lim = np.broadcast_to(np.asarray(limits, float), nrm.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(nrm > lim, lim / nrm, 1.0)
    return step * float(ratio.min(initial=1.0))


def equilibrium(protocol: str, A: np.ndarray, x0: np.ndarray, x_off: np.ndarray | None = None,
                x_d: np.ndarray | None = None, eps: float = 0.0, bias: float = 1.0
                ) -> np.ndarray:
    """Where a protocol settles from ``x0`` (n, d), in closed form.

    - rendezvous: every agent at ``w @ x0``, ``w`` the left null vector of L
      (the average for balanced graphs);
    - formation: ``c + x_off`` with ``c = w @ (x0 - x_off)``;
    - leader_follower: ``x_off``;
    - leaderless: the solution of ``(b L + eps I) x = b L x_off + eps x_d``.
    """
    n = x0.shape[0]
    if protocol == "rendezvous":
        w = _graph.consensus_weights(A)
        return np.tile(w @ x0, (n, 1))
    if protocol == "formation":
        w = _graph.consensus_weights(A)
        return (w @ (x0 - x_off))[None, :] + x_off
    if protocol == "leader_follower":
        return np.array(x_off, float)
    if protocol == "leaderless":
        if eps > 0 and x_off is not None and x_d is not None and np.array_equal(x_off, x_d):
            # (b L + eps I) x_d is the right side: x_d exactly, without a dense solve (an
            # n x n LAPACK solve whose BLAS threads cost up to 0.2 s on a loaded machine)
            return np.array(x_d, float)
        L = _graph.laplacian(A)
        return np.linalg.solve(bias * L + eps * np.eye(n), bias * (L @ x_off) + eps * x_d)
    raise ValueError(f"unknown protocol '{protocol}'")


Velocity = Callable[[np.ndarray, int], np.ndarray]


def simulate(velocity: Velocity, x0: np.ndarray, *, dt: float, step_limits: np.ndarray | float,
             max_steps: int, target: np.ndarray | None = None, tol: float = 1e-6,
             on_step: Callable[[int, np.ndarray], None] | None = None,
             team_saturation: bool = False,
             until: Callable[[np.ndarray], bool] | None = None) -> tuple[np.ndarray, bool]:
    """Iterate ``x(k+1) = x(k) + saturate(dt * velocity(x, k), step_limits)``.

    With ``team_saturation`` the whole step is scaled by one factor
    (:func:`saturate_team`), which keeps the consensus value of (3.2.2)/(3.2.3) invariant.

    Stops when every agent is within ``tol`` of ``target`` (if given), when ``until(x)``
    holds (if given: a team that must agree, whose consensus value is not known in advance,
    e.g. under a lossy network), or else when no agent moves more than ``tol`` in a step;
    or after ``max_steps``.

    Returns
    -------
    (xs, converged): xs of shape (K, n, d), the samples including x0; converged tells
    whether a stopping test (rather than the step budget) ended the run.
    """
    xs = [np.array(x0, float)]
    x = xs[0]
    for k in range(max_steps):
        sat = saturate_team if team_saturation else saturate
        step = sat(dt * velocity(x, k), step_limits)
        x = x + step
        xs.append(x)
        if on_step is not None:
            on_step(k, x)
        if target is not None:
            if np.linalg.norm(x - target, axis=1).max() <= tol:
                return np.array(xs), True
        elif until is not None:
            if until(x):
                return np.array(xs), True
        elif k > 0 and np.linalg.norm(step, axis=1).max() <= tol:
            return np.array(xs), True
    return np.array(xs), False
