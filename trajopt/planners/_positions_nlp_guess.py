"""Initial guesses and tour legs of the positions horizon methods (``nlp``, ``scp``):
straight lines, the symmetry-breaking bump, fitting a trajectory to a horizon, the
warm-start run (relax, consensus) cut into legs, the legs of a tour as single-goal
problems, and the final collision guard (:func:`guard`)."""

from __future__ import annotations

import weakref
from dataclasses import replace

import numpy as np

from trajopt.core.errors import TrajoptError
from trajopt.families.positions import PositionsProblem
from trajopt.maths import consensus as cs
from trajopt.models.problem import frozen_array
from trajopt.models.result import Outcome
from trajopt.planners import methods, run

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
    from trajopt.formulations.positions_scp import segment_collisions

    reached = r.outcome == Outcome.CONVERGED and not segment_collisions(
        np.asarray(r.x, float), p.kept_radii, p.obstacles)[0]
    return pieces, kind, r.solve_wall_s, reached


def leg_problems(p: PositionsProblem) -> list[PositionsProblem]:
    """The legs of a tour as single-goal problems (``[p]`` for a plain problem)."""
    return [p.leg(m) for m in range(p.n_legs)]


def from_state(p: PositionsProblem, x: np.ndarray) -> PositionsProblem:
    """``p`` with every agent starting at ``x`` (n, d)."""
    agents = tuple(replace(a, start=frozen_array(xi)) for a, xi in zip(p.agents, x,
                                                                      strict=True))
    return replace(p, agents=agents)


def split_legs(x: np.ndarray, leg_done: np.ndarray | None, n_legs: int) -> list[np.ndarray]:
    """A tour's trajectory (K, n, d) cut at the sample indices ``leg_done`` where each leg
    was done (-1: not done); consecutive pieces share their boundary sample."""
    if n_legs == 1 or leg_done is None:
        return [x]
    out, k0 = [], 0
    for k in np.asarray(leg_done, int):
        if k < 0:
            break
        out.append(x[k0:k + 1])
        k0 = k
    if k0 < x.shape[0] - 1 or not out:
        out.append(x[k0:])
    return out


def guard(p: PositionsProblem, x: np.ndarray, outcome: Outcome, message: str,
          stats: dict) -> tuple[np.ndarray, Outcome, str]:
    """The final safety check of a horizon method's trajectory ``x`` (K, n, d): a
    trajectory with an interval closer than the kept radii (``p.kept_radii``: r* + E where
    E is a margin, r* where it is the thesis's detection width; on the continuous
    segments) is replayed through the safety layer (:func:`trajopt.safety.positions.safe_replay`)
    and returned only if the replay is collision-free (``converged`` when it still ends at
    the plan's end, ``stalled`` otherwise); else it is an ``error``. Never a colliding
    trajectory (or one inside the kept radii) as a plan. Records
    ``stats["collisions_planned"]`` (intervals inside the kept radii) and
    ``stats["repaired"]``."""
    from trajopt.formulations.positions_scp import segment_collisions

    kept = p.kept_radii
    bad, gap = segment_collisions(x, kept, p.obstacles)
    stats["collisions_planned"] = bad
    stats["repaired"] = False
    if not bad or outcome in (Outcome.INFEASIBLE, Outcome.ERROR):
        return x, outcome, message
    from trajopt.safety.positions import safe_replay

    why = f"the plan had {bad} colliding intervals at the kept radii (clearance {gap:.3g} m)"
    y = safe_replay(x, kept, p.step_limits, p.obstacles)
    if segment_collisions(y, kept, p.obstacles)[0]:
        return x, Outcome.ERROR, why + "; the safe replay did not remove them"
    stats["repaired"] = True
    arrived = float(np.linalg.norm(y[-1] - x[-1], axis=1).max()) <= 0.5 * p.goal_tolerance
    return y, outcome if arrived else Outcome.STALLED, why + (
        "; replayed through the safety layer" + ("" if arrived else
                                                  ", which did not finish the plan"))


def finish_legs(p: PositionsProblem, pieces: list[np.ndarray], legs: list[PositionsProblem],
                leg_done: np.ndarray, outcome: Outcome, message: str, stats: dict
                ) -> tuple[np.ndarray, Outcome, str, np.ndarray]:
    """The common end of a leg-by-leg horizon run (``nlp``, ``scp``): the legs' pieces
    (each (K_m, n, d), metres) joined into one trajectory, the final :func:`guard`, the
    legs re-marked on a repaired trajectory, and ``stats["steps"]`` /
    ``stats["legs_done"]``. Returns (trajectory, outcome, message, leg_done)."""
    x = np.concatenate(pieces)
    x, outcome, message = guard(p, x, outcome, message, stats)
    if stats["repaired"] and len(legs) > 1:
        leg_done = leg_marks(x, legs, p.goal_tolerance)
    stats["steps"] = x.shape[0] - 1
    stats["legs_done"] = int((leg_done >= 0).sum())
    return x, outcome, message, leg_done


def leg_marks(x: np.ndarray, legs: list[PositionsProblem], tol: float) -> np.ndarray:
    """For a trajectory (K, n, d) flying ``legs`` in order, the sample at which each leg
    was done (every agent within ``tol`` of its leg goal, after the previous leg), -1 if
    never."""
    out, k = np.full(len(legs), -1), 0
    for m, leg in enumerate(legs):
        err = np.linalg.norm(x[k:] - leg.goals[None], axis=-1).max(axis=1)
        hit = np.flatnonzero(err <= tol)
        if not hit.size:
            break
        k = k + int(hit[0])
        out[m] = k
    return out
