"""Method ``scp`` of the positions family: sequential convex programming (Clarabel QPs).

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
   one half-space per interval, and solves the QP with the conic backend ``solver``
   (Clarabel; docs/scp.md says why not OSQP); the step is accepted when the
   l1 merit (objective + ``mu`` times the separation deficit) decreases, and the trust region
   grows or shrinks with the ratio of actual to predicted decrease;
3. the sweeps aim at the physical radii until an iterate clears them, then at the safety
   radii r* + E (never below the kept radii ``p.kept_radii``: r* + E where E is a margin,
   r* where it is the thesis's detection width), grouping the pairs short of separation
   into blocks once the deficit stalls; the run stops when the iterate is feasible and
   the merit stops improving, when it is clear of the kept radii and its deficit to
   r* + E stalls, or when ``max_wall_s`` has passed. The plan is the last iterate clear
   of r* + E, else the best one clear of the kept radii (flagged in ``stats["plan"]``),
   else the warm start's own trajectory, or the run is ``stalled``; the knots are split
   onto the dt grid (every agent at the same fractions, more sub-steps where a knot
   segment is longer than the stride allows) and trimmed after arrival;
4. a final check of the continuous segments against the kept radii: a trajectory that
   still enters them is replayed through the safety layer or reported as an ``error``
   (:func:`~trajopt.planners._horizon.guard`), never returned as a plan.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from trajopt.backends import get_backend
from trajopt.core.errors import ProblemError
from trajopt.core.progress import Progress
from trajopt.families.positions import PositionsProblem, consensus_targets
from trajopt.formulations.positions_nlp import unreachable
from trajopt.formulations.positions_scp import (
    Cuts,
    HorizonQP,
    obstacle_cuts,
    obstacle_pieces,
    pair_cuts,
    reach,
    retime,
    segment_collisions,
)
from trajopt.frontends.sampling import front_guess, path_guess
from trajopt.models.geometry import close_pairs
from trajopt.models.problem import DETECTION
from trajopt.models.result import Guarantee, Outcome, Result
from trajopt.planners import Method, check_range, check_solver, get, register
from trajopt.planners import run as planners_run
from trajopt.planners._horizon import run_legs
from trajopt.planners.positions_nlp import ARRIVAL_FRACTION, arrival_trim

#: Straight-line guesses move at this fraction of the step bound.
GUESS_SPEED = 0.9
#: Planning margin added to every separation (metres): covers the QP solver's tolerances.
MARGIN = 2e-4
#: Largest deficit (metres) below the wanted separation still counted as feasible.
FEASIBLE_TOL = 1e-6
#: Smallest clearance (metres) beyond the *physical* radii of an iterate that the sweeps
#: keep as a plan while none is clear of the safety radii r* + E (the metrics count a
#: collision below 0; this keeps float noise of the dt-grid split away from it).
CLEAR_TOL = 1e-6
#: :func:`clearance` looks at the pairs and obstacles this close (metres) beyond the radii.
CLEARANCE_REACH = 1e-3
#: Initial guesses (option ``warm``).
WARM_KINDS = ("crowd", "bend")
#: The crowd warm start flies step bounds this much (relative) below the true ones, so
#: that its knot segments lie strictly inside the QP's step cones.
WARM_STEP_MARGIN = 1e-6
#: The crowd warm start flies radii r* + WARM_INFLATE E: its trajectory is then within
#: (1 - WARM_INFLATE) E of the SCP's separations (the first sweep pushes those pairs
#: apart). 0: the crowd's own plan at the physical radii (3D crowd of 100: makespan 4.9 s
#: and path ratio 1.22, against 7.4 s and 1.27 flown at r* + E).
WARM_INFLATE = 0.0
#: Longest knot segment of the automatic stride, in vehicle diameters 2 r*: one
#: half-space per interval must hold over the whole segment, so longer segments make the
#: crossing of a crowd much more constrained than the continuous problem.
STRIDE_DIAMETERS = 1.0

DEFAULTS: dict[str, Any] = {
    "horizon": 0,         # steps (0: 1.5 x the longest straight-line time + 10 steps)
    "stride": 0,          # steps per knot segment (0: about `knots` knot segments)
    "knots": 24,          # automatic stride: knot segments of the horizon
    "w_effort": 1.0,      # effort weight
    "w_time": 0.1,        # time-to-goal weight
    "w_length": 1.0,      # path-length weight (sum of knot segment lengths / step bound)
    "mu": 1e4,            # initial l1 penalty on separation deficits (per metre)
    "warm": "crowd",      # initial guess: "crowd" (that method at the safety radii) or "bend"
    "warm_lateral": 0.0,  # the crowd warm start's lateral weight (2D and 3D)
    "bend": 0.1,          # guess: sideways bend, fraction of the distance
    "stagger": 0.3,       # guess: delays up to this fraction of the straight-line time
    "max_iter": 60,       # SCP sweeps per program
    "block": 34,          # agents per QP (a sweep solves one QP per block)
    "tol": 1e-3,          # relative merit decrease that ends the iterations
    "tol_clear": 0.1,     # ... or deficit decrease (to r* + E), once clear of r*
    "clear_first": True,  # aim at the physical radii until an iterate clears them
    "conflict_blocks": True,  # blocks that keep the pairs short of separation together
    "trust": 0.5,         # initial trust region, in knot steps S s (at most trust_max)
    "trust_max": 0.5,     # largest trust region, in knot steps S s
    "max_wall_s": 40.0,   # wall-time budget of a leg, s, warm start included (0: none)
    "solver": "clarabel",  # conic backend of the QPs (nonnegative and second-order cones)
}


def _check(p: PositionsProblem, o: dict[str, Any]) -> None:
    for k, low in (("horizon", 0), ("stride", 0), ("knots", 2), ("max_iter", 1),
                   ("block", 1)):
        if o[k] < low:
            raise ProblemError(f"must be >= {low}", file=p.source, field=f"method.scp.{k}",
                               fix=f"{k} = {max(low, DEFAULTS[k])}")
    for k in ("w_effort", "w_time", "w_length", "mu", "bend", "stagger", "tol", "trust",
              "trust_max", "warm_lateral", "tol_clear"):
        pos = k in ("mu", "trust", "trust_max")
        if o[k] < 0 or (pos and o[k] == 0):
            raise ProblemError("must be positive" if pos
                               else "must be >= 0", file=p.source, field=f"method.scp.{k}",
                               fix=f"{k} = {DEFAULTS[k]}")
    if o["warm"] not in WARM_KINDS:
        raise ProblemError(f"'{o['warm']}' is not an initial guess", file=p.source,
                           field="method.scp.warm", fix=" or ".join(WARM_KINDS))
    if o["w_effort"] + o["w_time"] == 0:   # w_length alone leaves the timing free
        raise ProblemError("w_effort and w_time are both zero", file=p.source,
                           field="method.scp.w_time", fix="w_time = 1.0")


def validate(p: PositionsProblem, options: dict[str, Any]) -> None:
    """Reject what scp cannot run with, before any work (``trajopt check`` and every
    solve): out-of-range options, a solver without nonnegative and second-order cones."""
    _check(p, options)
    for key, hi in (("horizon", 100000), ("stride", 10000), ("knots", 1000),
                    ("max_iter", 10000), ("block", 2000), ("tol", 1.0), ("tol_clear", 1.0),
                    ("trust", 1000.0),
                    ("bend", 10.0), ("stagger", 10.0)):
        check_range("scp", options, key, hi=hi, example=DEFAULTS[key],
                    why="a bound on the work of a run")
    check_range("scp", options, "warm_lateral", hi=1e6, example=0.0)
    check_range("scp", options, "max_wall_s", lo=0.0, example=0.0)
    check_solver("scp", options, cones=["nonneg", "soc"])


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
          extra: float, block: np.ndarray | None = None) -> Cuts:
    """The cuts of ``knots`` (M+1, n, d) within ``extra`` of their wanted distance: all of
    them, or (``block``) those of the block's agents, localised to the block."""
    n = knots.shape[1]
    if block is None or block.size == n:
        parts = [pair_cuts(knots, sigma, extra, MARGIN)]
        if pieces:
            parts.append(obstacle_cuts(knots, rho, pieces, extra, MARGIN))
        return Cuts.concat(parts)
    pc = pair_cuts(knots, sigma, extra, MARGIN, subset=block).localise(block, n, knots)
    if pieces:
        pc = Cuts.concat([pc, obstacle_cuts(knots[:, block], rho[block], pieces, extra,
                                            MARGIN)])
    return pc


def _deficit(c: Cuts) -> float:
    return float(np.maximum(0.0, c.want - c.dist).sum())


def clearance(knots: np.ndarray, radii: np.ndarray, pieces: list) -> float:
    """The smallest clearance (metres) of the knot segments of ``knots`` (M+1, n, d) beyond
    the radii ``radii`` (n,): pairs (closest approach of the relative segment, in closed
    form) and obstacle pieces. The dt grid
    splits every knot segment of every agent at the same fractions, so the plan's segments
    have the same relative segments and the same clearance."""
    c = _cuts(knots, radii[:, None] + radii[None, :], radii, pieces, CLEARANCE_REACH)
    return float((c.dist - c.want).min()) if c.k.size else float("inf")


def _penalty(qp: HorizonQP, knots: np.ndarray, c: Cuts) -> float:
    """The infeasibility the merit charges: the separation deficits (the step bounds are
    exact cones, met by every iterate)."""
    return _deficit(c)


#: Options of the QP backends. Clarabel's QDLDL factorisation, not its default ``"auto"``:
#: Clarabel 0.11 picks its multithreaded supernodal solver (faer) for the block QPs of a
#: crowd, which took 3.4 to 4.5 s (4 to 5 s of CPU) per QP of the 3D crowd of 100 on the
#: 2-core machine against QDLDL's 0.7 to 1.0 s, the same 21 to 25 iterations and answers.
BACKEND_OPTIONS: dict[str, dict[str, Any]] = {"clarabel": {"direct_solve_method": "qdldl"}}


def blocks_of(n: int, size: int, sweep: int) -> list[np.ndarray]:
    """Agents in blocks of ``size`` consecutive indices, the cut points shifted by half a
    block on even sweeps (so neighbours across a cut share a block next time)."""
    if n <= size:
        return [np.arange(n)]
    edges = np.arange(0, n, size) + (size // 2 if sweep % 2 == 0 else 0)
    edges = np.unique(np.concatenate([[0], edges[edges < n], [n]]))
    return [np.arange(lo, hi) for lo, hi in zip(edges[:-1], edges[1:], strict=True)]


def conflict_blocks(n: int, size: int, pairs: np.ndarray, rest: bool = True
                    ) -> list[np.ndarray]:
    """Blocks of at most ``size`` agents in which the two agents of each pair of ``pairs``
    (m, 2) (the pairs still short of their separation) share a block where the size
    allows: the conflict graph's connected components (largest first, split in index
    order when larger than ``size``) packed first-fit into blocks, then (``rest``) the
    remaining agents in index order, filling those blocks first. A pair in two fixed
    blocks gets only one-sided cuts, each
    agent's QP holding the other still; agents far apart in index (the antipodal shells)
    never shared a block of consecutive indices."""
    parent = np.arange(n)

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in pairs:
        ra, rb = root(int(a)), root(int(b))
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([root(a) for a in range(n)])
    involved = np.zeros(n, bool)
    involved[pairs.ravel()] = True
    comps = [np.flatnonzero(roots == r) for r in np.unique(roots[involved])]
    comps.sort(key=lambda c: (-c.size, int(c[0])))
    blocks: list[list[int]] = []
    for c in comps:
        for lo in range(0, c.size, size):
            part = c[lo:lo + size].tolist()
            home = next((b for b in blocks if len(b) + len(part) <= size), None)
            if home is None:
                blocks.append(part)
            else:
                home.extend(part)
    others = np.flatnonzero(~involved).tolist() if rest else []
    for b in blocks:
        take = size - len(b)
        b.extend(others[:take])
        others = others[take:]
    blocks.extend(others[lo:lo + size] for lo in range(0, len(others), size))
    return [np.array(sorted(b)) for b in blocks if b]


def scp(qp: HorizonQP, knots: np.ndarray, sigma: np.ndarray, rho: np.ndarray, pieces: list,
        o: dict[str, Any], stats: dict[str, Any], progress: Progress,
        radii: np.ndarray | None = None, sigma_first: np.ndarray | None = None
        ) -> np.ndarray:
    """The SCP iterations from ``knots`` (M+1, n, d): the last iterate clear of the
    separations ``sigma``, else (``radii`` given) the best (least objective) one clear of
    the physical radii ``radii`` (n,) by CLEAR_TOL, else the last accepted iterate.
    ``stats["clear"]`` says which: ``"safety"``, ``"physical"`` or ``""``. With
    ``sigma_first`` (and ``radii``, the obstacles' clearance meanwhile) the sweeps first
    aim at those separations, until an iterate meets them, then at ``sigma``.

    One sweep solves one QP per block of agents (all of them when the team fits in one
    block), the others held at their current knots; a block's step is accepted when its
    merit (its objective plus ``mu`` times the deficits of its cuts) decreases."""
    n, d = knots.shape[1], knots.shape[2]
    knot_step = qp.stride * float(qp.step.max())
    tr_max = o["trust_max"] * knot_step
    mu = o["mu"]
    backend = get_backend(o["solver"], kind="conic", cones=("nonneg", "soc"))
    sub: dict[tuple[int, ...], HorizonQP] = {}
    trust: dict[tuple[int, ...], float] = {}
    t0 = time.perf_counter()
    sweeps = solves = acc = qp_iters = 0
    qp_s, history = 0.0, []

    first = sigma_first is not None and radii is not None
    sig, rh = (sigma_first, radii) if first else (sigma, rho)

    def merit_of(kn: np.ndarray) -> tuple[float, float]:
        c = _cuts(kn, sig, rh, pieces, 0.0)
        return qp.objective(kn), _deficit(c)

    J, dfc = merit_of(knots)
    if first and dfc <= FEASIBLE_TOL:
        first, sig, rh = False, sigma, rho
        J, dfc = merit_of(knots)
    best = knots if dfc <= FEASIBLE_TOL and not first else None   # last feasible iterate
    # the best iterate clear of the physical radii (the plan while none is feasible)
    phys, phys_J = None, J    # and better than the first iterate (the warm start)
    was_clear = False         # the previous sweep's iterate was clear of the physical radii
    stop = "max_iter"
    # once the deficit shrank by less than half over a sweep, every later sweep groups the
    # pairs short of their separation into blocks (the consecutive blocks first: in 2D
    # crowds they clear r* + E in 3 sweeps, where the grouped ones stalled; alternating
    # the two took the 3D crowd of 100 twice the sweeps)
    stalling = False

    def over_budget() -> bool:
        """Past ``max_wall_s`` (then the last feasible iterate, or the warm start's plan, is
        returned: a budget that keeps going without one ran 3D crowds of 300 past any
        limit)."""
        return bool(o["max_wall_s"]) and time.perf_counter() - t0 > o["max_wall_s"]

    progress.start(o["max_iter"], "scp")
    for sweeps in range(1, o["max_iter"] + 1):  # noqa: B007 (reported after the loop)
        before, accepted_before, dfc_before = J + mu * dfc, acc, dfc
        order = blocks_of(n, o["block"], sweeps)
        grouped = False
        if n > o["block"] and stalling and o["conflict_blocks"]:
            c = _cuts(knots, sig, rh, pieces, 0.0)
            short = (c.j >= 0) & (c.dist < c.want)
            if short.any():
                order = conflict_blocks(n, o["block"], np.unique(
                    np.stack([c.i[short], c.j[short]], axis=1), axis=0))
                grouped = True
        for block in order:
            if over_budget():
                break
            key = tuple(int(a) for a in block)
            if key not in sub:
                sub[key] = qp if block.size == n else HorizonQP(
                    M=qp.M, starts=qp.starts[block], targets=qp.targets[block],
                    stride=qp.stride, step=qp.step[block], L=qp.L[block],
                    w_effort=qp.w_effort, w_time=qp.w_time, w_length=qp.w_length,
                    strides=qp.seg)
                trust[key] = min(o["trust"] * knot_step, tr_max)
            bq, tr = sub[key], trust[key]
            extra = reach(tr, d)
            cuts = _cuts(knots, sig, rh, pieces, extra, block)
            local = knots[:, block]
            m0 = bq.objective(local) + mu * _deficit(cuts)
            program, ns = bq.assemble(local, cuts, tr, mu)
            ts = time.perf_counter()
            sol = backend.solve(program, BACKEND_OPTIONS.get(backend.name, {}))
            qp_s += time.perf_counter() - ts
            qp_iters += int(sol.iterations)
            solves += 1
            if not sol.status.ok or sol.x is None or not np.all(np.isfinite(sol.x)):
                trust[key] = max(0.5 * tr, 1e-6 * knot_step)
                continue
            new = knots.copy()
            new[:, block] = bq.unpack(sol.x)
            model = bq.objective(new[:, block]) + mu * float(
                np.maximum(sol.x[bq.nv:bq.nv + ns], 0).sum())
            m1 = bq.objective(new[:, block]) + mu * _deficit(
                _cuts(new, sig, rh, pieces, extra, block))
            pred, actual = m0 - model, m0 - m1
            if actual >= 0.1 * pred and actual >= -1e-12 * abs(m0):
                acc += 1
                knots = new
                if actual > 0.75 * pred:
                    trust[key] = min(2 * tr, tr_max)
            else:
                trust[key] = max(0.5 * tr, 1e-6 * knot_step)
        progress.update()
        J, dfc = merit_of(knots)
        after = J + mu * dfc
        gap = clearance(knots, radii, pieces) if radii is not None else -np.inf
        history.append((round(after, 6), round(dfc, 6), round(time.perf_counter() - t0, 3),
                        round(min(gap, 1.0), 6)))
        if first and dfc <= FEASIBLE_TOL:   # the first separations met: now the others
            first, sig, rh = False, sigma, rho
            J, dfc = merit_of(knots)
            if gap >= CLEAR_TOL and J < phys_J:
                phys, phys_J = knots, J
            was_clear = gap >= CLEAR_TOL
            if over_budget():
                stop = "max_wall_s"
                break
            continue
        feasible = dfc <= FEASIBLE_TOL and not first
        if feasible:
            best = knots
        elif gap >= CLEAR_TOL and J < phys_J:
            phys, phys_J = knots, J
        if not feasible and gap >= CLEAR_TOL and was_clear and o["tol_clear"] and (
                dfc > (1 - o["tol_clear"]) * dfc_before) and (
                    grouped or not o["conflict_blocks"] or n <= o["block"]):
            # clear of the physical radii, and the deficit to the safety radii no longer
            # shrinks by tol_clear a sweep (3D crowd of 100 from a crowd warm start
            # straight at r* + E: 0.0081, 0.0080, 0.0079 m over its sweeps 8 to 10)
            stop = "tol_clear"
            break
        was_clear = gap >= CLEAR_TOL
        stalling = stalling or dfc > FEASIBLE_TOL and dfc > 0.5 * dfc_before
        small = before - after <= o["tol"] * abs(after)
        if (small and feasible) or acc == accepted_before and max(
                trust.values()) <= 1e-3 * knot_step:
            stop = "tol" if small and feasible else "trust"
            break
        if small and acc > accepted_before:
            mu *= 10
        if max(trust.values()) <= 1e-6 * knot_step:
            stop = "trust"
            break
        if over_budget():
            stop = "max_wall_s"
            break
    if first:   # still short of the first separations: judged by the others
        sig, rh = sigma, rho
        J, dfc = merit_of(knots)
    clear = "safety" if dfc <= FEASIBLE_TOL else ""
    if dfc > FEASIBLE_TOL and best is not None:   # an accepted step re-entered the radii
        knots, (J, dfc), clear = best, merit_of(best), "safety"
    elif dfc > FEASIBLE_TOL and phys is not None:
        knots, (J, dfc), clear = phys, merit_of(phys), "physical"
    stats.update(iterations=stats.get("iterations", 0) + sweeps,
                 qp_solves=stats.get("qp_solves", 0) + solves,
                 accepted=stats.get("accepted", 0) + acc,
                 qp_iterations=stats.get("qp_iterations", 0) + qp_iters,
                 qp_s=stats.get("qp_s", 0.0) + qp_s, mu=mu, deficit=dfc, objective=J,
                 blocks=len(blocks_of(n, o["block"], 1)), history=history, clear=clear,
                 stop=stop)
    return knots


def pair_sigma(starts: np.ndarray, targets: np.ndarray, radii: np.ndarray,
               rho: np.ndarray) -> np.ndarray:
    """The separations sigma_ij (n, n) the SCP plans with, metres: the safety radii sum
    rho_i + rho_j, reduced for pairs whose starts or targets (fixed knots) are closer than
    that (the loader accepts any safety width E) to their closest fixed gap less twice the
    planning margin, but never below the physical radii sum r*_i + r*_j."""
    sigma = rho[:, None] + rho[None, :]
    n = len(rho)
    if n < 2:
        return sigma
    for pts in (starts, targets):
        pr = close_pairs(pts, float(sigma.max()) + 2 * MARGIN)
        if not len(pr):
            continue
        i, j = pr[:, 0], pr[:, 1]
        gap = np.linalg.norm(pts[i] - pts[j], axis=1) - 2 * MARGIN
        fit = np.maximum(np.minimum(sigma[i, j], gap), radii[i] + radii[j])
        sigma[i, j] = sigma[j, i] = fit
    return sigma


#: Rounding allowed when testing that sigma leaves room for two vehicles' kept widths, m.
KEPT_FIT_TOL = 1e-12


def crowd_warm(p: PositionsProblem, sigma: np.ndarray, lateral_weight: float = 0.0,
               inflate: float = WARM_INFLATE) -> tuple[np.ndarray | None, str]:
    """The ``crowd`` method's trajectory (K+1, n, d) of ``p`` flown with radii r* + e
    (e = WARM_INFLATE E, or less where ``sigma`` was reduced for close starts or targets:
    the largest uniform e with 2 (r* + e) within every sigma) and step bounds
    WARM_STEP_MARGIN below the true ones, or None and why not. Its continuous segments
    clear r* + e >= r* (the safety layer's guarantee), so on the dt grid it is a
    collision-free plan, and sampled every S steps a near-feasible first iterate inside
    every step cone (within E of the separations, the knot segments cutting corners)."""
    from dataclasses import replace

    r = p.radii
    slack = sigma - (r[:, None] + r[None, :])
    np.fill_diagonal(slack, np.inf)
    e = inflate * np.minimum(p.safety_radii - r, max(0.0, 0.5 * float(slack.min())))
    if inflate >= 1.0:
        # the fallback at the kept radii: each vehicle at its own r* + E (a uniform e, the
        # smallest E, would fly the large-E vehicles inside their promise), wherever
        # sigma leaves room for every pair's two widths
        own = np.asarray(p.kept_radii, float) - r
        if np.all(own[:, None] + own[None, :] <= slack + KEPT_FIT_TOL):
            e = own
    q = replace(p, agents=tuple(
        replace(a, radius=a.radius + ei, safety=0.0,
                max_step=a.step_limit * (1 - WARM_STEP_MARGIN))
        for a, ei in zip(p.agents, e, strict=True)))
    # every option given (crowd's defaults, scp's lateral weight): the file's own
    # [method.crowd] table does not reach the warm start
    crowd = get("positions", "crowd")
    opts = dict(crowd.defaults, lateral_weight=lateral_weight, lateral_weight_3d=lateral_weight)
    try:  # validated as any run (e.g. targets closer than the inflated radii allow)
        res = planners_run(q, "crowd", options=opts)
    except ProblemError as err:
        return None, str(err)
    if res.outcome != Outcome.CONVERGED:
        return None, f"crowd {res.outcome.value}"
    return np.asarray(res.x, float), "crowd"


def retime_warp(x: np.ndarray, step: np.ndarray) -> np.ndarray:
    """The trajectory ``x`` (K+1, n, d) flown as fast as the step bounds ``step`` (n,)
    allow without changing its configurations' order: one time warp for the whole team,
    each step k of ``x`` taking c_k = max_i |x_{k+1}^i - x_k^i| / step_i of a dt (the
    fastest agent at its bound; a step where nobody moves takes none). Sampled every dt
    (linear interpolation on ``x``'s segments, the last sample at ``x``'s end), each new
    step covers at most c = 1 of ``x``'s time and so at most ``step_i`` of agent i's path:
    within the bound. Returns (ceil(sum c) + 1, n, d)."""
    x = np.asarray(x, float)
    K = x.shape[0] - 1
    if K == 0:
        return x.copy()
    c = (np.linalg.norm(np.diff(x, axis=0), axis=-1) / step).max(axis=1)   # (K,)
    T = np.concatenate([[0.0], np.cumsum(c)])                             # warped times
    H = max(1, int(np.ceil(T[-1] - 1e-9)))
    t = np.minimum(np.arange(H + 1, dtype=float), T[-1])
    k = np.clip(np.searchsorted(T, t, side="right") - 1, 0, K - 1)
    w = np.where(c[k] > 0, (t - T[k]) / np.where(c[k] > 0, c[k], 1.0), 0.0)
    w = np.clip(w, 0.0, 1.0)[:, None, None]
    out = (1 - w) * x[k] + w * x[k + 1]
    out[-1] = x[-1]
    return out


def _solve_leg(p: PositionsProblem, o: dict[str, Any], progress: Progress
               ) -> tuple[np.ndarray, Outcome, str, dict[str, Any]]:
    t_leg = time.perf_counter()
    targets = consensus_targets(p)
    stats: dict[str, Any] = {}
    kept = p.kept_radii   # the radii the plan keeps: r* + E (a margin) or r* (detection)
    why = unreachable(targets, kept, p.obstacles)
    if why:
        return p.starts[None], Outcome.INFEASIBLE, ("no collision-free trajectory ends at "
                                                    "the targets: " + "; ".join(why)), stats
    step = p.step_limits
    dist = np.linalg.norm(targets - p.starts, axis=1)
    straight = int(np.ceil((dist / step).max())) if dist.size else 0
    if straight == 0:
        return p.starts[None], Outcome.CONVERGED, "", stats
    H = o["horizon"] or int(np.ceil(1.5 * straight)) + 10
    paths, along = front_guess(p, GUESS_SPEED * step)  # [sampling]: trajopt.frontends.sampling
    H = max(H, along + 10) if not o["horizon"] else H
    if H < straight:
        return p.starts[None], Outcome.INFEASIBLE, (
            f"horizon {H} steps is shorter than the straight-line time of agent "
            f"{int(np.argmax(dist / step))} ({straight} steps at its step bound)"), stats
    rho = p.safety_radii
    sigma = pair_sigma(p.starts, targets, kept, rho)
    warm, source = None, "bend" if paths is None else "sampling paths"
    flown = None   # the crowd's own trajectory (safe at the physical radii): the fallback
    if o["warm"] == "crowd" and paths is None:   # [sampling]: the front end's paths first
        tw = time.perf_counter()
        warm, source = crowd_warm(p, sigma, o["warm_lateral"])
        stats["warm_s"] = time.perf_counter() - tw
        if warm is not None and o["horizon"] and warm.shape[0] - 1 > H:
            warm, source = None, f"crowd took {warm.shape[0] - 1} steps > horizon {H}"
        if warm is not None and not o["horizon"]:
            # the crowd's arrival, retimed: the whole team faster wherever even its
            # fastest vehicle was below its bound (3D crowd of 100: 79 -> 75 steps)
            stats["warm_steps"] = warm.shape[0] - 1
            flown, warm = warm, retime_warp(warm, step * (1 - WARM_STEP_MARGIN))
            H = warm.shape[0] - 1      # no longer than it needs
        if warm is None:
            source = f"bend ({source})"
    cap = max(1, int(STRIDE_DIAMETERS * 2 * float(p.radii.max()) / float(step.max())))
    S = o["stride"] or min(cap, max(1, int(round(H / o["knots"]))))
    M = max(2, int(np.ceil(H / S)))
    seg = np.full(M, S)
    if flown is not None and H > (M - 1) * S:
        # the horizon is the retimed warm start's arrival exactly: a shorter last knot
        # segment, not a wait rounded up to a whole one (3D crowd of 100: 76 steps at
        # stride 3, not 78, which made the makespan 3.50 s against the goal's 3.49 s)
        seg[-1] = H - (M - 1) * S
    at = np.concatenate([[0], np.cumsum(seg)])        # the knots' steps
    pieces = obstacle_pieces(p.obstacles)
    if warm is not None:
        traj = np.concatenate([warm, np.repeat(warm[-1:], max(0, at[-1] + 1 - warm.shape[0]),
                                               0)])
    else:
        traj = guess(p.starts, targets, step, M * S, o["bend"], o["stagger"]) \
            if paths is None else path_guess(paths, GUESS_SPEED * step, M * S)
    knots = traj[at].copy()
    knots[-1] = targets
    qp = HorizonQP(M=M, starts=p.starts, targets=targets, stride=S, step=step,
                   L=np.maximum(dist, step), w_effort=o["w_effort"], w_time=o["w_time"],
                   w_length=o["w_length"], strides=seg)
    stats.update(stride=S, knots=M, horizon=int(at[-1]), n_variables=qp.nv, warm=source)
    if o["max_wall_s"]:   # the budget covers the warm start too
        o = dict(o, max_wall_s=max(1e-3, o["max_wall_s"] - (time.perf_counter() - t_leg)))
    first = pair_sigma(p.starts, targets, p.radii, p.radii)   # the physical radii sums
    knots = scp(qp, knots, sigma, rho, pieces, o, stats, progress, radii=kept,
                sigma_first=first if o["clear_first"] else None)
    if not stats["clear"] and warm is not None:
        # the SCP never got its knots clear; the crowd's own trajectory is a plan -- when it
        # keeps the kept radii (the warm start flies r*: where E is a kept margin, the
        # crowd is flown again at r* + E for the fallback)
        plan = warm if flown is None else flown
        if segment_collisions(plan, kept, p.obstacles)[0]:
            tw = time.perf_counter()
            plan, why = crowd_warm(p, sigma, o["warm_lateral"], inflate=1.0)
            stats["warm_kept_s"] = time.perf_counter() - tw
            if plan is None:
                return retime(knots, S, step, shortest=True), Outcome.STALLED, (
                    f"SCP ended inside the kept radii (deficit {stats['deficit']:.3g} m) "
                    f"and the crowd at the kept radii gave no plan ({why})"), stats
        stats["plan"] = ("warm start (crowd): the SCP ended inside the safety radii "
                         f"(deficit {stats['deficit']:.3g} m)")
        fine = arrival_trim(plan, targets, ARRIVAL_FRACTION * p.goal_tolerance)
        return fine, Outcome.CONVERGED, "", stats
    # every knot segment in as few dt steps as the fastest agent on it allows: the same
    # knot segments (the separations hold), sooner (the SCP's plan moves slower than the
    # bound where the effort term spread its speeds)
    fine = retime(knots, S, step, shortest=True)
    stats["steps_at_stride"] = int(at[-1])
    if not stats["clear"]:
        return fine, Outcome.STALLED, (
            f"SCP ended inside the safety radii (deficit {stats['deficit']:.3g} m over "
            f"the pairs) after {stats['iterations']} iterations"), stats
    if stats["clear"] == "physical":
        stats["safety_gap"] = clearance(knots, rho, pieces)
    stats["plan"] = "scp" if stats["clear"] == "safety" else (
        "scp at r*: clear of the kept radii (r*, E a detection width), not of the safety "
        f"radii r* + E (the closest pair {-stats['safety_gap']:.3g} m inside them)"
        if p.agents[0].safety_meaning == DETECTION else
        "scp at r* + E: clear of the kept radii r* + E, within the planning margin of them "
        f"(the closest pair {-stats['safety_gap']:.3g} m inside r* + E + margin)")
    fine = arrival_trim(fine, targets, ARRIVAL_FRACTION * p.goal_tolerance)
    return fine, Outcome.CONVERGED, "", stats


#: Per-leg counts that add up over a tour (the rest of a leg's statistics is the last
#: leg's).
_SUMMED = ("iterations", "qp_solves", "accepted", "qp_iterations", "qp_s")


def _merge_leg_stats(stats: dict[str, Any], st: dict[str, Any]) -> None:
    """Add one leg's statistics into the run's (:data:`_SUMMED` add up)."""
    for k, v in st.items():
        stats[k] = stats[k] + v if k in _SUMMED and k in stats else v


def run(p: PositionsProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Sequential convex programming over a horizon (Clarabel QPs)."""
    t0 = time.perf_counter()
    o = options  # resolved: validate has checked them
    stats: dict[str, Any] = {"solver": o["solver"]}
    r = run_legs(p, lambda m, leg: _solve_leg(leg, o, progress), stats, _merge_leg_stats)
    return Result(problem=p, method="scp", outcome=r.outcome,
                  t=np.arange(r.x.shape[0]) * p.dt, x=r.x, targets=r.targets, radii=p.radii,
                  safety_radii=p.safety_radii, solve_wall_s=time.perf_counter() - t0,
                  stats=stats, arrays={"leg_done": r.leg_done}, message=r.message)


#: The method (found by :data:`trajopt.planners.METHODS`).
METHOD = register(Method(
    "positions", "scp", run, defaults=DEFAULTS, priority=30,
    description="sequential convex programming over a horizon (per-interval "
    "separating half-spaces, k-d tree pairs, trust region), Clarabel",
    validate=validate, guarantee=Guarantee.KEPT_RADII))
