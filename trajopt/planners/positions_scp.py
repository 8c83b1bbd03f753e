"""Method ``scp`` of the positions family: sequential convex programming on OSQP.

The program of one iteration and the per-interval half-space lemma that makes every
feasible iterate collision-free on the continuous segments are in
:mod:`trajopt.formulations.positions_scp`; docs/scp.md describes the method. The loop:

1. the initial guess: straight lines at ``GUESS_SPEED`` of the step bound, bent to each
   vehicle's right by ``bend`` of its distance (zero at both ends) and delayed by a
   deterministic low-discrepancy fraction of ``stagger`` of the straight-line time, so
   that the exactly symmetric crowds (antipodal swaps, all paths through one point) are not
   degenerate;
2. each iteration finds the pairs (and obstacle pieces) that come within reach on the
   previous iterate's knot segments (k-d tree per interval), linearises the separations as
   one half-space per interval, and solves the QP with OSQP; the step is accepted when the
   l1 merit (objective + ``mu`` times the separation deficit) decreases, and the trust region
   grows or shrinks with the ratio of actual to predicted decrease;
3. the run stops when the iterate is feasible and the merit stops improving, then the knots
   are split onto the dt grid (every agent at the same fractions, more sub-steps where a
   knot segment is longer than the stride allows) and trimmed after arrival;
4. a final independent check of the knot segments against the physical radii: a
   trajectory that still collides is never returned as converged (``error`` with the count).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..backends import get_backend
from ..errors import ProblemError
from ..families.positions import PositionsProblem
from ..formulations.positions_nlp import unreachable
from ..formulations.positions_scp import (
    Cuts,
    HorizonQP,
    obstacle_cuts,
    obstacle_pieces,
    pair_cuts,
    reach,
    retime,
)
from ..progress import Progress
from ..result import Outcome, Result
from . import register
from ._positions_nlp_guess import from_state, leg_problems
from .positions_consensus import consensus_targets
from .positions_nlp import ARRIVAL_FRACTION, arrival_trim

#: Straight-line guesses move at this fraction of the step bound.
GUESS_SPEED = 0.9
#: Planning margin added to every separation (metres): covers OSQP's tolerances.
MARGIN = 2e-4
#: Largest deficit (metres) below the wanted separation still counted as feasible.
FEASIBLE_TOL = 1e-6

DEFAULTS: dict[str, Any] = {
    "horizon": 0,         # steps (0: 1.5 x the longest straight-line time + 10 steps)
    "stride": 0,          # steps per knot segment (0: about `knots` knot segments)
    "knots": 40,          # automatic stride: knot segments of the horizon
    "w_effort": 0.1,      # effort weight
    "w_time": 1.0,        # time-to-goal weight
    "mu": 100.0,          # initial l1 penalty on separation deficits (per metre)
    "bend": 0.1,          # guess: sideways bend, fraction of the distance
    "stagger": 0.0,       # guess: delays up to this fraction of the straight-line time
    "max_iter": 60,       # SCP iterations per program
    "tol": 1e-3,          # relative merit decrease that ends the iterations
    "trust": 0.5,         # initial trust region, fraction of one knot step
    "max_wall_s": 0.0,    # wall-time limit of the iterations (0: none)
    "solver": "clarabel",  # conic backend of the QPs (nonnegative and second-order cones)
}


def _check(p: PositionsProblem, o: dict[str, Any]) -> None:
    for k, low in (("horizon", 0), ("stride", 0), ("knots", 2), ("max_iter", 1)):
        if o[k] < low:
            raise ProblemError(f"must be >= {low}", file=p.source, field=f"method.scp.{k}",
                               fix=f"{k} = {max(low, DEFAULTS[k])}")
    for k in ("w_effort", "w_time", "mu", "bend", "stagger", "tol", "trust"):
        if o[k] < 0 or (k in ("mu", "trust") and o[k] == 0):
            raise ProblemError("must be positive" if k in ("mu", "trust")
                               else "must be >= 0", file=p.source, field=f"method.scp.{k}",
                               fix=f"{k} = {DEFAULTS[k]}")
    if o["w_effort"] + o["w_time"] == 0:
        raise ProblemError("w_effort and w_time are both zero", file=p.source,
                           field="method.scp.w_time", fix="w_time = 1.0")


def right_of(direction: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each row of ``direction`` (n, d), odd in it (the
    antipodal partner gets the opposite side): 2D the right-hand normal, 3D d x z (d x x
    near the z axis)."""
    u = direction / np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    if u.shape[1] == 2:
        return np.stack([u[:, 1], -u[:, 0]], axis=1)
    r = np.cross(u, [0.0, 0.0, 1.0])
    alt = np.cross(u, [1.0, 0.0, 0.0])
    r = np.where(np.linalg.norm(r, axis=1, keepdims=True) > 0.3, r, alt)
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def guess(starts: np.ndarray, targets: np.ndarray, step: np.ndarray, steps: int,
          bend: float, stagger: float) -> np.ndarray:
    """The initial trajectory on the dt grid, shape (steps+1, n, d): agent i waits
    ``delay_i`` steps, flies the straight line at GUESS_SPEED of its step bound, bent
    sideways by ``bend`` times its distance (a half sine), and waits at its target."""
    n = starts.shape[0]
    dist = np.linalg.norm(targets - starts, axis=1)
    T = np.ceil(dist / (GUESS_SPEED * step))                        # steps of flight (n,)
    frac = (np.arange(n) * (np.sqrt(5) - 1) / 2) % 1.0              # low discrepancy
    delay = np.floor(stagger * T.max() * frac)
    delay = np.minimum(delay, np.maximum(steps - T, 0))
    k = np.arange(steps + 1)[:, None]
    s = np.clip((k - delay[None]) / np.maximum(T[None], 1), 0.0, 1.0)  # (K, n) progress
    side = right_of(targets - starts) if n else starts
    line = starts[None] + s[..., None] * (targets - starts)[None]
    return line + (bend * dist[None, :, None] * np.sin(np.pi * s)[..., None]) * side[None]


def _cuts(knots: np.ndarray, sigma: np.ndarray, rho: np.ndarray, pieces: list,
          extra: float) -> Cuts:
    parts = [pair_cuts(knots, sigma, extra, MARGIN)]
    if pieces:
        parts.append(obstacle_cuts(knots, rho, pieces, extra, MARGIN))
    return Cuts.concat(parts)


def _deficit(c: Cuts) -> float:
    return float(np.maximum(0.0, c.want - c.dist).sum())


def _penalty(qp: HorizonQP, knots: np.ndarray, c: Cuts) -> float:
    """The infeasibility the merit charges: the separation deficits (the step bounds are
    exact cones, met by every iterate)."""
    return _deficit(c)


#: Largest trust region, fraction of one knot step S s.
TRUST_MAX = 1.0
#: Options of the QP backends.
BACKEND_OPTIONS: dict[str, dict[str, Any]] = {"clarabel": {}}


def scp(qp: HorizonQP, knots: np.ndarray, sigma: np.ndarray, rho: np.ndarray, pieces: list,
        o: dict[str, Any], stats: dict[str, Any], progress: Progress) -> np.ndarray:
    """The SCP iterations from ``knots`` (M+1, n, d): the last accepted iterate."""
    d = knots.shape[2]
    knot_step = qp.stride * float(qp.step.max())
    tr, tr_max, mu = o["trust"] * knot_step, TRUST_MAX * knot_step, o["mu"]
    cuts = _cuts(knots, sigma, rho, pieces, reach(tr, d))
    J = qp.objective(knots)
    merit = J + mu * _penalty(qp, knots, cuts)
    t0 = time.perf_counter()
    it = acc = qp_iters = 0
    backend = get_backend(o["solver"], kind="conic", cones=("nonneg", "soc"))
    qp_s, history = 0.0, []
    progress.start(o["max_iter"], "scp")
    for it in range(1, o["max_iter"] + 1):  # noqa: B007 (reported after the loop)
        program, ns = qp.assemble(knots, cuts, tr, mu)
        ts = time.perf_counter()
        sol = backend.solve(program, BACKEND_OPTIONS.get(backend.name, {}))
        qp_s += time.perf_counter() - ts
        qp_iters += int(sol.iterations)
        progress.update()
        if not sol.status.ok or sol.x is None or not np.all(np.isfinite(sol.x)):
            tr *= 0.5
            if tr < 1e-6 * knot_step:
                break
            cuts = _cuts(knots, sigma, rho, pieces, reach(tr, d))
            continue
        new = qp.unpack(sol.x)
        Jn = qp.objective(new)
        model = Jn + mu * float(np.maximum(sol.x[qp.nv:], 0).sum())
        ncuts = _cuts(new, sigma, rho, pieces, reach(tr, d))
        nmerit = Jn + mu * _penalty(qp, new, ncuts)
        pred, actual = merit - model, merit - nmerit
        history.append((round(nmerit, 6), round(_deficit(ncuts), 6), round(tr, 6),
                        int(ncuts.k.size), round(time.perf_counter() - ts, 3),
                        int(sol.iterations)))
        if actual >= 0.1 * pred and actual >= -1e-12 * abs(merit):
            acc += 1
            knots, merit, J, cuts = new, nmerit, Jn, ncuts
            feasible = _penalty(qp, knots, cuts) <= FEASIBLE_TOL * max(cuts.k.size, 1)
            if actual > 0.75 * pred:
                tr = min(2 * tr, tr_max)
            small = actual <= o["tol"] * abs(merit)
            if small and feasible:
                break
            if small and not feasible:
                mu *= 10
                merit = J + mu * _penalty(qp, knots, cuts)
        else:
            tr *= 0.5
            if tr < 1e-6 * knot_step:
                break
        cuts = _cuts(knots, sigma, rho, pieces, reach(tr, d))
        if o["max_wall_s"] and time.perf_counter() - t0 > o["max_wall_s"]:
            break
    stats.update(iterations=stats.get("iterations", 0) + it,
                 accepted=stats.get("accepted", 0) + acc,
                 qp_iterations=stats.get("qp_iterations", 0) + qp_iters,
                 qp_s=stats.get("qp_s", 0.0) + qp_s, mu=mu, trust=tr,
                 deficit=_deficit(cuts), cuts=int(cuts.k.size),
                 objective=J, history=history)
    return knots


def segment_collisions(knots: np.ndarray, radii: np.ndarray, obstacles: tuple) -> tuple[
        int, float]:
    """(pair or obstacle intervals closer than the physical radii, smallest clearance) on
    the knot segments (the dt samples lie on them, at the same fractions for all agents)."""
    rho = np.asarray(radii, float)
    sigma = rho[:, None] + rho[None, :]
    pieces = obstacle_pieces(obstacles) if obstacles else []
    c = _cuts(knots, sigma, rho, pieces, 0.0)
    if c.k.size == 0:
        return 0, np.inf
    gap = c.dist - c.want
    return int((gap < 0).sum()), float(gap.min())


def _solve_leg(p: PositionsProblem, o: dict[str, Any], progress: Progress
               ) -> tuple[np.ndarray, Outcome, str, dict[str, Any]]:
    targets = consensus_targets(p)
    stats: dict[str, Any] = {}
    why = unreachable(targets, p.radii, p.obstacles)
    if why:
        return p.starts[None], Outcome.INFEASIBLE, ("no collision-free trajectory ends at "
                                                    "the targets: " + "; ".join(why)), stats
    step = p.step_limits
    dist = np.linalg.norm(targets - p.starts, axis=1)
    straight = int(np.ceil((dist / step).max())) if dist.size else 0
    if straight == 0:
        return p.starts[None], Outcome.CONVERGED, "", stats
    H = o["horizon"] or int(np.ceil(1.5 * straight)) + 10
    S = o["stride"] or max(1, int(round(H / o["knots"])))
    M = max(2, int(np.ceil(H / S)))
    traj = guess(p.starts, targets, step, M * S, o["bend"], o["stagger"])
    knots = traj[::S].copy()
    knots[-1] = targets
    rho = p.safety_radii
    sigma = rho[:, None] + rho[None, :]
    qp = HorizonQP(M=M, starts=p.starts, targets=targets, stride=S, step=step,
                   L=np.maximum(dist, step), w_effort=o["w_effort"], w_time=o["w_time"])
    stats.update(stride=S, knots=M, horizon=M * S, n_variables=qp.nv)
    pieces = obstacle_pieces(p.obstacles)
    knots = scp(qp, knots, sigma, rho, pieces, o, stats, progress)
    bad, gap = segment_collisions(knots, p.radii, p.obstacles)
    stats.update(collisions_found=bad, min_clearance_found=gap)
    fine = retime(knots, S, step)
    if bad:
        return fine, Outcome.ERROR, (f"SCP ended with {bad} colliding intervals "
                                     f"(clearance {gap:.3g} m); not a plan"), stats
    if stats["deficit"] > FEASIBLE_TOL * max(stats["cuts"], 1):
        return fine, Outcome.STALLED, (
            f"SCP ended inside the safety radii (deficit {stats['deficit']:.3g} m over "
            f"the pairs, no physical collision) after {stats['iterations']} iterations"), stats
    fine = arrival_trim(fine, targets, ARRIVAL_FRACTION * p.goal_tolerance)
    return fine, Outcome.CONVERGED, "", stats


@register("positions", "scp", defaults=DEFAULTS, priority=30,
          description="sequential convex programming over a horizon (per-interval "
          "separating half-spaces, k-d tree pairs, trust region), OSQP")
def run(p: PositionsProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Sequential convex programming over a horizon, solved by OSQP."""
    t0 = time.perf_counter()
    o = options
    _check(p, o)
    legs = leg_problems(p)
    x, pieces, leg_done = p.starts, [], np.full(len(legs), -1)
    stats: dict[str, Any] = {"solver": o["solver"], "legs": len(legs)}
    outcome, msg = Outcome.CONVERGED, ""
    for m, leg in enumerate(legs):
        leg = from_state(leg, x) if m else leg
        traj, outcome, msg, st = _solve_leg(leg, o, progress)
        for k, v in st.items():
            if k in ("iterations", "accepted", "qp_iterations", "qp_s") and k in stats:
                stats[k] += v
            else:
                stats[k] = v
        pieces.append(traj if m == 0 else traj[1:])
        x = traj[-1]
        if outcome != Outcome.CONVERGED:
            if len(legs) > 1:
                msg = f"leg {m + 1} of {len(legs)}: {msg}"
            break
        leg_done[m] = sum(len(q) for q in pieces) - 1
    X = np.concatenate(pieces)
    stats["steps"] = X.shape[0] - 1
    stats["legs_done"] = int((leg_done >= 0).sum())
    return Result(problem=p, method="scp", outcome=outcome, t=np.arange(X.shape[0]) * p.dt,
                  x=X, targets=consensus_targets(legs[-1]), radii=p.radii,
                  safety_radii=p.safety_radii, solve_wall_s=time.perf_counter() - t0,
                  stats=stats, arrays={"leg_done": leg_done}, message=msg)
