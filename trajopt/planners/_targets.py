"""Targets of the positions planners that use the safety layer (relax, crowd): which
targets cannot both be reached, the Q-CAC safety widths fitted to close targets, and the
message of a run that ended short of its targets."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from trajopt.core.errors import ProblemError
from trajopt.families.positions import PositionsProblem
from trajopt.models.geometry import ball_pairs
from trajopt.models.problem import MARGIN
from trajopt.models.result import Outcome, Result


def unreached(x: np.ndarray, target: np.ndarray, tol: float, steps: int) -> str:
    """The message of a per-step run that ended short of ``target`` (n, d): how many
    vehicles of ``x`` (n, d) are farther than ``tol`` metres, and the worst distance."""
    err = np.linalg.norm(x - target, axis=1)
    return (f"{int((err > tol).sum())} vehicle(s) not within {tol:g} m of their targets "
            f"after {steps} steps (worst {err.max():.4g} m)")


def _close_pairs(x: np.ndarray, thr: np.ndarray, strict: bool
                 ) -> list[tuple[int, int, float]]:
    """Pairs (i < j, distance) of ``x`` (n, d) closer than ``thr[i] + thr[j]`` (or at
    exactly that distance unless ``strict``), from the geometry's k-d tree search
    (:func:`trajopt.models.geometry.ball_pairs`)."""
    if len(x) < 2 or thr.max() <= 0:
        return []
    ij = ball_pairs(x, thr)
    out = []
    for i, j in ij.tolist():
        d, t = float(np.linalg.norm(x[i] - x[j])), thr[i] + thr[j]
        if t > 0 and (d < t or (d == t and not strict)):
            out.append((int(i), int(j), d))
    return out


def check_goals(p: PositionsProblem, target: np.ndarray, margin: float, what: str = "goal",
                 safety_layer: bool = False) -> None:
    """Goals (``what``: the agent field they come from) that can never both be reached.

    Without the safety layer, Q-CAC keeps apart every pair within the detection distance
    r_i + r_j + margin (r = r* + E), so goals that close are rejected. With it, only goals
    closer than the kept radii sum (``p.kept_radii``: r* + E where E is a margin, r* where
    it is the thesis's detection width) cannot both be occupied by a run that keeps them;
    the Q-CAC widths of the vehicles whose goals are closer than the detection distance
    are reduced instead (:func:`fitted_safety_radii`), never below the kept radii."""
    if safety_layer:
        kept = p.kept_radii
        for i, j, d in _close_pairs(target, kept, strict=True)[:1]:
            margin_kept = p.agents[i].safety_meaning == MARGIN
            fix = (f"move the {what.split('[')[0]}s at least r_i + r_j = "
                   f"{kept[i] + kept[j]:.4g} m apart"
                   + (", lower safety (E), or set [team] safety_meaning = \"detection\""
                      if margin_kept else ""))
            raise ProblemError(
                f"targets of '{p.agents[i].name}' and '{p.agents[j].name}' are {d:.4g} m "
                f"apart, closer than their kept radii sum {kept[i] + kept[j]:.4g} m "
                f"({'r* + E' if margin_kept else 'r*'}), so they cannot both be occupied "
                "by a run that keeps them", file=p.source, field=f"agents[{j}].{what}",
                fix=fix)
        return
    for i, j, d in _close_pairs(target, p.safety_radii + margin / 2, strict=False)[:1]:
        thr = p.safety_radii[i] + p.safety_radii[j] + margin
        raise ProblemError(
            f"targets of '{p.agents[i].name}' and '{p.agents[j].name}' are {d:.4g} m "
            f"apart, within the avoidance distance r_i + r_j = {thr:.4g} m, so Q-CAC "
            "would keep them from ever both arriving", file=p.source,
            field=f"agents[{j}].{what}",
            fix=f"move the {what.split('[')[0]} further apart, reduce safety (E), or use "
            "the safety layer (safety_layer = true)")


def fitted_safety_radii(p: PositionsProblem, targets: list[np.ndarray], margin: float
                         ) -> np.ndarray:
    """Detection radii r' (n,) for Q-CAC with the safety layer: r' = r* + E, except that a
    vehicle whose target is within the detection distance of another's gets at most its
    kept radius plus 0.49 of the pair's free gap (distance - kept_i - kept_j - margin), so
    that no two targets are in conflict and both can be reached. The safety layer keeps the
    kept radii (``p.kept_radii``) apart whatever r' is: fitting widens nothing the run
    promises. With E a margin (kept = r* + E = r') the cap never goes below r', so it
    changes nothing there: it matters for detection widths (kept = r*). (Trimming below
    the kept radii for margin files was measured: the relax stalls of dense random swaps
    at r* + E do not come from target conflicts and stay.)"""
    r = p.safety_radii.copy()
    kept = p.kept_radii
    for tg in targets:
        for i, j, d in _close_pairs(tg, r + margin / 2, strict=False):
            cap = max(0.0, 0.49 * (d - kept[i] - kept[j] - margin))
            for k in (i, j):
                r[k] = min(r[k], kept[k] + cap)
    return r


def front_end(p: PositionsProblem) -> tuple[Any, Any]:
    """(sub-goals, the front end's paths) when the problem has ``[sampling]``
    (:mod:`trajopt.frontends.sampling`), else (None, None); the sub-goals are None when a
    vehicle has no path."""
    if getattr(p, "sampling", None) is None:
        return None, None
    from trajopt.frontends.sampling import SubGoals, guide_paths

    front = guide_paths(p)
    if not front.ok:
        return None, front
    return SubGoals(front.paths, p.safety_radii, p.obstacles), front


def no_path(p: PositionsProblem, method: str, front: Any, t0: float) -> Result:
    """The result of a run whose front end found no path for some vehicle: infeasible,
    with the front end's message, the team at its starts."""
    X = p.starts[None].astype(float)
    return Result(problem=p, method=method, outcome=Outcome.INFEASIBLE, t=np.zeros(1), x=X,
                  targets=p.goals, radii=p.radii, safety_radii=p.safety_radii,
                  solve_wall_s=time.perf_counter() - t0, stats={"steps": 0, **front.stats()},
                  message=front.message)
