"""Initial guesses of the positions horizon methods (``nlp``, ``scp``): straight lines,
the symmetry-breaking bump, fitting a trajectory to a horizon, and the warm-start run
(relax, consensus) cut into legs (the legs themselves and the final guard:
:mod:`trajopt.planners._horizon`)."""

from __future__ import annotations

import weakref

import numpy as np

from trajopt.core.errors import TrajoptError
from trajopt.families.positions import PositionsProblem
from trajopt.maths import consensus as cs
from trajopt.models.geometry import segment_collisions
from trajopt.models.result import Outcome
from trajopt.planners import methods, run
from trajopt.planners._horizon import split_legs

#: Straight-line guesses move at this fraction of the step bound.
GUESS_SPEED = 0.95
#: Symmetry-breaking sideways bump of straight-line guesses, fraction of the step bound.
GUESS_BUMP = 0.05
#: Warm-start results already computed for a problem (``compare`` solves relax anyway).
_WARM: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def straight_guess(x0: np.ndarray, targets: np.ndarray, limits: np.ndarray, N: int
                   ) -> np.ndarray:
    """Straight lines at GUESS_SPEED of the step bound, waiting at the target; shape
    (N+1, n, d)."""
    out = [x0]
    for _ in range(N):
        out.append(out[-1] + cs.saturate(targets - out[-1], GUESS_SPEED * limits))
    return np.array(out)


def bump(guess: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """``guess`` (N+1, n, d) plus a small deterministic sideways bump, zero at both ends:
    exactly head-on guesses lie where the separations' gradients have no sideways part,
    from which Ipopt cannot choose a side."""
    N1, n, d = guess.shape
    side = np.random.default_rng(0).standard_normal((n, d))
    k = np.arange(N1)[:, None, None]
    amp = np.sin(np.pi * k / max(N1 - 1, 1)) * GUESS_BUMP * limits[None, :, None]
    return guess + amp * side[None] / np.linalg.norm(side, axis=1)[None, :, None]


def fit_guess(traj: np.ndarray, N: int) -> np.ndarray:
    """A trajectory (K, n, d) as N+1 knots: padded with its last sample, or resampled in
    time when it is longer."""
    K = traj.shape[0]
    if K - 1 <= N:
        return np.concatenate([traj, np.repeat(traj[-1:], N + 1 - K, axis=0)])
    s = np.linspace(0, K - 1, N + 1)
    k = np.minimum(np.floor(s).astype(int), K - 2)
    w = (s - k)[:, None, None]
    return (1 - w) * traj[k] + w * traj[k + 1]


def warm_trajectory(p: PositionsProblem, kind: str) -> tuple[list[np.ndarray] | None, str,
                                                              float, bool]:
    """The initial trajectory: (per-leg pieces (K_m, n, d) or None for straight lines, what
    it came from, its wall time in seconds, whether that run reached its targets)."""
    names = [m.name for m in methods("positions")]
    if kind == "relax" and "relax" not in names:
        kind = "consensus"
    if kind == "straight":
        return None, "straight", 0.0, False
    cache = _WARM.setdefault(p, {})
    r = cache.get(kind)
    if r is None:
        try:
            r = run(p, kind)
        except TrajoptError as e:  # e.g. relax refuses goals inside its detection distance
            return None, f"straight ({kind} failed: {e})", 0.0, False
        if not r.stats.get("time_limited"):  # a run cut by a time limit is not reused
            cache[kind] = r
    if r.x is None or r.x.shape[0] < 2:
        return None, f"straight ({kind} gave no trajectory)", r.solve_wall_s, False
    pieces = split_legs(np.asarray(r.x), r.arrays.get("leg_done"), p.n_legs)
    if len(pieces) != p.n_legs:
        pieces += [pieces[-1][-1:]] * (p.n_legs - len(pieces))
    reached = r.outcome == Outcome.CONVERGED and not segment_collisions(
        np.asarray(r.x, float), p.kept_radii, p.obstacles)[0]
    return pieces, kind, r.solve_wall_s, reached
