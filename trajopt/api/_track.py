"""Track: a problem's plan retimed, flown and judged (``trajopt track``), checked before any
work (:func:`check_track`)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajopt import planners
from trajopt.api._solve import _resolved, solve
from trajopt.core.errors import ProblemError
from trajopt.core.progress import Progress, StepHook
from trajopt.families.tracking import ENGINES, as_tracking
from trajopt.io.loader import load
from trajopt.metrics import evaluate
from trajopt.models.problem import Problem
from trajopt.models.result import Result
from trajopt.tracking.airframes import AIRFRAMES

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
