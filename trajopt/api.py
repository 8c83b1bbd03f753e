"""The public Python API: load a problem, check it, solve it, compare its methods."""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajopt import planners
from trajopt.core.errors import ProblemError, TrajoptError
from trajopt.core.progress import Progress, StepHook
from trajopt.io.loader import load, parse_data
from trajopt.metrics import evaluate
from trajopt.models.problem import Problem
from trajopt.models.result import Result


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
          file: str | Path | None = None, name: str = "problem") -> Checked:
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

    Returns
    -------
    Checked
        The problem, the resolved options of each method that takes it, and why each
        other one declines it.

    Raises
    ------
    ProblemError
        For a bad problem, a ``[method] default`` that is no method of its family, or a
        bad option (its field ``method.<name>.<key>``).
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
            if e.field != f"method.{m.name}":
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
          time_limit: float | None = None, **options: Any) -> Result:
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
    **options
        Method options overriding the file's ``[method.<name>]`` table.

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
    planners.check_default(problem)
    prog = progress if isinstance(progress, Progress) else Progress(enabled=bool(progress))
    if on_step is not None:
        prog.on_step = on_step
    result = planners.run(problem, method, options=options, progress=prog,
                          time_limit=time_limit)
    evaluate(result)
    return result


def methods(family: str) -> list[str]:
    """Names of the methods of ``family``, default first."""
    return [m.name for m in planners.methods(family)]


def compare(problem: Problem | str | Path, methods_: list[str] | None = None, *,
            progress: bool = False, on_step: StepHook | None = None,
            options: dict[str, dict[str, Any]] | None = None,
            time_limit: float | None = None) -> list[Result]:
    """Solve ``problem`` with every method of its family (or ``methods_``); one result each.

    ``on_step`` receives the states of every method in turn (see :func:`solve`); each
    :class:`~trajopt.core.progress.StepState` names its method. ``options`` maps a method's name
    to option overrides for it (as the keyword arguments of :func:`solve`). ``time_limit``
    (seconds; default the file's) bounds each method's solve, not the whole comparison.

    A method that fails with a :class:`TrajoptError` other than a bad problem, or that
    rejects the problem through its own options check (a :class:`ProblemError` on a field
    ``method.<name>...``, e.g. a team too large for the NLP), still yields a result (status
    ``error``, the reason in its message) so that the comparison is complete.
    """
    if not isinstance(problem, Problem):
        problem = load(problem)
    planners.check_default(problem)
    names = methods_ or methods(problem.family)
    out = []
    for name in names:
        try:
            out.append(solve(problem, name, progress=progress, on_step=on_step,
                             time_limit=time_limit, **(options or {}).get(name, {})))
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
    score_in_objectives(problem, out)
    return out


def score_in_objectives(problem: Problem, results: list[Result]) -> None:
    """Score every result in the objective of each method of the family that has one (a
    planner module's ``score(result, options) -> float``, e.g. ``nlp``), stored as
    ``summary["<method>_objective"]``, so that methods compare in the same objective."""
    import sys

    for m in planners.methods(problem.family):
        scorer = getattr(sys.modules.get(m.run.__module__), "score", None)
        if scorer is None:
            continue
        try:
            opts = planners.resolve_options(problem, m, None)
        except ProblemError:  # the method does not take this problem: no objective to score
            continue
        for r in results:
            if r.x is not None or r.q is not None:
                r.summary[f"{m.name}_objective"] = float(scorer(r, opts))
