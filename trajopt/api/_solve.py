"""Check, solve and compare: a problem's methods' options resolved and validated once
(:func:`check`), then trusted by the solves (:func:`solve`, :func:`compare`)."""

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
from trajopt.planners import Method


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
