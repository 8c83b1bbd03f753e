"""Method ``nlp`` of the positions family: one nonlinear program over a horizon, by Ipopt.

The program (exact nonconvex separations, step bounds, segment guards, path-length /
effort / time objective) is :mod:`trajopt.formulations.positions_nlp`. Two modes:

- **full horizon**: one NLP over N steps with the goals as equality constraints
  (``terminal = "equality"``) or as the cost to go (``"cost"``); N is chosen from the
  straight-line distances and the step bounds unless ``horizon`` is set;
- **receding horizon** (``receding = "on"``, or ``"auto"`` when even the longest automatic
  stride leaves the program above the size budget): one NLP over ``window`` knots with the
  cost to go at its end, built once and re-solved from the state reached after each
  ``commit`` executed knots.

Knots are ``stride`` steps apart (automatic: the smallest stride that keeps the full
program within :data:`SIZE_BUDGET` knot separations, no longer than the inflation and
margin limits allow; see :func:`auto_stride`), and the answer is resampled onto the
problem's dt grid by splitting every knot segment into ``stride`` equal parts.

Above :data:`ALL_PAIRS_MAX` vehicles (option ``pairs``) the program is the full horizon with
**candidate pairs** only (:func:`_candidate_leg`): the pairs that come near on the warm
start's knot segments (``scp``'s plan, through :func:`trajopt.planners.run`), grown by an
active-set check of every pair on each solution's continuous segments, with exact
derivatives built numerically (:meth:`HorizonNLP.derivative_program`); docs/nlp.md,
"Crowds". Its size is bounded by the memory estimate (:func:`memory_estimate`), not by
a team-size cap.

The initial point comes from the ``relax`` method's trajectory (``warm_start =
"relax"``, the default below ALL_PAIRS_MAX vehicles, falling back to ``consensus`` while
that method is not installed), from ``scp``'s or ``crowd``'s, from the
``consensus`` method's, or from straight lines at 95 % of the step bound. Ipopt's
infeasible / failed statuses are the run's outcome (``infeasible`` / ``error``), never a
success. The separations guarantee the kept radii (``p.kept_radii``: r* + E where E is a
margin, r* where it is the thesis's detection width) on the segments, and the final
trajectory is checked on its continuous segments against them
(:func:`~trajopt.planners._horizon.guard`): one that enters them (the knot
radii guard the segments only up to Ipopt's tolerance, and a suboptimal receding window
is executed) is replayed through the safety layer, or reported as an ``error``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from trajopt.backends import SolveStatus
from trajopt.core.errors import ProblemError
from trajopt.core.progress import Progress
from trajopt.families.positions import PositionsProblem, consensus_targets
from trajopt.formulations.positions_nlp import (
    HorizonNLP,
    HyperplaneGuard,
    PairRows,
    Scales,
    Weights,
    guaranteed_margin,
    objective,
    pair_rows,
    resample,
    separations,
    subsample,
    unreachable,
)
from trajopt.formulations.positions_scp import pair_cuts
from trajopt.frontends.sampling import front_guess, path_guess
from trajopt.maths import consensus as cs
from trajopt.models.result import Guarantee, Outcome, Result
from trajopt.planners import Method, check_range, check_solver, nlp_backend, outcome_of, register
from trajopt.planners._horizon import leg_problems, run_legs, split_legs
from trajopt.planners._positions_nlp_guess import (
    GUESS_SPEED,
    bump,
    fit_guess,
    straight_guess,
    warm_trajectory,
)

#: Automatic horizon: N = ceil(HORIZON_SLACK * straight-line steps) + HORIZON_EXTRA.
HORIZON_SLACK = 1.25
#: Planning margin (metres) added to the wanted radius r* + E of a vehicle whose E is a
#: kept margin: the knot separations then hold r* + E on the segments with Ipopt's
#: constraint tolerance to spare (the final guard replays a plan inside the kept radii).
KEEP_MARGIN = 1e-6
#: A stride whose guaranteed segment clearance is this close (metres) below the kept radii
#: sum still counts as keeping it (sqrt(kappa^2 - l^2/4) rounds; it is exact otherwise).
GUARANTEE_TOL = 1e-9
HORIZON_EXTRA = 10
#: Size budget of one program: knot separations (pairs and spheres times knots). The
#: automatic stride keeps the full program within it; ``receding = "auto"`` switches to the
#: receding horizon when no admissible stride does.
SIZE_BUDGET = 6000
#: The automatic stride keeps the half segment bound l/2 = S (s_i + s_j)/2 (S s_i/2 for a
#: sphere) within this fraction of the wanted separation sigma, i.e. kappa <= 1.25 sigma.
MAX_INFLATION = 0.75
#: The returned trajectory ends once every agent stays within this fraction of the goal
#: tolerance of its target (the knots after it are only the final approach).
ARRIVAL_FRACTION = 0.5
#: A receding-horizon run stalls after this many windows without progress.
STALL_WINDOWS = 5
#: ``[sampling]`` problems (the front end's paths give the guess, trajopt.frontends.sampling): the
#: automatic stride grows until the full program has at most this many knot segments
#: (within the stride the separations admit), and an obstacle piece is guarded only on the
#: knot segments that pass near it (:func:`near_guards`); more guards are added, and the
#: program solved again, where a solution comes too close to an unguarded piece.
SAMPLED_KNOTS = 60
#: ... a piece is guarded on knot segment k when the guess's segment k passes within
#: rho + NEAR_GUARD + S s of it, metres
NEAR_GUARD = 0.5
#: ... at most this many extra solves with the guards the last solution needed: those
#: the near rule gives at the solution, and a piece that a segment came within rho of
#: on every knot segment of that vehicle
GUARD_ROUNDS = 4

#: Candidate pairs (option ``pairs``; ``"auto"``: teams of more than ALL_PAIRS_MAX): the
#: program holds a pair at a knot only where the pair's relative knot segment on the
#: initial guess comes within its wanted separation sigma plus CANDIDATE_REACH sigma plus
#: the longest relative knot segment 2 S s (k-d tree per segment,
#: :func:`trajopt.formulations.positions_scp.pair_cuts`), at both ends of that segment.
ALL_PAIRS_MAX = 16
CANDIDATE_REACH = 0.5
#: ... after each solve every pair is re-checked on the solution's continuous knot
#: segments: one that comes within sigma plus CHECK_REACH sigma where the program lacks
#: its rows gets them on that segment and ACTIVE_WIDTH knots either side, and the program
#: is built again and solved from the solution, at most ACTIVE_ROUNDS times.
CHECK_REACH = 0.25
ACTIVE_WIDTH = 3
ACTIVE_ROUNDS = 3
#: Ipopt's wall-time limit per candidate program (seconds) when ``max_wall_s`` is 0:
#: past it the plan is Ipopt's best iterate within the constraints (its iteration
#: callback keeps it), else the warm start's plan (``stats["plan"]`` says which)
CROWD_WALL_S = 40.0
#: Memory estimate of the candidate program (validate): about this many candidate pairs
#: per vehicle and knot, and this many bytes per row (Ipopt's KKT matrix, MUMPS's factor
#: and CasADi's functions). Measured (benchmarks/nlp_scaling.py): the 2D antipodal swap
#: of 100 held 1.8 pair rows per vehicle and knot and peaked 417 MB over 283 knots, about
#: 14.7 kB per vehicle and knot; the estimate, 3 x 6 kB per pair row plus 6 kB per
#: vehicle's step row, is 24 kB, on the automatic horizon (249 knots there): 0.6 GB.
CANDIDATES_PER_AGENT = 3
#: ``warm_start = "auto"``: the relaxation for a team that holds every pair, this method
#: (through :func:`trajopt.planners.run`) for a candidate program, and the fallback of a
#: warm start that did not reach its targets clear of the kept radii
CANDIDATE_WARM = "scp"
WARM_FALLBACK = {"scp": "crowd"}
#: A candidate program with the default weights weighs path length, effort and time as
#: ``scp`` does (its path term is per step bound s, so w_length = 1 there is about 1/s
#: here): the default weights' time term makes a crowd's paths longer and takes Ipopt
#: several times the iterations from a near-optimal warm start.
CROWD_WEIGHTS = Weights(length=1.0, effort=1.0, time=0.1)
BYTES_PER_ROW = 6000

DEFAULTS: dict[str, Any] = {
    "horizon": 0,              # N steps of the full program (0: from distances and bounds)
    "stride": 0,               # steps per knot segment (0: automatic, within SIZE_BUDGET)
    "receding": "auto",        # "auto" | "on" | "off"
    "window": 40,              # receding: knots per program
    "commit": 10,              # receding: knots executed per program
    "terminal": "equality",    # full horizon: "equality" (x_N = x*) or "cost" (V(x_N))
    "w_length": Weights.length,
    "w_effort": Weights.effort,
    "w_time": Weights.time,
    "warm_start": "auto",  # "auto" | "relax" | "scp" | "crowd" | "consensus" | "straight"
    "pairs": "auto",           # "auto" | "all" | "near" (candidate pairs, see ALL_PAIRS_MAX)
    "max_iter": 1000,          # Ipopt iterations per program
    "tol": 1e-8,               # Ipopt tolerance
    "max_wall_s": 0.0,         # Ipopt wall-time limit per program (0: none)
    "mu_strategy": "monotone",  # Ipopt barrier update tried first; the other is the fallback
    "solver": "ipopt",         # NLP backend (trajopt.backends, kind "nlp")
}
CHOICES = {"receding": ("auto", "on", "off"), "terminal": ("equality", "cost"),
           "warm_start": ("auto", "relax", "scp", "crowd", "consensus", "straight"),
           "pairs": ("auto", "all", "near"),
           "mu_strategy": ("monotone", "adaptive")}

def _check(p: PositionsProblem, o: dict[str, Any]) -> None:
    for k, allowed in CHOICES.items():
        if o[k] not in allowed:
            raise ProblemError(f"'{o[k]}' is not one of {', '.join(allowed)}",
                               file=p.source, field=f"method.nlp.{k}",
                               fix=f"{k} = \"{allowed[0]}\"")
    for k in ("horizon", "stride", "window", "commit", "max_iter"):
        low = 0 if k in ("horizon", "stride") else 1
        if o[k] < low:
            raise ProblemError(f"must be >= {low}", file=p.source, field=f"method.nlp.{k}",
                               fix=f"{k} = {low}")
    if o["commit"] > o["window"]:
        raise ProblemError("commit exceeds window", file=p.source, field="method.nlp.commit",
                           fix=f"commit <= window ({o['window']})")
    if min(o["w_length"], o["w_effort"], o["w_time"]) < 0 or o["w_time"] == 0 and (
            o["terminal"] == "cost" or o["receding"] == "on"):
        raise ProblemError("weights must be >= 0, and w_time > 0 when the goals are a cost "
                           "(nothing else makes the team move)", file=p.source,
                           field="method.nlp.w_time", fix="w_time = 0.05")


def weights_of(options: dict[str, Any], crowd: bool = False) -> Weights:
    """The objective weights in ``options`` (``crowd``: :data:`CROWD_WEIGHTS` where they
    are the defaults, for a candidate program)."""
    w = Weights(length=options["w_length"], effort=options["w_effort"],
                time=options["w_time"])
    return CROWD_WEIGHTS if crowd and w == Weights() else w


def auto_horizon(p: PositionsProblem, targets: np.ndarray) -> int:
    """N from the longest straight-line distance in steps, with slack for detours."""
    steps = np.linalg.norm(p.starts - targets, axis=1) / p.step_limits
    return int(np.ceil(HORIZON_SLACK * steps.max())) + HORIZON_EXTRA


def _separation_args(p: PositionsProblem, targets: np.ndarray) -> tuple:
    """The arguments of :func:`separations` for ``p``: starts, targets, the kept radii
    (``p.kept_radii``: the floor every separation guarantees, r* + E where E is a margin,
    r* where it is the thesis's detection width), the wanted radii r* + E (plus
    :data:`KEEP_MARGIN` where they are the kept ones, so that Ipopt's tolerance stays
    outside them), the step bounds and the obstacles."""
    kept = p.kept_radii
    wanted = p.safety_radii + np.where((kept > p.radii) & (kept >= p.safety_radii),
                                       KEEP_MARGIN, 0.0)
    return p.starts, targets, kept, wanted, p.step_limits, p.obstacles


def auto_stride(p: PositionsProblem, targets: np.ndarray, steps: int) -> int:
    """Steps per knot segment for a program over ``steps`` steps: the smallest stride S
    with ceil(steps / S) knots times the knot separations within :data:`SIZE_BUDGET`, but
    no longer than the largest S that keeps the half segment bound S l/2 within
    MAX_INFLATION sigma for every separation and the guaranteed margin positive (1 when no
    longer stride does)."""
    args = _separation_args(p, targets)
    seps, _ = separations(*args)
    if not seps:
        return 1
    knots = SIZE_BUDGET // len(seps)
    need = int(np.ceil(steps / knots)) if knots else steps
    longest = min(int(np.floor(2 * MAX_INFLATION * x.sigma / x.ell)) for x in seps)
    for S in range(min(need, longest), 1, -1):
        margin = guaranteed_margin(separations(*args, stride=S)[0])
        if margin is not None and margin >= -GUARANTEE_TOL:
            return S
    return 1


def sampled_stride(p: PositionsProblem, targets: np.ndarray, steps: int) -> int:
    """The automatic stride of a ``[sampling]`` problem: the smallest S that gives at most
    :data:`SAMPLED_KNOTS` knot segments over ``steps`` steps, lowered until the
    separations' guaranteed margin stays positive and their inflation within
    MAX_INFLATION (never below :func:`auto_stride`). The obstacle guards are exact for any
    stride (the formulation's docstring)."""
    base = auto_stride(p, targets, steps)
    args = _separation_args(p, targets)
    seps, _ = separations(*args)
    want = max(base, int(np.ceil(steps / SAMPLED_KNOTS)))
    if seps:
        want = min(want, max(base, min(int(np.floor(2 * MAX_INFLATION * x.sigma / x.ell))
                                       for x in seps)))
    for S in range(want, base, -1):
        margin = guaranteed_margin(separations(*args, stride=S)[0])
        if margin is None or margin >= -GUARANTEE_TOL:
            return S
    return base


def _piece(vertices: np.ndarray, cache: dict) -> Any:
    """The convex piece with ``vertices`` as a polytope (trajopt.maths.obstacles), cached."""
    from trajopt.maths.obstacles import from_vertices

    key = id(vertices)
    if key not in cache:
        cache[key] = (vertices, from_vertices("piece", vertices))
    return cache[key][1]


def near_guards(guards: list[HyperplaneGuard], knots: np.ndarray, reach: np.ndarray,
                cache: dict, need: dict[int, set[int]] | None = None,
                slack: float = 0.0) -> dict[int, set[int]]:
    """For each guard (index into ``guards``, all of whose ``knots`` are None) the knot
    segments of ``knots`` (N+1, n, d) that pass within ``guard.rho + reach[i] - slack`` of
    its piece (exact segment-polytope distance), added to ``need``."""
    from trajopt.maths.obstacles import segment_nearest

    need = {} if need is None else need
    for g, gd in enumerate(guards):
        dist = segment_nearest(knots[:-1, gd.i], knots[1:, gd.i],
                               _piece(gd.vertices, cache))[0]
        ks = np.flatnonzero(dist < gd.rho + reach[gd.i] - slack)
        if ks.size:
            need.setdefault(g, set()).update(int(k) for k in ks)
    return need


def supporting_planes(guards: list[HyperplaneGuard], knots: np.ndarray, cache: dict
                      ) -> list[np.ndarray]:
    """For each (restricted) guard, one row (a, b) per guarded knot segment of ``knots``:
    the plane through the piece's point nearest the segment, normal to the nearest pair
    (exact; it supports the piece, and the segment lies beyond it by their distance) --
    a start that meets the guard wherever the guess keeps its clearance."""
    from trajopt.maths.obstacles import segment_nearest

    out = []
    for gd in guards:
        ks = gd.segments(knots.shape[0] - 1)
        a, b = knots[ks, gd.i], knots[ks + 1, gd.i]
        dist, p, q = segment_nearest(a, b, _piece(gd.vertices, cache))
        nrm = p - q
        ok = dist > 1e-12
        centre = gd.vertices.mean(axis=0)
        fallback = 0.5 * (a + b) - centre
        nrm = np.where(ok[:, None], nrm, fallback)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
        off = np.where(ok, np.einsum("md,md->m", nrm, q), (nrm @ gd.vertices.T).max(axis=1))
        out.append(np.hstack([nrm, off[:, None]]))
    return out


def restricted(guards: list[HyperplaneGuard], need: dict[int, set[int]]
               ) -> list[HyperplaneGuard]:
    """The guards on the knot segments ``need`` names (a guard with none is left out)."""
    from dataclasses import replace

    return [replace(guards[g], knots=tuple(sorted(ks))) for g, ks in sorted(need.items())]


#: Largest constraint violation of a feasible point (the step bound and separations are
#: scaled to 1, so this is relative).
FEASIBLE_TOL = 1e-7


class _Solver:
    """The NLP backend (option ``solver``) for one program; on Ipopt with the other
    barrier strategy as a fallback: the monotone update is fast on most problems, the
    adaptive one rescues the rest (another backend ignores the ``ipopt.`` options and is
    tried once)."""

    def __init__(self, nlp: HorizonNLP, o: dict[str, Any]) -> None:
        self.backend = nlp_backend("nlp", o)
        base: dict[str, Any] = {"max_iter": o["max_iter"], "tol": o["tol"],
                                "ipopt.constr_viol_tol": 1e-9,
                                "ipopt.acceptable_constr_viol_tol": 1e-9}
        if o["max_wall_s"] > 0:
            base["max_wall_s"] = o["max_wall_s"]
        self.order = [o["mu_strategy"]] + [m for m in CHOICES["mu_strategy"]
                                           if m != o["mu_strategy"]]
        if self.backend.name != "ipopt":
            self.order = self.order[:1]
        self.base, self.nlp, self.solvers = base, nlp, {}
        self.program: tuple[dict[str, Any], dict[str, Any]] | None = None

    def _solver(self, mu: str) -> Any:
        """The solver with barrier update ``mu``, built on first use (a build costs about
        as much as a solve on the big programs)."""
        if mu not in self.solvers:
            if self.program is None:  # a candidate program: its derivatives built fast
                self.program = (self.nlp.derivative_program() if self.nlp.pairs is not None
                                else (self.nlp.nlp, {}))
            prog, extra = self.program
            self.solvers[mu] = self.backend.build(prog, {**self.base, **extra,
                                                         "ipopt.mu_strategy": mu})
        return self.solvers[mu]

    def __call__(self, guess: np.ndarray, x0: np.ndarray, planes: list | None = None
                 ) -> tuple[Any, int]:
        """Solve from the knots ``guess`` with initial state ``x0`` (n, d) (and the guards'
        initial ``planes``, :meth:`HorizonNLP.pack`): (the first usable solution, else the
        last attempt; iterations over all attempts)."""
        n = self.nlp
        iters = 0
        start = n.pack(guess, planes)
        for mu in self.order:
            sol = self._solver(mu).solve(x0=start, lbx=n.lbx, ubx=n.ubx,
                                         lbg=n.lbg, ubg=n.ubg, p=x0.ravel())
            iters += sol.iterations
            if sol.status.ok or sol.status == SolveStatus.INFEASIBLE:
                break
        return sol, iters

    def feasible(self, sol: Any) -> bool:
        """Whether a (not optimal) solution meets every constraint."""
        n = self.nlp
        viol = np.maximum(n.lbg - sol.g, sol.g - n.ubg)
        return bool(viol.max(initial=0.0) <= FEASIBLE_TOL)


def arrival_trim(knots: np.ndarray, targets: np.ndarray, tol: float) -> np.ndarray:
    """The knots (K, n, d) up to arrival: the first knot from which every agent stays
    within ``tol`` of its target (all of them when the team never arrives)."""
    err = np.linalg.norm(knots - targets, axis=-1).max(axis=1)  # (K,)
    away = np.nonzero(err > tol)[0]
    if away.size and away[-1] == knots.shape[0] - 1:
        return knots
    return knots[:(int(away[-1]) + 1 if away.size else 0) + 1]


def _full(p: PositionsProblem, o: dict[str, Any], nlp: HorizonNLP, guess: np.ndarray,
          stats: dict[str, Any], planes: list | None = None
          ) -> tuple[np.ndarray, Outcome, str]:
    """One program over the whole horizon: (knots (N+1, n, d), outcome, message)."""
    sol, iters = _Solver(nlp, o)(guess, p.starts, planes)
    stats.update(iterations=iters, ipopt_status=sol.raw_status, ipopt_s=sol.solve_time_s,
                 nlp_objective=sol.objective, windows=1)
    return nlp.decode(sol.x, p.starts), outcome_of(sol.status), sol.raw_status


def _receding(p: PositionsProblem, o: dict[str, Any], nlp: HorizonNLP, guess: np.ndarray,
              targets: np.ndarray, stats: dict[str, Any], progress: Progress
              ) -> tuple[np.ndarray, Outcome, str]:
    """Windows of ``nlp.N`` knots, ``commit`` executed each: (knots executed, outcome,
    message); the knots may run past ``p.max_steps`` by less than one window."""
    C, S = o["commit"], nlp.stride
    solve = _Solver(nlp, o)
    x, done, best, idle = p.starts, [p.starts], np.inf, 0
    outcome, message, iters, ipopt_s, suboptimal = Outcome.STALLED, "", 0, 0.0, 0
    max_windows = int(np.ceil(p.max_steps / (C * S)))
    progress.start(max_windows, f"{p.name} nlp (receding)")
    for w in range(max_windows):
        t = time.perf_counter()
        sol, it = solve(guess, x)
        iters += it
        ipopt_s += time.perf_counter() - t
        stats["windows"] = w + 1
        progress.update()
        if not sol.status.ok:
            # a feasible plan that Ipopt could not prove optimal is still a safe plan to
            # execute (the metrics verify it); anything else ends the run
            if sol.status == SolveStatus.INFEASIBLE or not solve.feasible(sol):
                outcome, message = outcome_of(sol.status), f"window {w + 1}: {sol.raw_status}"
                break
            suboptimal += 1
        plan = nlp.decode(sol.x, x)
        if np.linalg.norm(plan[-1] - targets, axis=1).max() <= p.goal_tolerance:
            done.extend(plan[1:])
            outcome = Outcome.CONVERGED
            break
        done.extend(plan[1:C + 1])
        x = plan[C]
        if (len(done) - 1) * S >= p.max_steps:
            message = f"not at the targets after {p.max_steps} steps"
            break
        err = float(np.linalg.norm(x - targets, axis=1).sum())
        idle = idle + 1 if err > best - p.goal_tolerance else 0
        best = min(best, err)
        if idle >= STALL_WINDOWS:
            message = f"no progress in {STALL_WINDOWS} windows (a deadlock of the horizon)"
            break
        tail = [plan[-1]]
        for _ in range(C):
            tail.append(tail[-1] + cs.saturate(targets - tail[-1],
                                               GUESS_SPEED * S * p.step_limits))
        guess = bump(np.concatenate([plan[C:], np.array(tail[1:])]), S * p.step_limits)
    stats.update(iterations=iters, ipopt_s=ipopt_s, ipopt_status=sol.raw_status,
                 windows_suboptimal=suboptimal)
    return np.array(done), outcome, message


def score(result: Result, options: dict[str, Any]) -> float:
    """Any positions result's trajectory scored in this method's objective (for compare):
    the sum over the legs of a tour, each leg scored against its own targets."""
    p = result.problem
    legs = leg_problems(p)
    pieces = split_legs(np.asarray(result.x), result.arrays.get("leg_done"), len(legs))
    total, w = 0.0, weights_of(options, crowd=candidates(p, options))
    for leg, piece in zip(legs, pieces, strict=False):
        tg = consensus_targets(leg)
        total += objective(piece, tg, Scales.of(piece[0], tg, p.step_limits), w)
    return total


def candidates(p: PositionsProblem, o: dict[str, Any]) -> bool:
    """Whether the program holds candidate pairs (:func:`_candidate_leg`) rather than every
    pair at every knot: option ``pairs = "near"``, or ``"auto"`` for a team of more than
    :data:`ALL_PAIRS_MAX` (the candidate program has a full horizon: ``receding = "on"``
    keeps every pair)."""
    return o["receding"] != "on" and (o["pairs"] == "near" or (
        o["pairs"] == "auto" and p.n > ALL_PAIRS_MAX))


def near_pairs(knots: np.ndarray, sigma: np.ndarray, reach: float, last: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(k, i, j) of the knots 1..``last`` at either end of a knot segment of ``knots``
    (M+1, n, d) on which a pair's relative position comes within ``sigma`` (n, n) plus
    ``reach`` metres (on the continuous segment, closed form)."""
    c = pair_cuts(knots, sigma, reach, 0.0)
    k = np.concatenate([c.k, c.k + 1])
    i, j = np.concatenate([c.i, c.i]), np.concatenate([c.j, c.j])
    keep = (k >= 1) & (k <= last)
    return k[keep], i[keep], j[keep]


def missed_rows(knots: np.ndarray, rows: PairRows, sigma: np.ndarray, reach: float,
                last: int, width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The active-set check: every pair re-checked on the continuous knot segments of a
    solution ``knots`` (M+1, n, d); a pair within ``sigma + reach`` on segment k whose
    rows at knot k or k+1 the program lacks, as (k, i, j) on knots k - width .. k + 1 +
    width (within 1..``last``); empty arrays when the program holds every row it needs."""
    n = knots.shape[1]
    k, i, j = near_pairs(knots, sigma, reach, last)
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    new = ~np.isin((k.astype(np.int64) * n + lo) * n + hi, rows.keys(n))
    if not new.any():
        return (np.zeros(0, np.int64),) * 3
    off = np.arange(-width - 1, width + 2)
    kk = (k[new][:, None] + off[None, :]).ravel()
    ii, jj = np.repeat(lo[new], off.size), np.repeat(hi[new], off.size)
    keep = (kk >= 1) & (kk <= last)
    return kk[keep], ii[keep], jj[keep]


def _candidate_leg(p: PositionsProblem, o: dict[str, Any], warm: np.ndarray | None,
                   warm_ok: bool, progress: Progress) -> tuple[np.ndarray, Outcome, str,
                                                               dict[str, Any]]:
    """One single-goal problem as the candidate-pair program over the whole horizon:
    (knots on the dt grid (K, n, d), outcome, message, stats). The knots are the warm
    start's (every ``stride`` steps; straight lines without one), the pair rows those of
    :func:`near_pairs` on them, grown by the active-set check (:func:`missed_rows`) after
    each solve; spheres and polygons are held at every knot as in the dense program."""
    targets = consensus_targets(p)
    radii, safety, limits = _separation_args(p, targets)[2:5]
    why = unreachable(targets, radii, p.obstacles)
    if why and o["terminal"] == "equality":
        return p.starts[None], Outcome.INFEASIBLE, ("no collision-free trajectory ends at "
                                                    "the targets: " + "; ".join(why)), {}
    S = o["stride"] or 1
    N = o["horizon"] or auto_horizon(p, targets)
    if not o["horizon"] and warm is not None and warm_ok:
        N = warm.shape[0] - 1
    M = int(np.ceil(N / S))
    guess = (straight_guess(p.starts, targets, S * limits, M) if warm is None else
             fit_guess(subsample(warm, S), M))
    if warm is None:
        guess = bump(guess, S * limits)
    equality = o["terminal"] == "equality"
    if equality:
        guess[-1] = targets
    last = M - 1 if equality else M
    seps, guards = separations(p.starts, targets, radii, safety, limits, p.obstacles,
                               stride=S, pairs=False)
    sigma = safety[:, None] + safety[None, :]
    smax = float(sigma.max()) if p.n > 1 else 0.0
    reach = CANDIDATE_REACH * smax + 2 * S * float(limits.max())
    rows = pair_rows(*near_pairs(guess, sigma, reach, last), p.starts, targets, radii,
                     safety, limits, S)
    stats: dict[str, Any] = {"mode": "candidates", "horizon": M * S, "knots": M,
                             "stride": S, "build_s": 0.0, "ipopt_s": 0.0, "iterations": 0,
                             "active_rounds": 0}
    progress.start(1, f"{p.name} nlp (candidate pairs)")
    x, outcome, msg = guess, Outcome.ERROR, ""
    for rnd in range(ACTIVE_ROUNDS + 1):
        tb = time.perf_counter()
        nlp = HorizonNLP(N=M, targets=targets, scales=Scales.of(p.starts, targets, limits),
                         weights=weights_of(o, crowd=True), seps=seps, guards=guards,
                         terminal=o["terminal"], stride=S, pairs=rows)
        solve = _Solver(nlp, {**o, "max_wall_s": o["max_wall_s"] or CROWD_WALL_S})
        solve.order = solve.order[:1]  # one barrier strategy: a build is not free here
        built = solve._solver(solve.order[0])
        built.callback.keep_feasible = FEASIBLE_TOL
        stats["build_s"] += time.perf_counter() - tb
        sol, iters = solve(x, p.starts)
        stats["ipopt_s"] += sol.solve_time_s
        stats["iterations"] += iters
        stats.update(pair_rows=len(rows), n_variables=int(nlp.lbx.size),
                     n_constraints=int(nlp.lbg.size), ipopt_status=sol.raw_status,
                     nlp_objective=sol.objective, guaranteed_margin=rows.margin(),
                     plan="nlp")
        outcome, msg = outcome_of(sol.status), sol.raw_status
        if outcome != Outcome.CONVERGED and sol.status != SolveStatus.INFEASIBLE:
            best = built.callback.best
            if best is not None:  # Ipopt's best iterate within the constraints: a plan
                stats.update(plan="best feasible iterate", nlp_objective=best[0])
                x, outcome = nlp.decode(best[1], p.starts), Outcome.CONVERGED
            elif warm is not None and warm_ok:  # the warm start's plan stays the plan
                stats["plan"] = "warm start"
                x, outcome = guess, Outcome.CONVERGED
                break
        if outcome != Outcome.CONVERGED:
            break
        if stats["plan"] == "nlp":
            x = nlp.decode(sol.x, p.starts)
        add = missed_rows(x, rows, sigma, CHECK_REACH * smax, last, ACTIVE_WIDTH)
        if not add[0].size:
            break
        if rnd == ACTIVE_ROUNDS:
            msg = (f"the active set still missed {add[0].size} pair rows after "
                   f"{ACTIVE_ROUNDS} rounds")
            break  # the final guard checks the segments
        stats["active_rounds"] = rnd + 1
        rows = pair_rows(np.concatenate([rows.k, add[0]]), np.concatenate([rows.i, add[1]]),
                         np.concatenate([rows.j, add[2]]), p.starts, targets, radii,
                         safety, limits, S)
    progress.update()
    knots = resample(x, S)
    if outcome == Outcome.CONVERGED:
        knots = arrival_trim(knots, targets, ARRIVAL_FRACTION * p.goal_tolerance)
        msg = ""
    return knots, outcome, msg, stats


def _solve_leg(p: PositionsProblem, o: dict[str, Any], warm: np.ndarray | None,
               warm_ok: bool, progress: Progress) -> tuple[np.ndarray, Outcome, str,
                                                           dict[str, Any]]:
    """One single-goal problem (a plain problem, or one leg of a tour from its start):
    (knots (K, n, d), outcome, message, stats)."""
    if candidates(p, o) and p.sampling is None:
        return _candidate_leg(p, o, warm, warm_ok, progress)
    targets = consensus_targets(p)
    radii, safety, limits = _separation_args(p, targets)[2:5]
    why = unreachable(targets, radii, p.obstacles)
    if why and (o["terminal"] == "equality" or o["receding"] == "on"):
        return p.starts[None], Outcome.INFEASIBLE, ("no collision-free trajectory ends at "
                                                    "the targets: " + "; ".join(why)), {}
    N = o["horizon"] or auto_horizon(p, targets)
    if not o["horizon"] and warm is not None and warm_ok:
        N = max(N, warm.shape[0] - 1)
    try:  # [sampling]: the front end's paths (trajopt.frontends.sampling)
        paths, along = front_guess(p, GUESS_SPEED * limits)
    except ProblemError as e:  # a vehicle without a path
        return p.starts[None], Outcome.INFEASIBLE, e.message, {}
    if paths is not None and warm is None:
        N = max(N, along + HORIZON_EXTRA) if not o["horizon"] else N
        warm = path_guess(paths, GUESS_SPEED * limits, N)
    sampled = paths is not None
    S = o["stride"] or (sampled_stride if sampled else auto_stride)(p, targets, N)
    M = int(np.ceil(N / S))  # knot segments of the full program
    seps, guards = separations(p.starts, targets, radii, safety, limits, p.obstacles,
                               stride=S)
    receding = o["receding"] == "on" or (o["receding"] == "auto" and (
        M * len(seps) > SIZE_BUDGET))
    H = min(o["window"], M) if receding and o["receding"] == "auto" else (
        o["window"] if receding else M)
    if warm is None:
        guess = straight_guess(p.starts, targets, S * limits, H)
    else:  # receding: the warm knots' first H segments; full: all of them in M segments
        wk = subsample(warm, S)
        guess = fit_guess(wk[:H + 1] if receding else wk, H)
    guess = bump(guess, S * limits)
    if not receding and o["terminal"] == "equality":
        guess[-1] = targets
    # [sampling], full horizon: guards only where the guess passes near a piece
    local = sampled and not receding and bool(guards)
    cache: dict = {}
    reach = NEAR_GUARD + S * limits
    need = near_guards(guards, guess, reach, cache) if local else {}

    def build() -> tuple[HorizonNLP, dict[str, Any]]:
        tb = time.perf_counter()
        nlp = HorizonNLP(N=H, targets=targets, scales=Scales.of(p.starts, targets, limits),
                         weights=weights_of(o), seps=seps,
                         guards=restricted(guards, need) if local else guards,
                         terminal="cost" if receding else o["terminal"], stride=S)
        rows, cols, nnz = nlp.jacobian_sparsity()
        return nlp, dict(
            mode="receding" if receding else "full", horizon=H * S, knots=H, stride=S,
            build_s=time.perf_counter() - tb, n_variables=cols, n_constraints=rows,
            jacobian_nnz=nnz, guaranteed_margin=guaranteed_margin(seps))

    nlp, stats = build()
    if receding:
        knots, outcome, msg = _receding(p, o, nlp, guess, targets, stats, progress)
    else:
        progress.start(1, f"{p.name} nlp")
        planes = supporting_planes(nlp.guards, guess, cache) if local else None
        knots, outcome, msg = _full(p, o, nlp, guess, stats, planes)
        spent = {k: stats[k] for k in ("build_s", "ipopt_s", "iterations")}
        rounds = 0
        while local and outcome == Outcome.CONVERGED and rounds < GUARD_ROUNDS:
            # the pieces the solution came within rho of, on segments left unguarded
            # (exact distances): guard them too, and around them, and solve again
            bad = near_guards(guards, knots, reach, cache, slack=float(reach.max()))
            new = {g: ks - need.get(g, set()) for g, ks in bad.items()}
            if not any(new.values()):
                break
            # the near rule at the solution, and a violated piece on every segment of
            # that vehicle (a partly guarded piece is cut elsewhere by the next solution)
            near_guards(guards, knots, reach, cache, need=need)
            for g, ks in new.items():
                if ks:
                    need[g] = set(range(H))
            rounds += 1
            nlp, st = build()  # from the guess again: the last solution cut through pieces
            knots, outcome, msg = _full(p, o, nlp, guess, st,
                                        supporting_planes(nlp.guards, guess, cache))
            for k in spent:
                spent[k] += st[k]
            stats = {**st, **{k: v for k, v in stats.items() if k not in st}}
        if local:
            stats.update(spent, guard_rounds=rounds, guards=sum(map(len, need.values())),
                         guards_all=len(guards) * H)
        progress.update()
    knots = resample(knots, S)
    if receding and outcome != Outcome.CONVERGED:  # whole knots may overshoot the budget
        knots = knots[:p.max_steps + 1]
    if outcome == Outcome.CONVERGED:
        knots = arrival_trim(knots, targets, ARRIVAL_FRACTION * p.goal_tolerance)
        msg = ""
    return knots, outcome, msg, stats


#: Per-leg statistics that add up over the legs of a tour.
_SUMMED = ("build_s", "ipopt_s", "iterations", "windows", "windows_suboptimal")


def _merge_leg_stats(stats: dict[str, Any], st: dict[str, Any]) -> None:
    """Add one leg's statistics into the run's: the counts of :data:`_SUMMED` add up, the
    guaranteed margin is the worst leg's, each leg's stride is listed, the rest is the
    last leg's."""
    margin = stats.get("guaranteed_margin")
    for k, v in st.items():
        stats[k] = stats.get(k, 0) + v if k in _SUMMED else v
    if margin is not None and st.get("guaranteed_margin") is not None:
        stats["guaranteed_margin"] = min(margin, st["guaranteed_margin"])  # worst leg
    stats.setdefault("strides", []).append(st.get("stride"))


def run(p: PositionsProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Direct NLP over a horizon, solved by Ipopt (full or receding horizon)."""
    t0 = time.perf_counter()
    o = options  # resolved: validate has checked them
    kind = o["warm_start"]
    if kind == "auto":
        kind = CANDIDATE_WARM if candidates(p, o) else "relax"
    warm, source, warm_s, warm_ok = warm_trajectory(p, kind)
    if not warm_ok and candidates(p, o) and kind in WARM_FALLBACK:  # e.g. crowd's plan
        warm2, source2, s2, ok2 = warm_trajectory(p, WARM_FALLBACK[kind])
        if ok2:
            warm, source, warm_ok = warm2, f"{source2} ({kind} did not reach)", ok2
        warm_s += s2
    stats: dict[str, Any] = {"solver": o["solver"], "warm_start": source, "warm_start_s": warm_s}

    def solve_leg(m: int, leg: PositionsProblem) -> tuple[np.ndarray, Outcome, str, dict]:
        wl = warm[m] if warm is not None and warm[m].shape[0] > 1 else None
        return _solve_leg(leg, o, wl, warm_ok, progress)

    r = run_legs(p, solve_leg, stats, _merge_leg_stats)
    result = Result(problem=p, method="nlp", outcome=r.outcome,
                    t=np.arange(r.x.shape[0]) * p.dt, x=r.x, targets=r.targets, radii=p.radii,
                    safety_radii=p.safety_radii,
                    solve_wall_s=time.perf_counter() - t0 + warm_s, stats=stats,
                    arrays={"leg_done": r.leg_done}, message=r.message)
    stats["objective"] = score(result, o)
    return result


def memory_estimate(p: PositionsProblem, options: dict[str, Any]) -> tuple[float, str]:
    """(bytes, what) the NLP's program is estimated to hold, before any work: its knots
    (``horizon`` / ``stride``, else the automatic horizon, at stride 1 for a candidate
    program) times its rows per knot (every pair, or :data:`CANDIDATES_PER_AGENT` per
    vehicle for candidate pairs; spheres and the step bounds), at :data:`BYTES_PER_ROW`.
    The only limit on the team size (``trajopt.core.limits.check_memory``)."""
    o = options
    targets = consensus_targets(p)
    near = candidates(p, o)
    if o["receding"] == "on":
        knots = o["window"]
    else:
        steps = o["horizon"] or auto_horizon(p, targets)
        knots = -(-steps // (o["stride"] or 1)) if near or o["stride"] else 0
    pairs = CANDIDATES_PER_AGENT * p.n if near else p.n * (p.n - 1) // 2
    rows = pairs + p.n * len(p.obstacles) + p.n
    kind = "candidate pairs" if near else "pairs"
    return float(knots) * rows * BYTES_PER_ROW, (f"the NLP's {knots} knots x {rows} rows "
                                                 f"({kind}, spheres, steps)")


def validate(p: PositionsProblem, options: dict[str, Any]) -> None:
    """Reject what the NLP cannot run with (``trajopt check`` and every solve): bad option
    values, and programs whose estimated memory (:func:`memory_estimate`) is over the
    limit -- the only limit on the team size."""
    _check(p, options)
    check_solver("nlp", options, kind="nlp")
    for key, hi in (("horizon", 20000), ("stride", 1000), ("window", 1000),
                    ("max_iter", 100000)):
        check_range("nlp", options, key, hi=hi, example=DEFAULTS[key],
                    why="a bound on the size of a program")
    check_range("nlp", options, "tol", lo=0.0, hi=1.0, lo_open=True, example=1e-8)
    check_range("nlp", options, "max_wall_s", lo=0.0, example=0.0)
    need, what = memory_estimate(p, options)
    if need:
        from trajopt.core.limits import check_memory

        check_memory(need, what, file=p.source, field="method.nlp",
                     fix="lower horizon or window, or raise stride, or use --method scp "
                     "(the convex horizon method) for a crowd this large")


#: The method (found by :data:`trajopt.planners.METHODS`).
METHOD = register(Method(
    "positions", "nlp", run, defaults=DEFAULTS, priority=20,
    description="one NLP over a horizon (exact separations, knots every few steps "
    "on long horizons), Ipopt",
    validate=validate, guarantee=Guarantee.KEPT_RADII, score=score))
