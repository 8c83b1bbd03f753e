"""Method ``nlp`` of the sphere family: one Ipopt NLP over the whole horizon with the exact
unit-norm and angle constraints (:mod:`trajopt.formulations.sphere_nlp`).

It solves the same problem files as ``relax`` and is judged by the same metrics, so
``trajopt compare`` puts the two side by side. A formation (no prescribed place) ends
where the consensus energy of the graph is smallest subject to the pairwise angles.
The rigid rotation of a formed formation (5.6.1) is appended as in ``relax``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from trajopt.backends import NLPProgram, backends
from trajopt.core.progress import Progress
from trajopt.families.sphere import SphereProblem
from trajopt.formulations import sphere_nlp as fn
from trajopt.maths.sphere_geometry import normalize
from trajopt.models.result import Guarantee, Outcome, Result
from trajopt.planners import Method, check_range, nlp_backend, outcome_of, register
from trajopt.planners._sphere_filter import rotation_phase
from trajopt.planners.sphere_relax import make_result

#: ``solver = "auto"`` (Ipopt) declines reconfigurations of more than this many vehicles
#: without keep-out cones (airspaces): Ipopt over every pair did not finish 30 aircraft in
#: 600 s (issue 27); method ``scp`` plans them. ``solver = "ipopt"`` runs it anyway.
AUTO_IPOPT_MAX_N = 12
#: The value of ``solver`` besides the NLP backends (``ipopt``, ...: trajopt.backends).
AUTO = "auto"


def solvers() -> tuple[str, ...]:
    """Every value ``solver`` takes: ``auto`` and the installed NLP backends."""
    return (AUTO,) + tuple(b.name for b in backends("nlp"))


def chosen_solver(options: dict[str, Any]) -> str:
    """The NLP backend to use: ``auto`` is Ipopt."""
    s = str(options["solver"])
    return "ipopt" if s == AUTO else s


def airspace_sized(p: SphereProblem) -> bool:
    """Whether ``p`` is a reconfiguration of more than :data:`AUTO_IPOPT_MAX_N` vehicles
    without keep-out cones: ``solver = "auto"`` declines it (method ``scp`` plans it)."""
    return p.protocol == "reconfigure" and p.n > AUTO_IPOPT_MAX_N and not p.obstacles


def run(p: SphereProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Horizon NLP with exact constraints (Ipopt).

    Options: ``knots`` (horizon N; 0 chooses it from the longest route and the step
    bound), ``max_iter`` (Ipopt iterations), ``formation_weight`` (w_f); ``solver``
    (``auto``: Ipopt, or an NLP backend: ``ipopt``, ``sqpmethod``).
    """
    t0 = time.perf_counter()
    backend = nlp_backend("nlp", {"solver": chosen_solver(options)})
    prob = fn.build(p, knots=int(options["knots"]),
                    formation_weight=float(options["formation_weight"]))
    progress.start(None, f"{p.name} nlp")
    sol = backend.solve(NLPProgram(prob.nlp, x0=prob.x0, lbx=prob.lbx, ubx=prob.ubx,
                                   lbg=prob.lbg, ubg=prob.ubg),
                        {"max_iter": int(options["max_iter"])})
    progress.close()
    X = prob.decode(sol.x)
    norm_dev = float(np.abs(np.linalg.norm(X, axis=-1) - 1.0).max())
    X = normalize(X)
    outcome = outcome_of(sol.status)
    if outcome == Outcome.CONVERGED and p.rotation is not None:
        X = np.concatenate([X, np.array(rotation_phase(p, X[-1]))])
    stats = {"solver": backend.name, "iterations": sol.iterations, "knots": prob.knots,
             "ipopt_status": sol.raw_status, "objective": sol.objective,
             "norm_deviation_before_normalising": norm_dev, "steps": X.shape[0] - 1}
    label = "Ipopt" if backend.name == "ipopt" else backend.name
    message = "" if outcome == Outcome.CONVERGED else f"{label}: {sol.raw_status}"
    return make_result(p, "nlp", outcome, X, time.perf_counter() - t0, stats, message)


def validate(p: SphereProblem, options: dict[str, Any]) -> None:
    """Reject option values the sphere NLP cannot run with (``trajopt check``, every solve)."""
    from trajopt.core.errors import ProblemError

    for key, low in (("knots", 0), ("max_iter", 1)):
        if options[key] < low:
            raise ProblemError(f"{key} is {options[key]}; it must be >= {low} (knots = 0: "
                               "automatic)", field=f"method.nlp.{key}", fix=f"{key} = {low}")
    if not options["formation_weight"] >= 0.0:
        raise ProblemError("a weight must be >= 0", field="method.nlp.formation_weight",
                           fix="formation_weight = 10.0")
    if options["solver"] not in solvers():
        raise ProblemError(f"solver '{options['solver']}' is not one of "
                           f"{', '.join(solvers())} (auto, or an installed NLP backend)",
                           field="method.nlp.solver", fix='solver = "auto"')
    for key, hi, example in (("knots", 100000, 0), ("max_iter", 100000, 3000)):
        check_range("nlp", options, key, hi=hi, example=example,
                    why="a bound on the size of the program")
    if options["solver"] == AUTO and airspace_sized(p):
        raise ProblemError(f"Ipopt over every pair does not finish reconfigurations of "
                           f"more than {AUTO_IPOPT_MAX_N} vehicles (an airspace of "
                           f"{p.n}; 30 aircraft took over 600 s)", field="method.nlp",
                           fix='--method scp (the horizon method for airspaces), or '
                           '[method.nlp] solver = "ipopt" to run Ipopt anyway')
    from trajopt.core.limits import check_memory, grid_bytes

    knots = int(options["knots"]) or fn.horizon(p)
    edges = int(np.count_nonzero(p.graph.adjacency))
    rows = p.n * (1 + len(p.obstacles)) + edges + p.n * (p.n - 1) // 2
    check_memory(grid_bytes(knots, rows, 250),  # about 2 kB per constraint and knot
                 f"the NLP's {knots} knots x {rows} constraints", file=p.source,
                 field="method.nlp", fix="lower knots, or raise "
                 "consensus.max_step (knots = 0 takes the route over the step bound)")


#: The method (found by :data:`trajopt.planners.METHODS`).
METHOD = register(Method(
    "sphere", "nlp", run, defaults={"knots": 0, "max_iter": 3000, "formation_weight": 10.0,
    "solver": AUTO},
    priority=20, description="Ipopt over a horizon: exact |x| = 1 and exact angles",
    validate=validate, guarantee=Guarantee.SEPARATION))
