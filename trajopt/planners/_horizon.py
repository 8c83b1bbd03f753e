"""The horizon driver of the positions horizon methods (``nlp``, ``scp``): a tour flown
leg by leg (:func:`run_legs`: each leg a single-goal problem started where the last one
ended, the legs' pieces joined), and the common end of every such run (:func:`finish_legs`:
the final collision guard, :func:`guard`, which never lets a trajectory inside the kept
radii out as a plan). A method gives only its own leg solver and how its per-leg
statistics add up."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from trajopt.families.positions import PositionsProblem, consensus_targets
from trajopt.models.geometry import segment_collisions
from trajopt.models.problem import frozen_array
from trajopt.models.result import Outcome

#: ``solve_leg(m, leg) -> (trajectory (K_m, n, d) m, outcome, message, stats)``: one leg
#: of a tour (``m`` its index; ``leg`` starts where the last leg's trajectory ended).
LegSolver = Callable[[int, PositionsProblem], tuple[np.ndarray, Outcome, str, dict[str, Any]]]
#: ``merge(stats, leg_stats)``: add one leg's statistics into the run's, in place.
MergeStats = Callable[[dict[str, Any], dict[str, Any]], None]


@dataclass(frozen=True)
class LegsRun:
    """What :func:`run_legs` returns: the whole trajectory and its verdict."""

    x: np.ndarray  #: the joined, guarded trajectory (K, n, d), metres
    outcome: Outcome
    message: str
    leg_done: np.ndarray  #: sample index at which each leg was done (-1: not done)
    targets: np.ndarray  #: the last leg's consensus targets (n, d), metres


def run_legs(p: PositionsProblem, solve_leg: LegSolver, stats: dict[str, Any],
             merge: MergeStats) -> LegsRun:
    """Fly the legs of ``p`` in order with ``solve_leg``, stopping at the first leg that
    does not converge (its message then names the leg), and end with
    :func:`finish_legs`. ``stats`` gets ``legs`` and every leg's statistics through
    ``merge``; the joined trajectory shares each boundary sample once."""
    legs = leg_problems(p)
    stats["legs"] = len(legs)
    x, pieces, leg_done = p.starts, [], np.full(len(legs), -1)
    outcome, msg = Outcome.CONVERGED, ""
    for m, leg in enumerate(legs):
        leg = from_state(leg, x) if m else leg
        traj, outcome, msg, st = solve_leg(m, leg)
        merge(stats, st)
        pieces.append(traj if m == 0 else traj[1:])
        x = traj[-1]
        if outcome != Outcome.CONVERGED:
            if len(legs) > 1:
                msg = f"leg {m + 1} of {len(legs)}: {msg}"
            break
        leg_done[m] = sum(len(q) for q in pieces) - 1
    X, outcome, msg, leg_done = finish_legs(p, pieces, legs, leg_done, outcome, msg, stats)
    return LegsRun(X, outcome, msg, leg_done, consensus_targets(legs[-1]))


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
