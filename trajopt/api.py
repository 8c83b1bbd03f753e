"""The public Python API: load a problem, check it, solve it, compare its methods, fly
its plan (:func:`track`).

The one way through for the ``trajopt`` command and the sweep (tests/test_architecture.py,
``test_the_front_goes_through_the_api``): what they need of the layers below is here,
called (:func:`check`, :func:`solve`, :func:`compare`, :func:`track`) or named
(:func:`load`, :class:`Method`, :func:`units_for`, :data:`NO_UNIT`).
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajopt import planners
from trajopt.core.errors import ProblemError, TrajoptError
from trajopt.core.progress import Progress, StepHook
from trajopt.families.tracking import ENGINES, as_tracking
from trajopt.io.loader import load, parse_data
from trajopt.metrics import NO_UNIT, evaluate, units_for
from trajopt.models.problem import Problem
from trajopt.models.result import Result
from trajopt.planners import Method
from trajopt.tracking.airframes import AIRFRAMES

__all__ = [
    "BODY_FAMILIES", "NO_UNIT", "TRACK_AIRFRAMES", "TRACK_ENGINES", "Checked", "Flight",
    "Method", "Problem", "check", "check_track", "compare", "default_method", "failed", "keyword",
    "load", "method", "methods", "score_in_objectives", "solve", "track", "units_for",
]


@dataclass(frozen=True)
class Checked:
    """What :func:`check` found.

    Attributes
    ----------
    problem
        The loaded, validated problem.
    options
        Method name -> its resolved options (defaults, the file's ``[method.<name>]``
        table, the overrides), for every checked method that takes the problem.
    declined
        Method name -> why it turns the problem down as a whole (an error on the field
        ``method.<name>``, e.g. a team too large for the NLP), as ``"message (fix: ...)"``.
    """

    problem: Problem
    options: dict[str, dict[str, Any]] = field(default_factory=dict)
    declined: dict[str, str] = field(default_factory=dict)


def check(problem: Problem | str | Path | Mapping[str, Any],
          methods_: Sequence[str] | None = None, *,
          options: Mapping[str, Mapping[str, Any]] | None = None,
          file: str | Path | None = None, name: str = "problem",
          must_take: Sequence[str] = ()) -> Checked:
    """Load and validate ``problem`` and the options of its methods as :func:`solve`
    would, without solving (``trajopt check``).

    Parameters
    ----------
    problem
        A :class:`Problem`, a path to a problem file, a bundled problem's name, or a
        problem document (TOML data; copied, never changed) validated as the file
        ``file`` (named in its error messages), named ``name`` unless it names itself.
    methods_
        The methods whose options to resolve (default: every method of the family;
        empty: none, only the problem and its file's ``[method] default``).
    options
        Method name -> option overrides for it (as the keyword arguments of :func:`solve`).
    must_take
        Methods that may not decline the problem: a refusal by one of them raises its
        :class:`ProblemError` instead of being listed in ``declined`` (``trajopt check``:
        the file's default method, which ``trajopt solve`` would run; ``trajopt solve``:
        its one method).

    Returns
    -------
    Checked
        The problem, the resolved options of each method that takes it (in the order of
        ``methods_``), and why each other one declines it.

    Raises
    ------
    ProblemError
        For a bad problem, a ``[method] default`` that is no method of its family, a
        bad option (its field ``method.<name>.<key>``; without a file when the value is
        an override), or a method of ``must_take`` that declines the problem (its field
        ``method.<name>``).
    SolverNotFound
        For a method its family does not have, or one whose solver is not installed.
    """
    if isinstance(problem, Mapping):
        problem = parse_data(copy.deepcopy(dict(problem)), file, default_name=name)
    elif not isinstance(problem, Problem):
        problem = load(problem)
    planners.check_default(problem)
    names = methods(problem.family) if methods_ is None else list(methods_)
    resolved: dict[str, dict[str, Any]] = {}
    declined: dict[str, str] = {}
    for n in names:
        m = planners.get(problem.family, n)
        try:
            resolved[m.name] = planners.resolve_options(problem, m, (options or {}).get(n))
        except ProblemError as e:
            if e.field != f"method.{m.name}" or m.name in must_take:
                raise
            declined[m.name] = f"{e.message} (fix: {e.fix})" if e.fix else e.message
    return Checked(problem, resolved, declined)


def failed(problem: Problem, method: str, message: str, wall: float = 0.0) -> Result:
    """The judged result of a run of ``method`` that produced none (declined, raised,
    timed out, crashed): the initial state only, status ``error``, ``message``, ``wall``
    seconds spent."""
    result = planners.failed(problem, method, message, wall)
    evaluate(result)
    return result


def solve(problem: Problem | str | Path, method: str | None = None, *,
          progress: bool | Progress = False, on_step: StepHook | None = None,
          time_limit: float | None = None, resolved: planners.ResolvedOptions | None = None,
          **options: Any) -> Result:
    """Solve ``problem`` with ``method`` (the file's default, else the family's) and judge it.

    Parameters
    ----------
    problem
        A :class:`Problem`, a path to a problem file, or a bundled problem's name.
    method
        A method of the problem's family (see :func:`methods`).
    progress
        True shows the solve's progress on stderr: a bar on a terminal (for solves longer
        than a second), else a line every few seconds (:mod:`trajopt.core.progress`).
    on_step
        Called with a :class:`~trajopt.core.progress.StepState` for every state the planner
        reports while it runs (e.g. ``trajopt.record.live_hook(problem)`` streams them to
        a Rerun viewer); planners that do not report never call it.
    time_limit
        Wall-clock budget of the solve, seconds (default: the file's ``[method]
        time_limit``, else none). A solve that runs out of it returns a ``stalled`` result
        holding the states computed so far, its message saying so (docs/results.md).
        Inside another solve (a warm start) the enclosing budget applies too.
    resolved
        The method's options already resolved and validated for ``problem``
        (:func:`trajopt.planners.resolve_options`, after
        :func:`trajopt.planners.check_default`: what the CLI does before it checks its
        output paths); they are trusted, not checked again. Without them (the default)
        the file's default method is checked and the options resolved here, once.
    **options
        Method options overriding the file's ``[method.<name>]`` table (not with
        ``resolved``).

    Returns
    -------
    Result
        With ``result.summary`` filled in by :func:`trajopt.metrics.evaluate` (including
        the solver counts ``solver_calls``, ``solver_failures``, ``solver_inaccurate``). A
        solver that raises :class:`SolverError` yields a result with status ``error``.

    Raises
    ------
    KeyboardInterrupt
        After a Ctrl-C, also one that arrives inside Ipopt or a long conic solve (see
        :mod:`trajopt.core.deadline`); nothing partial is returned.
    """
    if not isinstance(problem, Problem):
        problem = load(problem)
    resolved = _resolved(problem, method, options, resolved)
    prog = progress if isinstance(progress, Progress) else Progress(enabled=bool(progress))
    if on_step is not None:
        prog.on_step = on_step
    result = planners.run(problem, options=resolved, progress=prog, time_limit=time_limit)
    evaluate(result)
    return result


def _resolved(problem: Problem, method: str | None, options: dict[str, Any],
              resolved: planners.ResolvedOptions | None) -> planners.ResolvedOptions:
    """The options of one solve, validated once: ``resolved`` when given (it must be for
    ``problem`` and ``method``), else the file's default checked and ``options`` resolved
    for ``method`` (the file's default, else the family's)."""
    if resolved is None:
        planners.check_default(problem)
        m = planners.get(problem.family, method or problem.method or None)
        return planners.resolve_options(problem, m, options)
    if options or not resolved.trusted_for(problem, method):
        raise ValueError(f"resolved options of method '{resolved.method.name}' for "
                         f"problem '{resolved.problem.name}' given to a solve of "
                         f"'{problem.name}' with method {method!r} and options {options}: "
                         "resolve them for this problem and method, and pass no others")
    return resolved


def methods(family: str) -> list[str]:
    """Names of the methods of ``family``, default first."""
    return [m.name for m in planners.methods(family)]


def method(family: str, name: str | None = None) -> Method:
    """The declared method ``name`` of ``family`` (None or empty: the family's default):
    what it is called, whether it plans avoidance (``avoids``), its options' defaults.

    Raises
    ------
    SolverNotFound
        When the family has no method of that name (the message lists those it has).
    """
    return planners.get(family, name)


def default_method(problem: Problem) -> Method:
    """The method a solve of ``problem`` runs when none is named: the file's ``[method]
    default``, else the family's.

    Raises
    ------
    ProblemError
        When the file's ``[method] default`` is no method of its family (field
        ``method.default``, with the closest name).
    """
    planners.check_default(problem)
    return planners.get(problem.family, problem.method or None)


def compare(problem: Problem | str | Path, methods_: list[str] | None = None, *,
            progress: bool = False, on_step: StepHook | None = None,
            options: dict[str, dict[str, Any]] | None = None,
            time_limit: float | None = None,
            resolved: dict[str, planners.ResolvedOptions] | None = None) -> list[Result]:
    """Solve ``problem`` with every method of its family (or ``methods_``); one result each.

    ``on_step`` receives the states of every method in turn (see :func:`solve`); each
    :class:`~trajopt.core.progress.StepState` names its method. ``options`` maps a method's name
    to option overrides for it (as the keyword arguments of :func:`solve`); ``resolved``
    maps a method's name to its options already resolved and validated for ``problem``
    (as :func:`solve`'s; the caller has checked the file's default method), which are
    trusted. ``time_limit`` (seconds; default the file's) bounds each method's solve, not
    the whole comparison.

    A method that fails with a :class:`TrajoptError` other than a bad problem, or that
    rejects the problem through its own options check (a :class:`ProblemError` on a field
    ``method.<name>...``, e.g. a team too large for the NLP), still yields a result (status
    ``error``, the reason in its message) so that the comparison is complete.
    """
    if not isinstance(problem, Problem):
        problem = load(problem)
    resolved = dict(resolved or {})
    if not resolved:
        planners.check_default(problem)
    names = methods_ or methods(problem.family)
    out = []
    for name in names:
        try:
            if name not in resolved:
                resolved[name] = planners.resolve_options(
                    problem, planners.get(problem.family, name), (options or {}).get(name))
            out.append(solve(problem, name, progress=progress, on_step=on_step,
                             time_limit=time_limit, resolved=resolved[name]))
        except ProblemError as e:
            if not (e.field or "").startswith(f"method.{name}"):
                raise  # the problem itself is bad: no method can run it
            r = planners.failed(problem, name, f"rejected: {e.message} (fix: {e.fix})", 0.0)
            evaluate(r)
            out.append(r)
        except TrajoptError as e:
            r = planners.failed(problem, name, str(e), 0.0)
            evaluate(r)
            out.append(r)
    score_in_objectives(problem, out, resolved)
    return out


def score_in_objectives(problem: Problem, results: list[Result],
                        resolved: dict[str, planners.ResolvedOptions] | None = None) -> None:
    """Score every result in the objective of each method of the family that declares
    one (:attr:`trajopt.planners.Method.score`, e.g. ``nlp``), with that method's options
    from the file (``resolved[name]`` when they were resolved without overrides), stored
    as ``summary["<method>_objective"]``, so that methods compare in the same objective."""
    for m in planners.methods(problem.family):
        if m.score is None:
            continue
        opts = (resolved or {}).get(m.name)
        if opts is None or opts.overridden or not opts.trusted_for(problem, m.name):
            try:
                opts = planners.resolve_options(problem, m, None)
            except ProblemError:  # the method does not take this problem: nothing to score
                continue
        for r in results:
            if r.x is not None or r.q is not None:
                r.summary[f"{m.name}_objective"] = float(m.score(r, opts))


# -- track: plan, retime, fly, judge (``trajopt track``) ----------------------------------

#: Families whose plans :func:`track` flies as free rigid bodies in MuJoCo (the plan's
#: torques applied: :func:`trajopt.tracking.mujoco_bodies.fly_plan`); a problem of another
#: family is flown as a tracking problem (:func:`trajopt.families.tracking.as_tracking`).
BODY_FAMILIES = ("attitudes",)
#: What flies a tracking problem's plan (:func:`track`'s ``sim``; default the file's ``[sim]
#: engine``, else ``double_integrator``).
TRACK_ENGINES: tuple[str, ...] = tuple(ENGINES)
#: The quadrotors of a MuJoCo flight (:func:`track`'s ``airframe``).
TRACK_AIRFRAMES: tuple[str, ...] = tuple(AIRFRAMES)
#: The method that plans, retimes with toppra and flies the PID tracker.
TRACK_METHOD = "pid"
#: The arguments of :func:`track` that are options of :data:`TRACK_METHOD` of that name.
TRACK_OPTIONS = ("seed", "sim", "airframe")

#: How a caller spells an argument of :func:`check_track` in the errors it gets:
#: ``spell(name, value)``, value None for the argument alone.
Spelling = Callable[[str, "str | None"], str]


def keyword(name: str, value: str | None = None) -> str:
    """An argument as a Python call spells it (``sim``, ``sim='mujoco'``): the default
    :data:`Spelling` of :func:`check_track`'s errors."""
    return name if value is None else f"{name}={value!r}"


@dataclass(frozen=True)
class Flight:
    """What :func:`track` flies, checked before any work (:func:`check_track`).

    Attributes
    ----------
    problem
        What is solved: a tracking problem (:data:`TRACK_METHOD` plans, retimes and flies
        it), or, with ``bodies``, the problem whose plan is flown as free rigid bodies.
    options
        The resolved options of that solve (:data:`TRACK_METHOD`'s, or the plan's method's).
    bodies
        Whether the plan is flown as free rigid bodies in MuJoCo (:data:`BODY_FAMILIES`).
    """

    problem: Problem
    options: planners.ResolvedOptions
    bodies: bool


def check_track(problem: Problem | str | Path, method: str | None = None, *,
                seed: int | None = None, sim: str | None = None, airframe: str | None = None,
                spell: Spelling = keyword) -> Flight:
    """Load and validate what :func:`track` would fly, without flying it.

    Parameters are :func:`track`'s; ``spell`` is how the caller spells them in the errors
    (default :func:`keyword`; the CLI's are flags, ``--sim mujoco``).

    Raises
    ------
    ProblemError
        For a bad problem, a family :func:`track` does not fly, an argument the problem's
        flight does not take (``method`` for a tracking flight, ``seed`` or ``airframe``
        for free bodies, ``sim`` other than ``mujoco`` for them), or a bad option; an
        argument's error names it (``spell(name)``) and the problem as given.
    SolverNotFound
        For an unknown ``method``, or MuJoCo asked for and not installed.
    """
    p = problem if isinstance(problem, Problem) else load(problem)
    given = p.source if isinstance(problem, Problem) else str(problem)
    if p.family in BODY_FAMILIES:
        return _check_bodies(p, given, method, sim, {"seed": seed, "airframe": airframe},
                             spell)
    if method:
        raise ProblemError(f"{spell('method', None)} picks the attitude planner of an "
                           "attitudes file", file=given, field=spell("method", None),
                           fix="leave it out: a tracking file names its plan in [plan]")
    tp = as_tracking(p)
    args = {k: v for k, v in zip(TRACK_OPTIONS, (seed, sim, airframe), strict=True)
            if v is not None}
    with _track_errors(tp, given, args, spell):
        return Flight(tp, _resolved(tp, TRACK_METHOD, args, None), bodies=False)


def _check_bodies(p: Problem, given: str | None, method: str | None, sim: str | None,
                  quadrotor_only: dict[str, Any], spell: Spelling) -> Flight:
    """:func:`check_track` of a problem flown as free bodies: only in MuJoCo, without the
    quadrotor arguments, its plan's options resolved."""
    if sim != "mujoco":
        raise ProblemError(f"is a '{p.family}' problem: its plan is flown only on free rigid "
                           "bodies in MuJoCo", file=p.source or given, field=spell("sim", None),
                           fix=f"add {spell('sim', 'mujoco')} (pip install -e '.[sim]')")
    for name, value in quadrotor_only.items():
        if value is not None:
            raise ProblemError(f"{spell(name, None)} applies to quadrotor flights only",
                               file=p.source or given, field=spell(name, None),
                               fix=f"leave {spell(name, None)} out for an attitudes file")
    from trajopt.tracking.mujoco_sim import require

    require(spell("sim", None))
    return Flight(p, _resolved(p, method, {}, None), bodies=True)


@contextlib.contextmanager
def _track_errors(p: Problem, given: str | None, args: Mapping[str, Any],
                  spell: Spelling) -> Iterator[None]:
    """A bad value of an argument of :func:`track` (an option of :data:`TRACK_METHOD`) is
    reported on the argument, naming the problem as given; any other error names the
    problem's file."""
    try:
        yield
    except ProblemError as e:
        key = (e.field or "").removeprefix(f"method.{TRACK_METHOD}.")
        if key in args:
            e = ProblemError(e.message, file=given, field=spell(key, None), fix=e.fix)
        raise e.located(p.source or given) from None


def track(problem: Problem | str | Path | Flight, method: str | None = None, *,
          seed: int | None = None, sim: str | None = None, airframe: str | None = None,
          progress: bool | Progress = False, on_step: StepHook | None = None,
          time_limit: float | None = None) -> Result:
    """Plan ``problem``, retime the plan with toppra, fly it, and judge the flight
    (``trajopt track``).

    Parameters
    ----------
    problem
        A tracking problem (its ``[plan]``: waypoints, or a positions planner), a positions
        problem (its plan flown with the default limits and gains and no disturbances), or
        an attitudes problem (its plan's torques applied to free rigid bodies in MuJoCo,
        ``sim="mujoco"``); as a :class:`Problem`, a path or a bundled name. Or the
        :class:`Flight` of :func:`check_track`, trusted (then no other argument but
        ``progress``, ``on_step`` and ``time_limit``).
    method
        Attitudes problems only: the method that plans the torques (default: the file's,
        else the family's).
    seed
        Seed of the flight's disturbances and noise (default: the file's ``[sim] seed``;
        -1: a fresh one each run).
    sim
        What flies a tracking plan, one of :data:`TRACK_ENGINES` (default: the file's
        ``[sim] engine``): ``double_integrator`` (the point-mass model with the PID
        tracker) or ``mujoco`` (quadrotor rigid bodies, the ``[sim]`` extra).
    airframe
        The quadrotor of a MuJoCo flight, one of :data:`TRACK_AIRFRAMES`.
    progress, on_step
        As for :func:`solve`.
    time_limit
        Wall-clock budget, seconds, of the plan and the flight of a tracking problem
        (default: the file's); of the plan only for free bodies.

    Returns
    -------
    Result
        The judged flight: ``x`` the flown positions (m) at times ``t`` (s), ``arrays`` the
        reference ``x_ref`` and commands (docs/tracking.md), ``parts["plan"]`` the plan
        when a planner made it, method ``pid``; for free bodies, ``q`` the flown
        attitudes (scalar-last) at the plan's times, method ``<plan method>-mujoco``,
        ``parts["plan"]`` the judged plan.

    Raises
    ------
    ProblemError, SolverNotFound
        As :func:`check_track`, before any work.
    """
    if isinstance(problem, Flight):
        if (method, seed, sim, airframe) != (None, None, None, None):
            raise ValueError("a checked Flight is flown as it was checked: pass no method, "
                             "seed, sim or airframe with it")
        flight = problem
    else:
        flight = check_track(problem, method, seed=seed, sim=sim, airframe=airframe)
    p = flight.problem
    if flight.bodies:
        from trajopt.tracking.mujoco_bodies import fly_plan

        plan = solve(p, flight.options.method.name, progress=progress, on_step=on_step,
                     time_limit=time_limit, resolved=flight.options)
        result = fly_plan(plan)
        evaluate(result)
        return result
    with _track_errors(p, p.source, {}, keyword):
        return solve(p, TRACK_METHOD, progress=progress, on_step=on_step,
                     time_limit=time_limit, resolved=flight.options)
