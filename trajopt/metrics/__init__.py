"""The one place that judges a trajectory.

:func:`evaluate` fills ``result.summary`` with the common fields (below) and the
family's own, computed by the family's judge (:func:`measure_for`: the :class:`Judge`
that ``trajopt/metrics/<family>.py``, or a family outside trajopt, declares with
:func:`register`), and decides the status. Every method of a family is judged by the same
code, which imports no planner.

Common summary fields (``None`` where a family has no such notion):

``problem, family, method, status, outcome, message, n_agents, steps, solve_wall_s,
min_clearance, collisions, min_safety_clearance, max_violation, goal_error_max,
path_length_total``

Status rules: the planner's ``infeasible``/``error`` stand; otherwise any collision, or a
``max_violation`` above the family's tolerance, is ``collided``; otherwise a run that
entered a kept safety radius (the family's ``Measures.unsafe``: positions and tracking,
``min_safety_clearance`` below ``-trajopt.metrics.positions.SAFETY_TOL`` against the kept
radii r* + E, or r* where E is the thesis's detection width) is ``unsafe``, its message
naming the worst pair and time; otherwise a converged run whose ``goal_error_max`` is
within the goal tolerance is ``reached``; anything else is ``stalled`` (as is a run the
family finds short of its task, e.g. a tour whose legs were not all visited in order).
A verdict other than ``reached`` always has a message: the planner's, the family's
reasons, else :func:`why_not_reached`.

Units: every field's unit, per family, is :func:`units_for` (:data:`COMMON_UNITS` and the
``units`` its :class:`Judge` declares).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trajopt.core.errors import TrajoptError
from trajopt.core.plugins import Registry
from trajopt.models.result import Outcome, Result, Status

COMMON_FIELDS = (
    "problem", "family", "method", "status", "outcome", "message", "n_agents", "steps",
    "solve_wall_s", "min_clearance", "collisions", "min_safety_clearance", "max_violation",
    "goal_error_max", "path_length_total", "solver_calls", "solver_failures",
    "solver_inaccurate",
)


@dataclass
class Measures:
    """What a family's ``measure`` returns: summary fields and the tolerances that turn
    them into a verdict."""

    fields: dict[str, Any]
    goal_tolerance: float
    violation_tolerance: float = 1e-6
    extra_status_checks: list[str] = field(default_factory=list)  #: reasons for 'collided'
    unmet: list[str] = field(default_factory=list)  #: reasons a run is not 'reached'
    #: reasons for 'unsafe': the run keeps the physical radii but enters a kept safety radius
    unsafe: list[str] = field(default_factory=list)


#: A family's judge: the measures of one result.
Measure = Callable[[Result], Measures]
#: Units that depend on the problem (a positions assignment costed in m²): overrides.
ProblemUnits = Callable[[Any], dict[str, str]]


@dataclass(frozen=True)
class Judge:
    """The judge of one family, declared by its module (``JUDGE = register(...)`` in
    ``trajopt/metrics/<family>.py``, or from anywhere for a family outside trajopt).

    ``measure(result) -> Measures`` measures one result; ``units`` is the unit of each of
    the family's summary fields (and of the geometric common fields it fills,
    :data:`FAMILY_UNIT_FIELDS`); ``problem_units(problem)`` the overrides that depend on
    the problem (None: none)."""

    family: str
    measure: Measure
    units: Mapping[str, str] = field(default_factory=dict)
    problem_units: ProblemUnits | None = None


#: Every family's judge, by family name, found by the one scan of
#: :class:`~trajopt.core.plugins.Registry` over this package.
JUDGES: Registry[Judge] = Registry("judge", __name__, key=lambda j: j.family)


def register(family: str, measure: Measure, units: Mapping[str, str] | None = None,
             problem_units: ProblemUnits | None = None) -> Judge:
    """Judge the results of ``family`` with ``measure`` (field units ``units``, problem
    dependent ones ``problem_units``); returns the :class:`Judge`. A bundled family's
    module ``trajopt/metrics/<family>.py`` calls it; a family outside trajopt calls it
    from anywhere."""
    return JUDGES.add(Judge(family, measure, dict(units or {}), problem_units))


def unregister(family: str) -> None:
    """Forget a judge given to :func:`register` (tests)."""
    JUDGES.remove(family)


def measure_for(family: str) -> Measure:
    """The judge of ``family`` (its :class:`Judge`'s ``measure``). Raises
    :class:`TrajoptError` when it has none."""
    judge = JUDGES.get(family)
    if judge is None:
        raise TrajoptError(f"family '{family}' has no judge: add trajopt/metrics/{family}.py "
                           "declaring it with trajopt.metrics.register(family, measure), or "
                           f"call trajopt.metrics.register('{family}', measure)")
    return judge.measure


#: A field without a unit (names, verdicts, counts, flags, ratios): printed bare.
NO_UNIT = ""

#: Units of the common summary fields that mean the same in every family. The geometric
#: common fields (:data:`FAMILY_UNIT_FIELDS`) are metres in one family and radians in
#: another, so each family's judge declares them in its ``UNITS`` table, beside its own
#: fields (see :func:`units_for`).
COMMON_UNITS: dict[str, str] = {
    "problem": NO_UNIT, "family": NO_UNIT, "method": NO_UNIT, "status": NO_UNIT,
    "outcome": NO_UNIT, "message": NO_UNIT, "n_agents": NO_UNIT, "steps": NO_UNIT,
    "solve_wall_s": "s", "collisions": NO_UNIT, "solver_calls": NO_UNIT,
    "solver_failures": NO_UNIT, "solver_inaccurate": NO_UNIT,
    "nlp_objective": NO_UNIT,  # added by trajopt.compare: the NLP's objective, a weighted sum
}
#: Common fields whose unit is the family's: every family's ``UNITS`` declares those it fills.
FAMILY_UNIT_FIELDS = ("min_clearance", "min_safety_clearance", "max_violation",
                      "goal_error_max", "path_length_total")


def units_for(family: str, problem: Any = None) -> dict[str, str]:
    """The unit of every summary field of ``family``: ``{field: unit}``, :data:`NO_UNIT`
    for fields without one.

    The common fields' (:data:`COMMON_UNITS`) and the ``units`` of the family's
    :class:`Judge`; where a unit depends on the problem (a positions assignment costed in
    m²), its ``problem_units(problem)`` gives the overrides. A family without a judge or
    without units gets the common units only.
    This one table is what the CLI prints beside values, ``compare`` puts in its column
    headers, recordings show and docs/results.md lists.
    """
    judge = JUDGES.get(family)
    out = dict(COMMON_UNITS)
    if judge is not None:
        out.update(judge.units)
        if problem is not None and judge.problem_units is not None:
            out.update(judge.problem_units(problem))
    return out


def _clean(v: Any) -> Any:
    """JSON-friendly scalars (NaN/inf become None)."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _has_nan(v: Any, *, infinite: bool = False) -> bool:
    """Whether ``v`` (a number or an array) holds a NaN, or with ``infinite`` any
    non-finite value (NaN or ±inf)."""
    bad = (lambda a: ~np.isfinite(a)) if infinite else np.isnan
    if isinstance(v, float | np.floating):
        return bool(bad(v))
    if isinstance(v, np.ndarray) and v.dtype.kind in "fc":
        return bool(bad(v).any())
    return False


def nan_fields(result: Result, fields: dict[str, Any]) -> list[str]:
    """Names of the trajectory arrays (``t``, ``x``/``q``, ``targets``, the per-sample
    arrays of ``result.arrays``) that hold a NaN or an infinity (a coordinate at ±inf is
    no place a vehicle reached), and of the measured ``fields`` that hold a NaN (a field
    may be +inf by definition: the smallest clearance of a lone vehicle)."""
    K = len(result.t)
    arrays = {"t": result.t, "x": result.x, "q": result.q, "targets": result.targets}
    arrays.update({k: v for k, v in result.arrays.items()
                   if isinstance(v, np.ndarray) and v.ndim and v.shape[0] == K})
    bad = [k for k, v in arrays.items()
           if v is not None and _has_nan(np.asarray(v), infinite=True)]
    return bad + [k for k, v in fields.items() if _has_nan(v)]


def why_not_reached(status: Status, outcome: Outcome, f: dict[str, Any], m: Measures,
                    units: dict[str, str]) -> str:
    """The reason for a verdict other than ``reached`` when neither the planner nor the
    family's checks gave one: the collisions, the violation above its tolerance, or the
    goal error above the goal tolerance (in the family's units)."""

    def val(key: str, v: float) -> str:
        return f"{v:.4g} {units.get(key, NO_UNIT)}".rstrip()

    if status == Status.COLLIDED:
        if (f.get("collisions") or 0) > 0:
            clear = f.get("min_clearance")
            return (f"{f['collisions']} collisions" + (
                f" (smallest clearance {val('min_clearance', clear)})" if clear is not None
                else ""))
        return (f"a hard constraint is violated by {val('max_violation', f['max_violation'])}"
                f" (tolerance {val('max_violation', m.violation_tolerance)})")
    goal = f.get("goal_error_max")
    if status == Status.STALLED and goal is not None and goal > m.goal_tolerance:
        said = "the planner converged, but " if outcome == Outcome.CONVERGED else ""
        return (f"{said}the largest goal error {val('goal_error_max', goal)} is above the "
                f"goal tolerance {val('goal_error_max', m.goal_tolerance)}")
    return f"the planner reported '{outcome}'"


def evaluate(result: Result) -> dict[str, Any]:
    """Judge ``result`` and store the summary in ``result.summary`` (also returned)."""
    p = result.problem
    measure = measure_for(p.family)
    broken = nan_fields(result, {})
    try:
        m: Measures = measure(result)
    except (ValueError, FloatingPointError, ArithmeticError):
        if not broken:  # a trajectory without NaN that the measures cannot take is a bug
            raise
        m = Measures(fields={}, goal_tolerance=0.0)  # NaN states have no measures
    f = {k: None for k in COMMON_FIELDS}
    f.update(
        problem=p.name, family=p.family, method=result.method, outcome=str(result.outcome),
        message=result.message, n_agents=int(result.states.shape[1]),
        steps=int(result.stats.get("steps", len(result.t) - 1)),
        solve_wall_s=float(result.solve_wall_s),
        **{k: int(result.stats[k]) for k in ("solver_calls", "solver_failures",
                                             "solver_inaccurate") if k in result.stats},
    )
    f.update(m.fields)
    nans = nan_fields(result, m.fields)
    if nans:
        status = Status.ERROR
        note = "NaN in " + ", ".join(nans)
        f["message"] = f"{note}; {f['message']}" if f["message"] else note
    elif result.outcome in (Outcome.INFEASIBLE, Outcome.ERROR):
        status = Status(str(result.outcome))
    elif (f.get("collisions") or 0) > 0 or (f.get("max_violation") or 0) > m.violation_tolerance \
            or m.extra_status_checks:
        status = Status.COLLIDED
    elif m.unsafe:
        status = Status.UNSAFE
    elif result.outcome == Outcome.CONVERGED and not m.unmet and (
            f.get("goal_error_max") is None or f["goal_error_max"] <= m.goal_tolerance):
        status = Status.REACHED
    else:
        status = Status.STALLED
    f["status"] = str(status)
    if status == Status.UNSAFE:  # the worst pair and time lead the message
        note = "; ".join(m.unsafe)
        f["message"] = f"{note}; {f['message']}" if f["message"] else note
    elif (m.extra_status_checks or m.unmet) and not f["message"]:
        f["message"] = "; ".join(m.extra_status_checks + m.unmet)
    if status != Status.REACHED and not f["message"]:  # a verdict short of 'reached' says why
        f["message"] = why_not_reached(status, result.outcome, f, m, units_for(p.family, p))
    if f.get("solver_failures") or f.get("solver_inaccurate"):
        note = (f"{f.get('solver_failures') or 0} of {f.get('solver_calls')} solver calls "
                f"failed, {f.get('solver_inaccurate') or 0} inaccurate")
        f["message"] = f"{f['message']}; {note}" if f["message"] else note
    result.summary = {k: _clean(v) for k, v in f.items()}
    return result.summary
