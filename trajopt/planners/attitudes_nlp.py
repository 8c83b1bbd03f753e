"""Method ``nlp`` of the attitudes family: one Ipopt NLP over a horizon for the whole team.

The program (exact unit norm, normalised kinematics, Euler's equations, rate and torque
bounds, the exact nonconvex keep-out constraints) is in
:mod:`trajopt.formulations.attitude_nlp`. Plume constraints are imposed on an active set
of (cone, knot) pairs grown between solves until the solution activates no new pair.
The targets are the relax method's, so ``trajopt compare`` judges both on one footing.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..backends import ipopt
from ..families.attitudes import AttitudesProblem
from ..formulations import attitude_nlp as fn
from ..progress import Progress
from ..result import Outcome, Result
from . import register

DEFAULTS: dict[str, Any] = {
    "knots": 40,  #: N, number of intervals
    "horizon": 0.0,  #: s; 0 = half the file's step budget (max_steps * dt / 2)
    "margin_deg": 2.0,  #: added to every keep-out angle (covers the motion between knots)
    "inflate": 1.3,  #: plume rays meeting a sphere this much larger are constrained
    "outer_iterations": 4,  #: active-set rounds at most
    "max_iter": 1000,  #: Ipopt iterations per round
    "tol": 1e-8,  #: Ipopt tolerance
}


@register("attitudes", "nlp", defaults=DEFAULTS, priority=20,
          description="direct NLP over a horizon (Ipopt): exact unit norm, dynamics, cones")
def run(p: AttitudesProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Whole-team NLP with exact constraints, solved by Ipopt through CasADi."""
    t0 = time.perf_counter()
    N = int(options["knots"])
    horizon = options["horizon"] or p.max_steps * p.dt / 2
    h = horizon / N
    lay = fn.Layout(n=p.n, N=N)
    margin = np.radians(options["margin_deg"])
    x = fn.initial_guess(p, lay, h)
    lbx, ubx = fn.bounds(p, lay)
    pairs = fn.active_pairs(p, lay, x, options["inflate"])
    opts = {"ipopt.max_iter": int(options["max_iter"]), "ipopt.tol": options["tol"]}
    rounds, iters, sol = 0, 0, None  # noqa: B007 (rounds is reported after the loop)
    progress.start(int(options["outer_iterations"]), f"{p.name} nlp")
    for rounds in range(1, int(options["outer_iterations"]) + 1):  # noqa: B007
        nlp, lbg, ubg = fn.build(p, lay, h, pairs, margin, fn.Weights())
        solver = ipopt.build(nlp, opts)
        sol = ipopt.solve(solver, x0=x, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        iters += sol.iterations
        progress.update()
        if not sol.status.ok:
            break
        x = sol.x
        new = fn.active_pairs(p, lay, x, options["inflate"]) - pairs
        if not new:
            break
        pairs |= new
    progress.close()
    q, w, tau = fn.decode(lay, x)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    status = sol.status if sol is not None else None
    if status is not None and status.ok:
        outcome, message = Outcome.CONVERGED, ""
    elif status is not None and str(status) == "infeasible":
        outcome, message = Outcome.INFEASIBLE, f"Ipopt: {sol.raw_status}"
    else:
        outcome = Outcome.ERROR
        message = f"Ipopt: {sol.raw_status if sol else 'not run'}"
    n_g = int(len(fn.build(p, lay, h, pairs, margin, fn.Weights())[1]))
    return Result(
        problem=p, method="nlp", outcome=outcome, t=np.arange(N + 1) * h, q=q,
        targets=p.targets(), solve_wall_s=time.perf_counter() - t0,
        stats={"steps": N, "iterations": iters, "rounds": rounds, "solver": "ipopt",
               "variables": lay.size, "constraints": n_g, "cone_constraints": len(pairs),
               "objective": float(sol.objective) if sol is not None else None,
               "ipopt_status": sol.raw_status if sol is not None else ""},
        arrays={"w": w, "tau": tau}, message=message,
    )


def validate(p: AttitudesProblem, options: dict[str, Any]) -> None:
    """Reject option values the attitude NLP cannot run with (``trajopt check``, every
    solve)."""
    from ..errors import ProblemError

    for key, low in (("knots", 2), ("outer_iterations", 1), ("max_iter", 1)):
        if options[key] < low:
            raise ProblemError(f"{key} is {options[key]}; it must be >= {low}",
                               field=f"method.nlp.{key}", fix=f"{key} = {low}")
    for key, ok, fix in (("horizon", options["horizon"] >= 0, "0 (automatic) or seconds > 0"),
                         ("margin_deg", options["margin_deg"] >= 0, "margin_deg = 2.0"),
                         ("inflate", options["inflate"] >= 1, "inflate = 1.3"),
                         ("tol", options["tol"] > 0, "tol = 1e-8")):
        if not ok:
            raise ProblemError(f"{key} = {options[key]:g} is out of range",
                               field=f"method.nlp.{key}", fix=fix)
