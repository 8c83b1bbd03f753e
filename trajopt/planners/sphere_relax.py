"""Method ``relax`` of the sphere family: the thesis's per-step SDP (chapter 5).

Each step solves one semidefinite program for the whole team
(:mod:`trajopt.formulations.sphere_step`): Λ^i ∈ S^3 in real PSD cones, the norm
constraint (5.4.3), keep-out cones (5.4.4)-(5.4.9) and pairwise angles (5.4.10), with
margins that make every constraint hold on the great-circle arcs between samples.

The protocols:

- ``reconfigure``: one static virtual leader per vehicle at its goal; the pair Laplacian is
  ``[[0, 0], [-1, 1]]`` (SPEC item 7), so ``y^i = x^i - x_v^i``;
- ``formation``: ``y = (L ⊗ I3) x`` with the pairwise angles; done when the shape (every
  pairwise angle) stops changing, then the optional rigid rotation (5.6.1) runs with
  ``x(k+1) = R x(k)``, ``R = A(q)ᵀ`` for the quaternion q of the rotation (SPEC item 1);
- ``rendezvous`` with ``leader = "mean"``: every vehicle also follows a static virtual
  leader at the target (the thesis's remedy, figure 5.9 left);
- ``rendezvous`` without leader: no cone constraints take part, so the norm constraint is
  not needed (thesis 4.6, 5.7) and Λ^i = I is the program's solution; the method runs
  (5.4.1)-(5.4.2) on lifted states z ∈ R^3 (x = z/|z|), whose consensus-weighted mean w·z
  is invariant under the step (wᵀL = 0), with one common step factor (which keeps the
  invariance) bounding every vehicle's angle step. The team therefore meets at
  normalize(w·x(0)) by construction (SPEC item 9) instead of drifting ~20° as in 5.6.1.

With a ``[network]`` table (:mod:`trajopt.models.network`) the Laplacian terms use each step's
graph (range: the great-circle angle) and the values each vehicle last received; the
lifted rendezvous then has no invariant mean and converges when the team agrees
(every vehicle within ``goal_tolerance`` of their normalised mean).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from trajopt.backends import get_backend, solve_conic
from trajopt.core.errors import ProblemError
from trajopt.core.progress import Progress
from trajopt.families.sphere import SphereProblem
from trajopt.formulations import sphere_step as fs
from trajopt.maths.sphere_geometry import (
    angle,
    normalize,
    pairwise_angles,
    unit_to_latlon,
)
from trajopt.models import network as nw
from trajopt.models.result import Guarantee, Outcome, Result
from trajopt.planners import Method, check_range, check_solver, outcome_of, register
from trajopt.planners._sphere_filter import filter_run, rotation_phase

#: A formation is settled when no pairwise angle changes by more than this in a step, rad.
SHAPE_TOL = 1e-7
#: Consecutive failed SDP solves after which the run is an error.
MAX_FAILURES = 5
#: Settings for one retry of a step whose solve failed, by backend: a looser tolerance
#: (safety does not depend on it: :func:`safe_fraction` checks every step exactly).
RETRY_OPTIONS: dict[str, dict[str, Any]] = {
    "clarabel": {"tol_feas": 1e-6, "tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6},
    "scs": {"eps_abs": 1e-6, "eps_rel": 1e-6},
}


def directions(p: SphereProblem, x: np.ndarray, net: nw.Network | None = None
               ) -> np.ndarray:
    """Consensus directions y (n, 3), gain included: rows of (L ⊗ I3) x plus the
    virtual-leader terms x^i - x_v^i (reconfigure; rendezvous with a leader); with
    ``net`` the Laplacian of its current step and the held values."""
    L = p.graph.laplacian if net is None else net
    y = L @ x
    if p.protocol == "reconfigure":
        y = y + (x - p.goals)
    elif p.protocol == "rendezvous" and p.leader == "mean":
        y = y + (x - p.target)
    return p.gain * y


def constraints_in_play(p: SphereProblem, x: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, np.ndarray, float]]]:
    """Pair and cone constraints that one step of at most δ could reach (others hold
    whatever the step): (pairs (P, 2), cos bounds (P,), obstacle triples)."""
    d = p.max_step
    th = pairwise_angles(x)
    iu, ju = np.triu_indices(p.n, 1)
    beta = p.separation[iu, ju]
    near = (beta > 0) & (th[iu, ju] - 2 * d <= beta + d + 1e-9)
    pairs = np.stack([iu[near], ju[near]], 1)
    pair_cos = np.cos(beta[near] + d)
    obs = []
    for ob in p.obstacles:
        a = angle(x, ob.axis)
        for i in np.flatnonzero(a - d <= ob.half_angle + d / 2 + 1e-9):
            obs.append((int(i), ob.axis, float(np.cos(ob.half_angle + d / 2))))
    return pairs, pair_cos, obs


def _lifted_rendezvous(p: SphereProblem, progress: Progress, net: nw.Network | None = None
                       ) -> tuple[list[np.ndarray], bool]:
    """(5.4.1)-(5.4.2) with Λ^i = I on lifted states; returns (unit samples, converged).
    With ``net`` the vehicles broadcast their lifted states and the target is where they
    agree (the normalised mean of the current unit vectors)."""
    L = p.graph.laplacian if net is None else net
    z = p.starts.copy()
    target = p.target[0]
    xs = [normalize(z)]
    tan_d = np.tan(p.max_step)
    for k in range(p.max_steps):
        if net is not None:
            net.step(k, z, where=xs[-1])
        dz = -p.dt * p.gain * (L @ z)
        nz = np.linalg.norm(z, axis=1)
        par = np.einsum("ni,ni->n", dz, z) / nz
        perp = np.linalg.norm(dz - (par / nz)[:, None] * z, axis=1)
        # the angle of z -> z + s dz is atan(s perp / (|z| + s par)): the largest s <= 1
        # keeping it <= δ for every vehicle (one common factor keeps w·z invariant)
        den = perp - tan_d * par
        with np.errstate(divide="ignore", invalid="ignore"):
            s_i = np.where(den > 0, tan_d * nz / den, np.inf)
        z = z + min(1.0, float(s_i.min())) * dz
        xs.append(normalize(z))
        progress.update()
        progress.report(len(xs) - 1, (len(xs) - 1) * p.dt, x=xs[-1])
        if net is not None:
            target = normalize(xs[-1].mean(axis=0))
        if angle(xs[-1], target).max() <= p.goal_tolerance:
            return xs, True
    return xs, False


def safe_fraction(p: SphereProblem, x: np.ndarray, x_next: np.ndarray,
                  halvings: int = 30) -> tuple[np.ndarray, float]:
    """The largest ``α = 2^-m`` for which ``normalize(x + α (x_next - x))`` keeps the
    invariant the program relies on, checked exactly: steps of at most δ, pairwise angles
    at least β^ij + δ and cone angles at least α_o + δ/2 at the new sample. Those imply
    the constraints on the whole arcs (see :mod:`trajopt.formulations.sphere_step`).

    The SDP's solution passes with ``α = 1`` up to solver accuracy (its bounds are
    tightened by ``COS_TIGHTEN``); the check makes safety independent of that accuracy,
    and ``α = 0`` (hold) always passes. Returns (next positions, α).
    """
    d = p.max_step
    iu, ju = np.triu_indices(p.n, 1)
    beta = p.separation[iu, ju]
    on = beta > 0
    alpha = 1.0
    for _ in range(halvings):
        xn = normalize(x + alpha * (x_next - x))
        ok = angle(x, xn).max() <= d * (1 + 1e-9)
        if ok and on.any():
            ok = bool((angle(xn[iu], xn[ju]) >= beta + d)[on].all())
        for ob in p.obstacles if ok else ():
            if (angle(xn, ob.axis) < ob.half_angle + d / 2).any():
                ok = False
                break
        if ok:
            return xn, alpha
        alpha /= 2
    return x.copy(), 0.0


#: ``mode = "auto"`` runs the thesis's SDP up to this many vehicles, the filter beyond.
AUTO_SDP_MAX_N = 12
MODES = ("auto", "sdp", "filter")


def chosen_mode(p: SphereProblem, options: dict[str, Any]) -> str:
    """``sdp`` or ``filter``: ``auto`` is the filter for reconfigurations of more than
    :data:`AUTO_SDP_MAX_N` vehicles (airspaces), the thesis's SDP otherwise."""
    mode = str(options["mode"])
    if mode == "auto":
        return ("filter" if p.protocol == "reconfigure" and p.n > AUTO_SDP_MAX_N
                else "sdp")
    return mode


def run(p: SphereProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Consensus on the sphere with Q-CAC cones, one SDP per step (thesis chapter 5).

    Options: ``solver`` (a conic backend with PSD cones), ``mu`` (the shift of (3.4.8),
    > 1), ``rho`` (weight pulling Λ^i towards the nominal P_i), ``skew`` (see
    :class:`~trajopt.formulations.sphere_step.StepData`); ``mode`` (``auto``, ``sdp``,
    ``filter``: the per-vehicle tangent-plane QPs of :mod:`trajopt.safety.sphere`,
    reconfigure only), ``turn_deg`` (its right-hand rule), ``patience`` (steps without
    progress after which the filter reports ``stalled``).
    """
    t0 = time.perf_counter()
    net = nw.make(p.network, p.graph.adjacency, p.starts)
    if chosen_mode(p, options) == "filter":
        outcome, xs, stats, message = filter_run(p, options, progress, net)
        X = np.array(xs)
        stats["steps"] = X.shape[0] - 1
        if net is not None:
            stats["network"] = dict(net.stats)
        return make_result(p, "relax", outcome, X, time.perf_counter() - t0, stats, message)
    solver = str(options["solver"])
    get_backend(solver, kind="conic", cones=["zero", "soc", "psd"])
    progress.start(p.max_steps, f"{p.name} relax", target=p.target)
    stats: dict[str, Any] = {"solver": solver, "sdp_solves": 0, "sdp_time_s": 0.0,
                             "hold_steps": 0, "shortened_steps": 0, "max_pairs_in_play": 0}
    outcome, message = Outcome.STALLED, ""
    progress.report(0, 0.0, x=p.starts)  # live states for --stream (trajopt.core.progress)
    targets = p.target
    if p.protocol == "rendezvous" and p.leader == "none":
        xs, ok = _lifted_rendezvous(p, progress, net)
        outcome = Outcome.CONVERGED if ok else Outcome.STALLED
        if net is not None:
            targets = np.tile(normalize(xs[-1].mean(axis=0)), (p.n, 1))
    else:
        xs = [p.starts.copy()]
        target = p.target
        failures = 0
        for _ in range(p.max_steps):
            x = xs[-1]
            if net is not None:
                net.step(len(xs) - 1, x)
            pairs, pcos, obs = constraints_in_play(p, x)
            stats["max_pairs_in_play"] = max(stats["max_pairs_in_play"], len(pairs))
            d = fs.StepData(x=x, y=directions(p, x, net), dt=p.dt, max_step=p.max_step,
                            pairs=pairs, pair_cos=pcos, obstacles=obs,
                            mu=float(options["mu"]), skew=bool(options["skew"]))
            prog = fs.build(d, rho=float(options["rho"]))
            sol = solve_conic(prog, solver)
            stats["sdp_solves"] += 1
            stats["sdp_time_s"] += float(sol.solve_time_s or 0.0)
            if outcome_of(sol.status) == Outcome.ERROR:  # retried once, looser
                sol = solve_conic(prog, solver, RETRY_OPTIONS.get(solver, {}))
                stats["sdp_retries"] = stats.get("sdp_retries", 0) + 1
                stats["sdp_time_s"] += float(sol.solve_time_s or 0.0)
            verdict = outcome_of(sol.status)
            if verdict == Outcome.INFEASIBLE:
                outcome = Outcome.INFEASIBLE
                message = f"step {len(xs) - 1}: the SDP is infeasible ({sol.raw_status})"
                break
            if verdict == Outcome.ERROR:  # a failed step: hold still, end after a few
                failures += 1
                stats["hold_steps"] += 1
                if failures >= MAX_FAILURES:
                    outcome = Outcome.ERROR
                    message = (f"step {len(xs) - 1}: {solver} failed {failures} times in a "
                               f"row ({sol.raw_status})")
                    break
                xs.append(x.copy())  # holding still is always safe
                progress.report(len(xs) - 1, (len(xs) - 1) * p.dt, x=xs[-1])
                continue
            failures = 0
            x_new, alpha = safe_fraction(p, x, fs.decode(d, sol.x)[0])
            stats["shortened_steps"] += int(alpha < 1.0)
            xs.append(x_new)
            progress.update()
            progress.report(len(xs) - 1, (len(xs) - 1) * p.dt, x=x_new)
            if target is not None:
                if angle(x_new, target).max() <= p.goal_tolerance:
                    outcome = Outcome.CONVERGED
                    break
            elif np.abs(pairwise_angles(x_new) - pairwise_angles(x)).max() <= SHAPE_TOL:
                outcome = Outcome.CONVERGED
                break
        if outcome == Outcome.STALLED and not message:
            message = f"not settled after {p.max_steps} steps"
        if outcome == Outcome.CONVERGED and p.rotation is not None:
            xs.extend(rotation_phase(p, xs[-1]))
    if outcome == Outcome.STALLED and not message:
        message = f"not within {p.goal_tolerance:g} rad of the target after {p.max_steps} steps"
    if net is not None:
        stats["network"] = dict(net.stats)
        why = net.diagnosis(names=[a.name for a in p.agents]) \
            if outcome == Outcome.STALLED and p.protocol != "reconfigure" else ""
        message += f"; {why}" if why else ""
    progress.close()
    X = np.array(xs)
    stats["steps"] = X.shape[0] - 1
    return make_result(p, "relax", outcome, X, time.perf_counter() - t0, stats, message,
                       targets)


def make_result(p: SphereProblem, method: str, outcome: Outcome, X: np.ndarray, wall: float,
                stats: dict[str, Any], message: str, targets: np.ndarray | None = None
                ) -> Result:
    """A Result with unit vectors in ``x`` and the scaled positions (and, for aircraft,
    latitude/longitude in degrees) as extra arrays; ``targets`` (n, 3) default
    ``p.target``."""
    arrays = {"positions": X * p.scales[None, :, None]}
    if p.earth:
        lat, lon = unit_to_latlon(X)
        arrays["latlon_deg"] = np.degrees(np.stack([lat, lon], axis=-1))
    return Result(problem=p, method=method, outcome=outcome, t=np.arange(X.shape[0]) * p.dt,
                  x=X, targets=p.target if targets is None else targets, solve_wall_s=wall,
                  stats=stats, arrays=arrays, message=message)


def validate(p: SphereProblem, options: dict[str, Any]) -> None:
    """Reject what relax cannot run with, before any work (``trajopt check`` and every
    solve): a solver without PSD cones, mu <= 1 (mu I + G must be positive definite,
    (3.4.8)), a negative weight rho."""
    from trajopt.core.errors import ProblemError

    check_solver("relax", options, cones=["zero", "soc", "psd"])
    if not options["mu"] > 1.0:
        raise ProblemError(f"mu is {options['mu']:g}; the shift (3.4.8) needs mu > 1",
                           field="method.relax.mu", fix="mu = 2.0")
    if not options["rho"] >= 0.0:
        raise ProblemError(f"rho is {options['rho']:g}; a weight must be >= 0",
                           field="method.relax.rho", fix="rho = 1.0")
    _validate_filter(p, options)
    check_range("relax", options, "patience", hi=10**7, example=400)
    if chosen_mode(p, options) == "sdp" and not (p.protocol == "rendezvous"
                                                 and p.leader == "none"):
        from trajopt.core.limits import check_memory, grid_bytes

        pairs = int((np.triu(np.asarray(p.separation), 1) > 0).sum())  # at most in play
        rows = 11 * p.n + 8 * pairs + p.n * len(p.obstacles)
        check_memory(grid_bytes(2, rows, 6 * p.n),  # the dense constraint matrix, twice
                     f"the per-step SDP of {p.n} vehicles ({pairs} pairs with a separation)",
                     file=p.source, field="method.relax",
                     fix='use mode = "filter" (reconfigurations), or a smaller team')


def _validate_filter(p: SphereProblem, options: dict[str, Any]) -> None:
    """Reject an unknown ``mode``, ``mode = "filter"`` for a protocol it lacks, and
    out-of-range filter options."""
    mode = str(options["mode"])
    if mode not in MODES:
        raise ProblemError(f"method relax: mode '{mode}' is not one of {', '.join(MODES)}",
                           field="method.relax.mode", fix="use auto, sdp or filter")
    if mode == "filter" and p.protocol != "reconfigure":
        raise ProblemError(f"method relax: mode 'filter' needs protocol 'reconfigure' (this "
                           f"problem is '{p.protocol}')", field="method.relax.mode",
                           fix='use mode = "sdp" or "auto"')
    if not 0.0 <= float(options["turn_deg"]) < 90.0:
        raise ProblemError("method relax: turn_deg must be in [0, 90)",
                           field="method.relax.turn_deg", fix="e.g. 45")
    if int(options["patience"]) < 1:
        raise ProblemError("method relax: patience must be at least 1 step",
                           field="method.relax.patience", fix="e.g. 400")


#: The method (found by :data:`trajopt.planners.METHODS`).
METHOD = register(Method(
    "sphere", "relax", run, defaults={"solver": "clarabel", "mu": 2.0, "rho": 1.0, "skew": False,
    "mode": "auto", "turn_deg": 45.0, "patience": 400},
    priority=10,
    description="per-step SDP: Λ^i in PSD cones, norm constraint, Q-CAC cones on arcs "
    "(airspaces: the tangent-plane filter)",
    validate=validate, network=True, guarantee=Guarantee.SEPARATION))
