"""Method ``nlp`` of the attitudes family: one Ipopt NLP over a horizon for the whole team.

The program (exact unit norm, normalised kinematics, Euler's equations, rate and torque
bounds, the exact nonconvex keep-out constraints) is in
:mod:`trajopt.formulations.attitudes_nlp`. Plume constraints are imposed on an active set
of (cone, knot) pairs grown between solves until the solution activates no new pair.
The targets are the relax method's, so ``trajopt compare`` judges both on one footing.

Every cone carries a knot margin derived from the knot spacing and the segment's rates
(:mod:`trajopt.formulations.attitudes_nlp`, "Safety between knots"): an exact bound of
the sweep between knots for every camera (and every source but a plume, whose motion
between knots the dense check below covers).

The guess is the slerp from every start to its target, or the relax method's run (option
``guess``; ``auto`` tries slerp, then relax when the first solve fails, enters a cone or
stops short of the targets), resampled to the knots with the rates and torques the
program's own dynamics need
(:func:`~trajopt.formulations.attitudes_nlp.guess_from_attitudes`).
Ipopt runs with the adaptive barrier update (``mu_strategy``): with the monotone one a
random team of 6 spent its 1000 iterations in the restoration phase (issue 17); and with
the KKT-error globalization of it (``mu_globalization``): with Ipopt's default filter the
barrier fell to 1e-11 within 10 iterations and oscillated for 600 on teams of 10.

Every solution is checked with the planners' own cone geometry on the slerp motion, per
segment and cone (:func:`trajopt.formulations.attitudes_cones.segment_margins`; the judge
checks it again with its own). A cone entered on a segment whose knots it does not
constrain yet is added there and at two knots around; a cone entered *between* two knots
that carry it is imposed inside the segment (at its quarters, then at the point entered
most deeply: a plume ray that first grazes a sphere makes its entry point appear at the
tangent point and run fast); only after 12 such points does the margin widen (0.5 deg a
round). A plan that still enters a cone is returned as ``error``, never as converged.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from trajopt.core.progress import Progress
from trajopt.families.attitudes import AttitudesProblem
from trajopt.formulations import attitudes_nlp as fn
from trajopt.formulations.attitudes_cones import geometry, segment_margins
from trajopt.maths import quaternion as qt
from trajopt.models.result import Guarantee, Outcome, Result
from trajopt.planners import Method, check_range, check_solver, nlp_backend, outcome_of, register

DEFAULTS: dict[str, Any] = {
    "knots": 40,  #: N, number of intervals
    "horizon": 0.0,  #: s; 0 = half the file's step budget (max_steps * dt / 2)
    "margin_deg": 1.0,  #: added to every keep-out angle (deg), on top of the knot margin
    "knot_margin": True,  #: every cone carries the sweep of its segments (safe between knots)
    "inflate": 1.5,  #: plume rays meeting a sphere this much larger are constrained
    "reach_deg": 8.0,  #: the program is built for plume rays passing this near the
    # inflated sphere on the first guess (then switched by bounds; docs/attitudes.md)
    "outer_iterations": 8,  #: active-set rounds at most
    "max_iter": 600,  #: Ipopt iterations per round (a converging round needs < 400)
    "tol": 1e-8,  #: Ipopt tolerance
    "mu_strategy": "adaptive",  #: Ipopt's barrier update ("monotone" stalls on teams)
    "mu_globalization": "kkt-error",  #: Ipopt's adaptive_mu_globalization (its default,
    # "obj-constr-filter", let the barrier fall to 1e-11 and oscillate on teams of 10)
    "guess": "auto",  #: "slerp", "relax" (the relax run resampled), "auto": slerp, then relax
    "solver": "ipopt",  #: NLP backend (trajopt.backends, kind "nlp")
}

GUESSES = ("auto", "slerp", "relax")
MU_STRATEGIES = ("adaptive", "monotone")
MU_GLOBALIZATIONS = ("kkt-error", "obj-constr-filter", "never-monotone-mode")
#: A judged margin below this (rad) on the slerp motion means the plan enters a cone.
_ENTRY_TOL = 1e-6
def _deepest(p: AttitudesProblem, q: np.ndarray, k: int, c: int, points: int = 257
             ) -> float:
    """The fraction ``s`` of segment ``k`` of the knots ``q`` (N+1, n, 4) where cone ``c``
    is entered most deeply (the chord point ``(1−s) q_k + s q_{k+1}``, normalised, on the
    slerp arc): where a plume ray first grazes a sphere its entry point moves fast, so a
    few fixed points of a segment can all miss the few percent of it inside the cone."""
    a, b = q[k], q[k + 1]
    b = np.where(np.sum(a * b, axis=-1)[:, None] < 0, -b, b)
    s = np.linspace(0.0, 1.0, points)[1:-1]
    frames = (1 - s)[:, None, None] * a + s[:, None, None] * b
    frames /= np.linalg.norm(frames, axis=-1, keepdims=True)
    return float(s[int(np.argmin(geometry(p).margins(frames)[:, c]))])


def _relax_guess(p: AttitudesProblem, lay: fn.Layout, h: float) -> np.ndarray | None:
    """The relax method's trajectory on the knot grid (held at its last sample), or None
    when relax produced no usable motion; rates and torques those the program's own
    dynamics need between the knots (:func:`fn.guess_from_attitudes`)."""
    from trajopt.planners import attitudes_relax

    r = attitudes_relax.run(p, dict(attitudes_relax.DEFAULTS), Progress())
    if len(r.t) < 2:
        return None
    return fn.guess_from_attitudes(p, lay, h, r(np.arange(lay.N + 1) * h))


def _near(pairs: set[tuple[int, int]], N: int, reach: int = 1) -> set[tuple[int, int]]:
    """``pairs`` with each (cone, knot) joined by the same cone at the ``reach`` knots on
    either side (a plume's ray moves with its source: a cone about to be met is imposed
    before it is)."""
    return {(c, j) for c, k in pairs for j in range(max(1, k - reach), min(N, k + reach) + 1)}


class _Built:
    """The team's one program and its solver (:class:`fn.Program`, built once through the
    backend), shared by every guess and round: built for candidate pairs around the first
    guess (:func:`fn.candidate_pairs`); a round switches rows on with bounds and widens
    margins with parameters.
    Only a solution that activates a pair outside the candidates makes it build again
    (counted in ``builds``, the run's ``stats["builds"]``)."""

    def __init__(self, p: AttitudesProblem, lay: fn.Layout, h: float,
                 options: dict[str, Any]) -> None:
        self.p, self.lay, self.h, self.options = p, lay, h, options
        self.backend = nlp_backend("nlp", options)
        # "ipopt."-prefixed: every other backend skips it (trajopt.backends.nlpsol)
        self.opts = {"max_iter": int(options["max_iter"]), "tol": options["tol"],
                     "ipopt.mu_strategy": options["mu_strategy"],
                     "ipopt.adaptive_mu_globalization": options["mu_globalization"]}
        self.builds = 0
        self.program: fn.Program | None = None
        self.solver: Any = None

    def ensure(self, need: set[tuple[int, int]], x: np.ndarray,
               slotted: set[tuple[int, int]] | frozenset = frozenset()) -> None:
        """Build (again) unless every pair of ``need`` is a candidate of the program and
        every segment key of ``slotted`` has its :data:`SLOTS` points inside."""
        prog = self.program
        if prog is not None and need <= prog.candidates and all(
                prog.slot_count(key) for key in slotted):
            return
        o = self.options
        cands = set(need) | fn.candidate_pairs(self.p, self.lay, x, o["inflate"],
                                                np.radians(float(o["reach_deg"])), WINDOW)
        slots = {key: SLOTS for key in slotted}
        if prog is not None:
            cands |= prog.candidates
            slots.update({key: SLOTS for key, _ in prog.slots})
        self.program = fn.Program(self.p, self.lay, self.h, fn.Weights(),
                                  bool(o["knot_margin"]), cands, slots)
        # the program's own Hessian of the Lagrangian, assembled from its rows' local ones
        # (a CasADi option, read by every nlpsol plugin that uses an exact Hessian)
        self.solver = self.backend.build(self.program.nlp,
                                         {**self.opts, "hess_lag": self.program.hess_lag})
        self.builds += 1


#: Points inside one segment where a program can impose one cone (its margin widens
#: after them).
SLOTS = 3
#: Knots on either side of a near pass that are candidates too (:func:`fn.candidate_pairs`).
WINDOW = 3
#: Least extra margin of the two knots of a segment inside which a cone was entered, rad.
WIDEN = float(np.radians(0.5))
#: Extra grazing band there (in units of the miss ``(dist² − r²)/r²``): the camera is kept
#: off the ray's closest point up to a miss of 1.5 r too, as if the ray met the sphere.
WIDER_BAND = 1.25 - fn.MISS_BAND


def _solve(p: AttitudesProblem, lay: fn.Layout, h: float, x: np.ndarray, margin: float,
           options: dict[str, Any], progress: Progress, built: _Built):
    """Active-set rounds from the guess ``x`` on the team's one solver ``built``; returns
    (x, sol, pairs, rounds, iterations, judged margin (rad), where, largest margin (rad),
    constraints of the program).

    After every solve the planner's own check (:func:`segment_margins`) looks at each
    cone on each segment of the slerp motion. A cone entered on a segment whose two knots
    it does not constrain yet is switched on there (and around); a cone entered *between*
    two knots that both carry it gets an extra margin at those two knots, the depth of
    the entry and at least :data:`WIDEN`, and a wider grazing band (:data:`WIDER_BAND`)
    there (parameters of the program: only those rows move, and nothing is built again);
    entered there again, it is imposed inside the segment where it is entered most deeply
    (one point a round, up to :data:`SLOTS`: the program is then built again with slots
    in that segment, counted in ``builds``), then its margin widens by :data:`WIDEN`.
    Widening every cone by the depth of a violation of a cone that was simply not imposed
    over-constrains the program (the cause of most iteration-limit failures on random
    teams, issue 17)."""
    lbx, ubx = fn.bounds(p, lay)
    need = fn.active_pairs(p, lay, x, options["inflate"])
    built.ensure(need, x)
    pairs = _near(need, lay.N) & built.program.candidates
    rounds, iters, sol, judged, where = 0, 0, None, np.inf, -1
    extra: dict[tuple[int, int], float] = {}
    wider: dict[tuple[int, int], float] = {}
    subs: dict[tuple[int, int], tuple[float, ...]] = {}
    entered: set[tuple[int, int]] = set()
    margins = np.full(len(p.cones), margin)
    unbanded = fn.unbanded_cones(p, margins)
    allowance = fn.start_allowance(p, h, margins, unbanded, bool(options["knot_margin"]))
    for rounds in range(1, int(options["outer_iterations"]) + 1):  # noqa: B007
        prog = built.program
        lbg, ubg = prog.bounds(pairs, subs, allowance)
        sol = built.solver.solve(x0=x, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg,
                                 p=prog.params(margins, unbanded, subs, extra, wider))
        iters += sol.iterations
        progress.update()
        if not sol.status.ok:
            break
        x = sol.x
        q, _, _ = fn.decode(lay, x)
        seg = segment_margins(p, q)  # the planner's own continuous check, (N, cones)
        per_cone = seg.min(axis=0)
        where = int(np.argmin(per_cone)) if len(per_cone) else -1
        judged = float(per_cone[where]) if len(per_cone) else np.inf
        need = fn.active_pairs(p, lay, x, options["inflate"])
        wanted = _near(need, lay.N)
        widened, slotted = False, set()
        for k, c in zip(*np.nonzero(seg < _ENTRY_TOL), strict=True):
            ends = {(int(c), j) for j in (k, k + 1) if j >= 1}
            key = (int(c), int(k))
            if ends <= pairs:  # imposed at both knots, entered between them
                have = subs.get(key, ())
                if key not in entered:  # first: wider margins and band at both knots
                    for end in ends:
                        extra[end] = extra.get(end, 0.0) + max(WIDEN, -float(seg[k, c]))
                        wider[end] = WIDER_BAND
                elif len(have) < SLOTS:  # again: inside the segment, where entered deepest
                    subs[key] = tuple(sorted({*have, _deepest(p, q, k, c)}))
                    slotted.add(key)
                else:
                    for end in ends:
                        extra[end] = extra.get(end, 0.0) + WIDEN
                entered.add(key)
                widened = True
            need |= ends
            wanted |= _near(ends, lay.N, 2)
        built.ensure(need | pairs, x, slotted)
        new = (wanted | need) & built.program.candidates - pairs
        if not new and not widened:
            break
        pairs |= new
    return (x, sol, pairs, rounds, iters, judged, where,
            margin + max(extra.values(), default=0.0), built.program.n_g)


def run(p: AttitudesProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Whole-team NLP with exact constraints, solved by Ipopt through CasADi."""
    from trajopt.core.errors import ProblemError

    if options["guess"] not in GUESSES:
        raise ProblemError(f"guess '{options['guess']}' is unknown",
                           field="method.nlp.guess", fix="one of: " + ", ".join(GUESSES))
    t0 = time.perf_counter()
    N = int(options["knots"])
    horizon = options["horizon"] or p.max_steps * p.dt / 2
    h = horizon / N
    lay = fn.Layout(n=p.n, N=N)
    margin0 = np.radians(options["margin_deg"])
    progress.start(2 * int(options["outer_iterations"]), f"{p.name} nlp")
    tries = {"auto": ["slerp", "relax"], "slerp": ["slerp"], "relax": ["relax"]}[
        options["guess"]]
    targets = p.targets()
    best, best_score, total_iters = None, -1, 0
    built = _Built(p, lay, h, options)
    for used in tries:
        x0 = fn.initial_guess(p, lay, h) if used == "slerp" else _relax_guess(p, lay, h)
        if x0 is None:
            continue
        out = _solve(p, lay, h, x0, margin0, options, progress, built)
        total_iters += out[4]
        sol, judged = out[1], out[5]
        safe = sol is not None and sol.status.ok and judged >= -_ENTRY_TOL
        q_end = fn.decode(lay, out[0])[0][-1]
        q_end = q_end / np.linalg.norm(q_end, axis=-1, keepdims=True)
        arrives = bool(np.all(qt.angle_between(q_end, targets) <= p.goal_tolerance))
        # a safe plan that arrives ends the search; one that stops short (a local
        # minimum behind a cone) is kept only until another guess does better
        score = 2 * safe + arrives if safe else int(sol is not None and sol.status.ok)
        if score > best_score:
            best, best_score, best_used = out, score, used
        if safe and arrives:
            break
    progress.close()
    used = best_used
    x, sol, pairs, rounds, iters, judged, where, margin, n_g = best
    iters = total_iters
    q, w, tau = fn.decode(lay, x)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    label = "Ipopt" if options["solver"] == "ipopt" else str(options["solver"])
    outcome = outcome_of(sol.status) if sol is not None else Outcome.ERROR
    message = ""
    if outcome == Outcome.CONVERGED and judged < -_ENTRY_TOL:  # the motion enters a cone
        spec = p.cones[where]
        outcome = Outcome.ERROR
        message = (f"{label} converged but the plan enters the {spec.kind} cone of camera "
                   f"{spec.camera} of '{p.spacecraft[spec.i].name}' by "
                   f"{np.degrees(-judged):.3g} deg between knots")
    elif outcome == Outcome.INFEASIBLE:
        message = (f"{label}: {sol.raw_status} (local infeasibility from the {used} guess: "
                   "evidence, not a proof, that no admissible plan exists)")
    elif outcome == Outcome.ERROR:
        message = f"{label}: {sol.raw_status if sol else 'not run'}"
    return Result(
        problem=p, method="nlp", outcome=outcome, t=np.arange(N + 1) * h, q=q,
        targets=p.targets(), solve_wall_s=time.perf_counter() - t0,
        stats={"steps": N, "iterations": iters, "rounds": rounds,
               "solver": str(options["solver"]),
               "variables": lay.size, "constraints": n_g, "cone_constraints": len(pairs),
               "builds": built.builds,
               "candidate_pairs": len(built.program.candidates) if built.program else 0,
               "objective": float(sol.objective) if sol is not None else None,
               "ipopt_status": sol.raw_status if sol is not None else "", "guess": used,
               "margin_deg": float(np.degrees(margin))},
        arrays={"w": w, "tau": tau}, message=message,
    )


def validate(p: AttitudesProblem, options: dict[str, Any]) -> None:
    """Reject what the NLP cannot run with, before any work (``trajopt check`` and every
    solve): an unknown guess, out-of-range options, a program too large to build."""
    from trajopt.core.errors import ProblemError
    from trajopt.core.limits import check_memory, grid_bytes

    if options["guess"] not in GUESSES:
        raise ProblemError(f"guess '{options['guess']}' is unknown",
                           field="method.nlp.guess", fix="one of: " + ", ".join(GUESSES))
    for key, lo, hi, example in (("knots", 2, 10000, 40), ("horizon", 0.0, 1e6, 0.0),
                                 ("margin_deg", 0.0, 89.0, 0.5), ("inflate", 1.0, 100.0, 1.3),
                                 ("reach_deg", 0.0, 180.0, 8.0),
                                 ("outer_iterations", 1, 100, 4),
                                 ("max_iter", 1, 100000, 1000)):
        check_range("nlp", options, key, lo=lo, hi=hi, example=example)
    check_range("nlp", options, "tol", lo=0.0, hi=1.0, lo_open=True, example=1e-8)
    if options["mu_strategy"] not in MU_STRATEGIES:
        raise ProblemError(f"mu_strategy '{options['mu_strategy']}' is unknown",
                           field="method.nlp.mu_strategy",
                           fix="one of: " + ", ".join(MU_STRATEGIES))
    if options["mu_globalization"] not in MU_GLOBALIZATIONS:
        raise ProblemError(f"mu_globalization '{options['mu_globalization']}' is unknown",
                           field="method.nlp.mu_globalization",
                           fix="one of: " + ", ".join(MU_GLOBALIZATIONS))
    check_solver("nlp", options, kind="nlp")
    if not options["horizon"] and not p.max_steps * p.dt / 2 > 0:
        raise ProblemError("the default horizon (max_steps * dt / 2) is 0",
                           field="method.nlp.horizon", fix="horizon = 60.0")
    rows = p.n * 13 + len(p.cones)  # states, dynamics and every cone at every knot
    check_memory(grid_bytes(options["knots"], rows, 250),  # about 2 kB per row and knot
                 f"the NLP's {options['knots']} knots x {rows} rows", file=p.source,
                 field="method.nlp", fix="lower knots")


#: The method (found by :data:`trajopt.planners.METHODS`).
METHOD = register(Method(
    "attitudes", "nlp", run, defaults=DEFAULTS, priority=20,
    description="direct NLP over a horizon (Ipopt): exact unit norm, dynamics, cones",
    validate=validate, guarantee=Guarantee.KEEP_OUT))
