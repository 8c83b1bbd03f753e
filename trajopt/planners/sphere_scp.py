"""Method ``scp`` of the sphere family: sequential convex programming on OSQP over the
whole horizon, for reconfigurations of airspace size (:mod:`trajopt.formulations.sphere_scp`;
the horizon method that scales to hundreds of aircraft, where ``nlp``'s Ipopt over every
pair does not).

1. **Seed**: the ``relax`` filter (:mod:`trajopt.planners._sphere_filter`) run with steps
   of 0.9 ``stride`` δ: its samples are knots whose great-circle arcs keep every
   separation by construction, so the seed is feasible on the arcs (a seed that stalls
   is retried with a shorter stride, down to 1, and last with relax's own run at δ).
2. **Iterations**: one QP per iteration around the current knots (tangent-plane steps,
   bisector caps per interval, octagon step bounds, trust region ρ). An iterate is
   accepted only if it passes the exact check (knot steps <= stride δ, certified pair
   bound >= β on every arc) *and* shortens the paths; otherwise ρ is halved. Every
   accepted iterate is feasible, so the result is, whenever the iterations stop (after
   ``max_iter``, on a relative gain below 1e-3, or once ``time_budget`` seconds
   have passed: the SCP is an anytime method).
3. **Output**: each knot interval is cut into ``stride`` equal pieces of its arc (the same
   continuous motion), so samples are dt apart and steps at most δ.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from trajopt.backends import SolveStatus, open_session
from trajopt.core.errors import ProblemError
from trajopt.core.progress import Progress
from trajopt.families.sphere import SphereProblem
from trajopt.formulations import sphere_scp as fsc
from trajopt.maths.sphere_geometry import angle
from trajopt.models.result import Guarantee, Outcome, Result
from trajopt.planners import Method, check_range, register
from trajopt.planners._sphere_filter import filter_run
from trajopt.planners.sphere_relax import make_result
from trajopt.safety.sphere import PAIR_PAD

#: The backend of each iteration's QP (one with the registry's session capability).
QP_BACKEND = "osqp"
#: OSQP settings of each iteration.
OSQP_SETTINGS = {"eps_abs": 1e-4, "eps_rel": 1e-4, "max_iter": 400, "verbose": False}
#: The seed's step as a share of the knot step (inside the QP's octagon, 0.92).
SEED_SHARE = 0.9
#: Slack weight (times the seed's objective over sin(β/2); 0: no slacks, the rows v = 0
#: misses are relaxed to it) and proximal weight (OSQP's conditioning).
SLACK_WEIGHT = 0.0
PROX = 0.5
#: Stop when an accepted iterate shortens the objective by less than this share.
REL_TOL = 1e-3


def scp_run(p: SphereProblem, options: dict[str, Any], progress: Progress
            ) -> tuple[Outcome, np.ndarray, dict[str, Any], str]:
    """Run the SCP; returns (outcome, samples (K, n, 3), stats, message)."""
    beta = float(np.asarray(p.separation).max(initial=0.0))
    t0 = time.perf_counter()
    # the seed's steps fit inside the octagon the QP bounds the knot steps by; a seed
    # that stalls at a long stride is retried at shorter ones (stride 1 is relax's filter)
    tries = [(s, SEED_SHARE) for s in range(int(options["stride"]), 0, -1)] + [(1, 1.0)]
    for stride, share in tries:  # the last: relax's own filter run
        delta = stride * p.max_step
        coarse = dataclasses.replace(p, max_step=share * delta)
        seed_out, xs, _, seed_msg = filter_run(coarse, {"turn_deg": 45.0, "patience": 400},
                                               Progress())
        if seed_out == Outcome.CONVERGED:
            break
    stats: dict[str, Any] = {"solver": "scp-osqp", "stride": stride,
                             "seed_steps": len(xs) - 1, "seed_s": time.perf_counter() - t0,
                             "iterations": 0, "accepted": 0, "qp_s": 0.0}
    X = np.array(xs)
    if seed_out != Outcome.CONVERGED:
        return seed_out, fsc.resample(X, stride), stats, f"seed (relax filter): {seed_msg}"
    # a vehicle's knots from its arrival on (within goal_tolerance, as the seed left
    # them) stay fixed, as do the starts
    near_goal = angle(X, p.goals[None]) <= p.goal_tolerance
    free = ~np.flip(np.logical_and.accumulate(np.flip(near_goal, 0), axis=0), 0)
    free[0] = False
    ok, _ = fsc.check(X, beta, delta)
    if not ok:
        return (Outcome.ERROR, fsc.resample(X, stride), stats,
                "the seed fails the arc check")
    J = fsc.length_objective(X)
    stats["seed_objective"] = J
    rho = math.tan(delta) / 4
    weight = SLACK_WEIGHT * J / max(math.sin(beta / 2), 1e-9)
    stats["variables"] = 2 * int(free.sum())
    progress.start(int(options["max_iter"]), f"{p.name} nlp (scp)")
    budget = float(options.get("time_budget", math.inf))
    # each iteration's QP is a new program (set up afresh, no warm start). The exact check
    # below judges every iterate, so an iterate that ran out of OSQP iterations is used
    # too, and an inaccurate one needs to meet no row of the QP (its rows linearise the
    # separations; vet: the bounds an inaccurate answer must meet, here none)
    qp = open_session(QP_BACKEND, OSQP_SETTINGS, keep_unconverged=True)
    no_point = (SolveStatus.INFEASIBLE, SolveStatus.UNBOUNDED)
    for _ in range(int(options["max_iter"])):
        if time.perf_counter() - t0 > budget:
            stats["stopped_by_time_budget"] = True
            break
        stats["iterations"] += 1
        tq = time.perf_counter()
        for freeze in (False, True):  # tight contacts free first, fixed if infeasible
            data, e1, e2, varidx = fsc.build_qp(X, free, beta + PAIR_PAD, delta, rho, weight,
                                                PROX, freeze_tight=freeze)
            qp.setup(data["P"], data["q"], data["A"], data["l"], data["u"])
            unchecked = np.full(len(data["l"]), np.inf)
            # counted, NaN-vetted; stops on a Ctrl-C or the time limit
            res = qp.solve(vet=(-unchecked, unchecked))
            if res.status not in no_point:
                break
        stats["qp_s"] += time.perf_counter() - tq
        progress.update()
        if res.x is None:  # infeasible, failed, or a non-finite point
            rho /= 2
            continue
        Y = fsc.apply(X, data["scale"] * res.x, e1, e2, varidx)
        feasible, _ = fsc.check(Y, beta, delta)
        Jy = fsc.length_objective(Y)
        if feasible and Jy < J:
            rel = (J - Jy) / J
            X, J = Y, Jy
            stats["accepted"] += 1
            rho = min(1.5 * rho, math.tan(delta))
            if rel < REL_TOL:
                break
        else:
            rho /= 2
            if rho < 1e-4 * delta:
                break
    progress.close()
    stats["objective"] = J
    return Outcome.CONVERGED, fsc.resample(X, stride), stats, ""


#: Option defaults: knots every ``stride`` steps, at most ``max_iter`` SCP iterations, an
#: anytime stop after ``time_budget`` seconds with the best feasible iterate.
DEFAULTS = {"stride": 2, "max_iter": 30, "time_budget": 40.0}


def run(p: SphereProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Sequential convex programming on OSQP over the horizon (module docstring), from a
    feasible filter seed; every accepted iterate keeps every separation on the arcs."""
    t0 = time.perf_counter()
    outcome, X, stats, message = scp_run(p, options, progress)
    stats["steps"] = X.shape[0] - 1
    return make_result(p, "scp", outcome, X, time.perf_counter() - t0, stats, message)


def validate(p: SphereProblem, options: dict[str, Any]) -> None:
    """The SCP plans reconfigurations (every vehicle to its goal) without keep-out cones:
    any other problem is declined (the field ``method.scp``); option values in range."""
    if p.protocol != "reconfigure" or p.obstacles:
        why = (f"a {p.protocol}" if p.protocol != "reconfigure"
               else "a reconfiguration with keep-out cones")
        raise ProblemError(f"the SCP plans reconfigurations without keep-out cones, and "
                           f"this is {why}", field="method.scp",
                           fix="--method relax or --method nlp")
    for key, hi in (("stride", 100), ("max_iter", 10000)):
        check_range("scp", options, key, lo=1, hi=hi, example=DEFAULTS[key],
                    why="a bound on the size of the program")
    check_range("scp", options, "time_budget", lo=0.0, lo_open=True,
                example=DEFAULTS["time_budget"])


#: The method (found by :data:`trajopt.planners.METHODS`).
METHOD = register(Method(
    "sphere", "scp", run, defaults=DEFAULTS, priority=30,
    description="sequential convex programming over a horizon (bisector caps, trust "
    "region, a feasible filter seed), OSQP; reconfigurations without cones (airspaces)",
    validate=validate, guarantee=Guarantee.SEPARATION))
