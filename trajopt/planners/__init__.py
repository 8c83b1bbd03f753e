"""Methods by family: a registry that planners join with :func:`register`.

A planner module lives in this package (``trajopt/planners/<family>_<method>.py``); it is
imported on first use, so adding a method needs no edit here. A method is a function
``run(problem, options, progress) -> Result`` plus its option defaults; the options a user
may set are exactly the keys of ``defaults`` (file ``[method.<name>]`` table, then keyword
arguments of :func:`trajopt.solve`).

A planner module may also define ``validate(problem, options) -> None``, which raises
:class:`~trajopt.core.errors.ProblemError` (or
:class:`~trajopt.core.errors.SolverNotFound`) for option
values the method cannot run with (an unknown mode, an out-of-range angle, a solver that is
not installed). :func:`resolve_options` calls it, so ``trajopt check`` rejects exactly what
``trajopt solve`` would, before any work.
"""

from __future__ import annotations

import difflib
import importlib
import pkgutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from trajopt import families
from trajopt.backends import SolveStatus
from trajopt.core import deadline
from trajopt.core.errors import ProblemError, SolverError, SolverNotFound
from trajopt.core.progress import Progress
from trajopt.models.problem import Problem
from trajopt.models.result import Outcome, Result

Run = Callable[[Problem, dict[str, Any], Progress], Result]


@dataclass(frozen=True)
class Method:
    """A registered method of one family."""

    family: str
    name: str
    run: Run
    defaults: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    description: str = ""
    #: lower sorts first when choosing a family's default method
    priority: int = 100
    #: False for a baseline that plans no avoidance (positions ``consensus``): it is
    #: compared, but its collisions do not fail a comparison
    avoids: bool = True


_REGISTRY: dict[tuple[str, str], Method] = {}
_LOADED = False


def register(family: str, name: str, *, defaults: Mapping[str, Any] | None = None,
             description: str = "", priority: int = 100, avoids: bool = True
             ) -> Callable[[Run], Run]:
    """Decorator: register ``run`` as method ``name`` of ``family`` (``avoids=False`` for a
    baseline without avoidance)."""

    def deco(run: Run) -> Run:
        _REGISTRY[(family, name)] = Method(family, name, run,
                                           MappingProxyType(dict(defaults or {})),
                                           description or (run.__doc__ or "").strip()
                                           .split("\n")[0], priority, avoids)
        return run

    return deco


def check_solver(method: str, options: Mapping[str, Any], *, key: str = "solver",
                 kind: str = "conic", cones: Sequence[str] = ()) -> None:
    """For a planner's ``validate``: the backend named by ``options[key]`` exists, is
    installed and accepts ``cones``; otherwise :class:`SolverNotFound` naming the field
    ``method.<method>.<key>`` and the solvers that would do."""
    from trajopt.backends import get_backend

    try:
        get_backend(str(options[key]), kind=kind, cones=cones)
    except SolverNotFound as e:
        raise SolverNotFound(f"field 'method.{method}.{key}': {e}") from None


def outcome_of(status: SolveStatus) -> Outcome:
    """The planner outcome of a solver status, the one mapping every planner uses:
    ``optimal`` and ``inaccurate`` (a vetted point: :func:`trajopt.backends.finish`) are
    ``converged``, ``infeasible`` is ``infeasible``, every other status (``max_iter``,
    ``unbounded``, ``error``) is ``error``. A planner may still judge a converged answer
    (a plan that enters a cone between knots is an ``error``) or retry a failed one; a
    per-step planner treats ``error`` as a failed step (holding still) before it ends the
    run."""
    if status.ok:
        return Outcome.CONVERGED
    return Outcome.INFEASIBLE if status == SolveStatus.INFEASIBLE else Outcome.ERROR


def nlp_backend(method: str, options: Mapping[str, Any], key: str = "solver") -> Any:
    """The NLP backend named by ``options[key]`` (a :class:`trajopt.backends.Backend` of
    kind ``nlp``), checked as :func:`check_solver` does."""
    from trajopt.backends import get_backend

    check_solver(method, options, key=key, kind="nlp")
    return get_backend(str(options[key]), kind="nlp")


def check_range(method: str, options: Mapping[str, Any], key: str, *,
                lo: float | None = None, hi: float | None = None, lo_open: bool = False,
                hi_open: bool = False, example: Any = None, why: str = "") -> None:
    """For a planner's ``validate``: ``options[key]`` lies in the interval from ``lo`` to
    ``hi`` (closed unless ``lo_open`` / ``hi_open``; None: unbounded); otherwise a
    :class:`ProblemError` naming ``method.<method>.<key>``, the interval and an example.
    Upper bounds on counts (knots, look-ahead steps, iterations) keep a run's work and
    memory bounded; ``why`` says what the bound protects."""
    v = options[key]
    below = lo is not None and (v <= lo if lo_open else v < lo)
    above = hi is not None and (v >= hi if hi_open else v > hi)
    if not (below or above) and v == v:
        return
    left = "-inf" if lo is None else f"{lo:g}"
    right = "inf" if hi is None else f"{hi:g}"
    interval = ("(" if lo_open or lo is None else "[") + f"{left}, {right}" + (
        ")" if hi_open or hi is None else "]")
    raise ProblemError(f"is {v:g}, must be in {interval}" + (f" ({why})" if why else ""),
                       field=f"method.{method}.{key}",
                       fix=f"e.g. {key} = {example!r}" if example is not None else
                       f"use a value in {interval}")


def _load_all() -> None:
    global _LOADED
    if _LOADED:
        return
    for m in pkgutil.iter_modules(__path__):
        if not m.name.startswith("_"):
            importlib.import_module(f"{__name__}.{m.name}")
    _LOADED = True


def methods(family: str) -> list[Method]:
    """The methods of ``family``, default first."""
    _load_all()
    return sorted((m for (f, _), m in _REGISTRY.items() if f == family),
                  key=lambda m: (m.priority, m.name))


def get(family: str, name: str | None) -> Method:
    """The method ``name`` of ``family`` (its default when ``name`` is None or empty)."""
    ms = methods(family)
    if not ms:
        raise SolverNotFound(f"family '{family}' has no methods installed")
    if not name:
        return ms[0]
    for m in ms:
        if m.name == name:
            return m
    raise SolverNotFound(f"family '{family}' has no method '{name}'; available: "
                         + ", ".join(m.name for m in ms))


def check_default(problem: Problem) -> None:
    """The problem file's ``[method] default`` names an installed method of its family:
    else a :class:`ProblemError` naming the file and the field ``method.default``.

    :func:`trajopt.api.solve`, :func:`~trajopt.api.compare`, ``trajopt check`` and the
    sweep call it after loading (the loader reads the name; the planners know the methods).
    """
    name = getattr(problem, "method", None)
    if not name:
        return
    known = [m.name for m in methods(problem.family)]
    if known and name not in known:
        close = difflib.get_close_matches(name, known, n=1)
        raise ProblemError(f"'{name}' is not a method of family '{problem.family}'",
                           file=problem.source, field="method.default",
                           fix=(f"did you mean '{close[0]}'? " if close else "")
                           + "one of: " + ", ".join(known))


def _check_number(v: Any, default: Any, *, file: Any, field: str) -> None:
    """Every number option: finite and within :data:`~trajopt.core.limits.MAX_MAGNITUDE` (an
    integer within :data:`~trajopt.core.limits.MAX_INT`); a planner's ``validate`` then checks
    its range."""
    from trajopt.core.limits import MAX_INT, MAX_MAGNITUDE

    if isinstance(v, bool) or not isinstance(v, int | float):
        return
    key = field.rsplit(".", 1)[-1]
    if isinstance(v, int) and abs(v) > MAX_INT:
        raise ProblemError(f"is an integer of {len(str(abs(v)))} digits, too large here",
                           file=file, field=field, fix=f"e.g. {key} = {default!r}")
    if v != v or abs(v) == float("inf"):
        raise ProblemError(f"is {v}, not a finite number", file=file, field=field,
                           fix=f"e.g. {key} = {default!r}")
    if abs(v) > MAX_MAGNITUDE:
        raise ProblemError(f"is {v:g}, beyond the largest magnitude trajopt takes "
                           f"({MAX_MAGNITUDE:g})", file=file, field=field,
                           fix=f"e.g. {key} = {default!r}")


def resolve_options(problem: Problem, method: Method, overrides: Mapping[str, Any] | None
                    ) -> dict[str, Any]:
    """Merge the method's defaults, the file's ``[method.<name>]`` table and ``overrides``;
    an unknown key is a :class:`ProblemError` naming the field."""
    opts = dict(method.defaults)
    for source, table in (("file", problem.method_options(method.name)),
                          ("argument", overrides or {})):
        for k, v in table.items():
            if k not in method.defaults:
                known = ", ".join(sorted(method.defaults)) or "none"
                raise ProblemError(f"'{k}' is not an option of method '{method.name}'",
                                   file=problem.source if source == "file" else None,
                                   field=f"method.{method.name}.{k}",
                                   fix=f"options of '{method.name}': {known}")
            d = method.defaults[k]
            if d is not None and not isinstance(v, type(d)) and not (
                    isinstance(d, float) and isinstance(v, int) and not isinstance(v, bool)):
                raise ProblemError(f"must be {type(d).__name__}, not {type(v).__name__}",
                                   file=problem.source if source == "file" else None,
                                   field=f"method.{method.name}.{k}",
                                   fix=f"e.g. {k} = {d!r}")
            _check_number(v, d, file=problem.source if source == "file" else None,
                          field=f"method.{method.name}.{k}")
            opts[k] = float(v) if isinstance(d, float) else v
    for k in problem.options:
        if k not in {m.name for m in methods(problem.family)}:
            raise ProblemError(f"'{k}' is not a method of family '{problem.family}'",
                               file=problem.source, field=f"method.{k}",
                               fix="methods: " + ", ".join(
                                   m.name for m in methods(problem.family)))
    module = sys.modules.get(method.run.__module__)
    if getattr(problem, "network", None) is not None and not getattr(module, "NETWORK", False):
        raise ProblemError(f"method '{method.name}' does not model [network] (switching "
                           "graphs, range, message loss)",
                           file=problem.source, field=f"method.{method.name}",
                           fix="use a method that does (" + ", ".join(
                               m.name for m in methods(problem.family)
                               if getattr(sys.modules.get(m.run.__module__), "NETWORK", False))
                           + "), or remove [network]")
    validate = getattr(module, "validate", None)
    if validate is not None:
        try:
            validate(problem, opts)
        except ProblemError as e:
            raise e.located(problem.source) from None
        except SolverNotFound as e:
            raise SolverNotFound(f"{problem.source or '<problem>'}: {e}") from None
    return opts


def run(problem: Problem, method: str | None = None, *, options: Mapping[str, Any] | None = None,
        progress: Progress | None = None, time_limit: float | None = None) -> Result:
    """Run ``method`` (the file's default, else the family's) on ``problem``: its options
    resolved and validated, inside its time budget, unjudged (``result.summary`` empty).

    This is how a planner composes another (a warm start, the tracker's plan) and what
    :func:`trajopt.api.solve` judges. ``time_limit`` (seconds; default the file's
    ``[method] time_limit``) returns a ``stalled`` result with the states reported so far
    when it runs out; inside another run the enclosing budget applies too. A
    :class:`SolverError` gives an ``error`` result holding the initial state; a
    :class:`ProblemError` is raised naming the problem's file.
    """
    m = get(problem.family, method or problem.method or None)
    opts = resolve_options(problem, m, options)
    prog = progress if progress is not None else Progress(enabled=False)
    prog.method = m.name
    prog.desc = prog.desc or f"{problem.name} {m.name}"  # until the planner names its phase
    limit = time_limit if time_limit is not None else getattr(problem, "time_limit", None)
    budget = deadline.Deadline(limit)
    t0 = time.perf_counter()
    result: Result | None = None
    try:
        with budget.activate(), prog.activate():
            result = m.run(problem, opts, prog)
    except ProblemError as e:
        raise e.located(problem.source) from None
    except deadline.TimeLimitReached as e:
        result = partial(problem, m.name, prog, str(e), time.perf_counter() - t0)
    except SolverError as e:
        result = failed(problem, m.name, str(e), time.perf_counter() - t0)
    finally:  # the progress's last line counts the result's steps, as its summary does
        prog.close(steps=None if result is None else result.stats.get("steps"))
    result.stats.update(budget.counts.summary())
    return result


def partial(problem: Problem, method: str, prog: Progress, message: str, wall: float
            ) -> Result:
    """The result of a run stopped by its time limit: the states the planner reported
    so far (``progress.report``; the initial state when it reported none), outcome
    ``stalled``, the targets it gave its progress bar."""
    got = prog.samples()
    x0, kind, radii, safety = families.of(problem).initial_state(problem)
    if got is None or got[1] != kind:
        t, states = np.zeros(1), np.asarray(x0, float)[None]
    else:
        t, _, states = got
    K = states.shape[0]
    target = prog.target if prog.target is not None and prog.target.shape == states.shape[1:] \
        else None
    return Result(problem=problem, method=method, outcome=Outcome.STALLED, t=t,
                  targets=target, radii=radii, safety_radii=safety, solve_wall_s=wall,
                  message=f"{message} after {K - 1} steps; the result holds the states "
                  "computed until then", stats={"steps": K - 1, "time_limited": True},
                  **{kind: states})


def failed(problem: Problem, method: str, message: str, wall: float) -> Result:
    """A result holding only the initial state, for a run that failed."""
    x0, kind, radii, safety = families.of(problem).initial_state(problem)
    return Result(problem=problem, method=method, outcome=Outcome.ERROR, t=np.zeros(1),
                  radii=radii, safety_radii=safety, solve_wall_s=wall, message=message,
                  **{kind: x0[None]})
