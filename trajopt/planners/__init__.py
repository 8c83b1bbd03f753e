"""Methods by family: declared :class:`Method` objects in one registry (:data:`METHODS`).

A planner module lives in this package (``trajopt/planners/<family>_<method>.py``) and
ends with ``METHOD = register(Method(...))``: its run function, option defaults and
validator, whether it models ``[network]``, the safety rule it guarantees, its score and
whether it avoids (:class:`Method`). The registry scans this package on first use, so
adding a method needs no edit here; a method outside trajopt calls :func:`register` from
anywhere. The options a user may set are exactly the keys of ``defaults`` (file
``[method.<name>]`` table, then keyword arguments of :func:`trajopt.solve`).

:func:`resolve_options` merges and validates them once per solve (the method's
``validate`` raises :class:`~trajopt.core.errors.ProblemError` or
:class:`~trajopt.core.errors.SolverNotFound` for values it cannot run with: an unknown
mode, an out-of-range angle, a solver that is not installed), so ``trajopt check`` rejects
exactly what ``trajopt solve`` would, before any work; :func:`run` trusts the
:class:`ResolvedOptions` it returns.
"""

from __future__ import annotations

import difflib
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
from trajopt.core.plugins import Registry
from trajopt.core.progress import Progress
from trajopt.models.problem import Problem
from trajopt.models.result import Guarantee, Outcome, Result

Run = Callable[[Problem, dict[str, Any], Progress], Result]
#: A method's options check: ``validate(problem, options)`` raises ProblemError (or
#: SolverNotFound) for values it cannot run with; returns None.
Validate = Callable[[Problem, dict[str, Any]], None]
#: A method's objective, scored on any result of its family (``compare`` puts it in the
#: summaries as ``<method>_objective``): ``score(result, options) -> float``.
Score = Callable[[Result, Mapping[str, Any]], float]


@dataclass(frozen=True)
class Method:
    """A method of one family: everything the rest of trajopt asks of it, declared in one
    object that its module adds with :func:`register` (docs/architecture.md, "How to add
    a method").

    Attributes
    ----------
    family, name
        The family it solves and its name there (``--method``, ``[method.<name>]``).
    run
        ``run(problem, options, progress) -> Result``: the options resolved and validated
        (:func:`resolve_options`), the result unjudged.
    defaults
        The only options a user may set, with their default values (their types are the
        options' types).
    validate
        ``validate(problem, options)``: raises :class:`ProblemError` (or
        :class:`SolverNotFound`) for values the method cannot run with, before any work
        (None: the types and finiteness checks of :func:`resolve_options` only).
    network
        Whether it models a problem's ``[network]`` (switching graphs, range-limited and
        lossy links, :mod:`trajopt.models.network`); a method that does not declines such
        a problem.
    guarantee
        The safety rule of its family that every trajectory it returns keeps
        (:class:`~trajopt.models.result.Guarantee`; ``NONE`` for a baseline).
    score
        Its objective, scored on any result of the family by ``compare`` (None: none).
    avoids
        False for a baseline that plans no avoidance (positions ``consensus``): it is
        compared, but its collisions do not fail a comparison.
    description
        One line for ``trajopt list`` and the docs (default: the first line of ``run``'s
        docstring).
    priority
        Lower sorts first; the lowest is the family's default method.
    """

    family: str
    name: str
    run: Run
    defaults: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    validate: Validate | None = None
    network: bool = False
    guarantee: Guarantee = Guarantee.NONE
    score: Score | None = None
    avoids: bool = True
    description: str = ""
    priority: int = 100

    def __post_init__(self) -> None:
        object.__setattr__(self, "defaults", MappingProxyType(dict(self.defaults)))
        object.__setattr__(self, "guarantee", Guarantee(self.guarantee))
        if not self.description:
            object.__setattr__(self, "description",
                               (self.run.__doc__ or "").strip().split("\n")[0])
        if not self.avoids and self.guarantee != Guarantee.NONE:
            raise ValueError(f"method '{self.name}' plans no avoidance (avoids=False), so "
                             f"it cannot guarantee {self.guarantee.value}")


#: Every method, by (family, name): each planner module of this package joins it with
#: :func:`register`, found by the one scan of :class:`~trajopt.core.plugins.Registry`.
METHODS: Registry[Method] = Registry("method", __name__, key=lambda m: (m.family, m.name))


def register(method: Method) -> Method:
    """Make ``method`` known as method ``method.name`` of ``method.family`` (replacing one
    of that name); returns it, so that a planner module ends with
    ``METHOD = register(Method(...))``."""
    if not isinstance(method, Method):
        raise TypeError(f"{method!r} is not a trajopt.planners.Method")
    return METHODS.add(method)


def unregister(family: str, name: str) -> None:
    """Forget method ``name`` of ``family`` (tests)."""
    METHODS.remove((family, name))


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


def methods(family: str) -> list[Method]:
    """The methods of ``family``, default first."""
    return sorted((m for m in METHODS.values() if m.family == family),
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


class ResolvedOptions(dict[str, Any]):
    """A method's options for one problem, merged and validated once
    (:func:`resolve_options`): what :func:`run` and :func:`trajopt.api.solve` trust
    without checking again. A read-only ``dict`` ``{option: value}`` (it serialises, hashes
    into a sweep's run keys and compares as the plain dict it holds); ``problem`` and
    ``method`` are what it was resolved for (a run of another problem or method resolves
    again), ``overridden`` whether any value came from ``overrides``."""

    __slots__ = ("method", "overridden", "problem")

    def __init__(self, problem: Problem, method: Method, values: Mapping[str, Any],
                 overridden: bool) -> None:
        super().__init__(values)
        self.problem = problem
        self.method = method
        self.overridden = overridden

    def trusted_for(self, problem: Problem, method: str | None) -> bool:
        """Whether these options were resolved for ``problem`` and for the method named
        ``method`` (None: whichever they were resolved for)."""
        return self.problem is problem and method in (None, "", self.method.name)

    def _read_only(self, *args: Any, **kwargs: Any) -> None:
        raise TypeError("resolved options are read-only: resolve them again with the "
                        "overrides (trajopt.planners.resolve_options)")

    __setitem__ = __delitem__ = __ior__ = _read_only  # type: ignore[assignment]
    clear = pop = popitem = setdefault = update = _read_only  # type: ignore[assignment]

    def __reduce__(self) -> tuple[Any, ...]:
        """A pickled or deep-copied copy is the plain dict: trust stays with the problem
        object it was resolved for."""
        return (dict, (dict(self),))

    def __repr__(self) -> str:
        return f"<options of {self.method.family} {self.method.name}: {dict(self)}>"


def resolve_options(problem: Problem, method: Method, overrides: Mapping[str, Any] | None
                    ) -> ResolvedOptions:
    """Merge the method's defaults, the file's ``[method.<name>]`` table and ``overrides``,
    and validate the result once: types and finite numbers, the ``[method.*]`` tables
    naming methods of the family, a ``[network]`` only for a method that models it, then
    the method's own ``validate``. An error is a :class:`ProblemError` naming the file and
    the field (or :class:`SolverNotFound`).

    Returns the :class:`ResolvedOptions` that :func:`run` trusts; the caller checks the
    file's ``[method] default`` once with :func:`check_default` (as
    :func:`trajopt.api.solve` does when it resolves the options itself)."""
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
    family = methods(problem.family)
    for k in problem.options:
        if k not in {m.name for m in family}:
            raise ProblemError(f"'{k}' is not a method of family '{problem.family}'",
                               file=problem.source, field=f"method.{k}",
                               fix="methods: " + ", ".join(m.name for m in family))
    if getattr(problem, "network", None) is not None and not method.network:
        raise ProblemError(f"method '{method.name}' does not model [network] (switching "
                           "graphs, range, message loss)",
                           file=problem.source, field=f"method.{method.name}",
                           fix="use a method that does (" + ", ".join(
                               m.name for m in family if m.network) + "), or remove [network]")
    if method.validate is not None:
        try:
            method.validate(problem, opts)
        except ProblemError as e:
            raise e.located(problem.source) from None
        except SolverNotFound as e:
            raise SolverNotFound(f"{problem.source or '<problem>'}: {e}") from None
    return ResolvedOptions(problem, method, opts, overridden=bool(overrides))


def run(problem: Problem, method: str | None = None, *, options: Mapping[str, Any] | None = None,
        progress: Progress | None = None, time_limit: float | None = None) -> Result:
    """Run ``method`` (the file's default, else the family's) on ``problem``: its options
    resolved and validated, inside its time budget, unjudged (``result.summary`` empty).

    This is how a planner composes another (a warm start, the tracker's plan) and what
    :func:`trajopt.api.solve` judges. ``options`` are overrides of the file's
    ``[method.<name>]`` table, or :class:`ResolvedOptions` resolved for this problem (and
    this ``method``, when one is named), which are trusted: validated once, not again.
    ``time_limit`` (seconds; default the file's ``[method] time_limit``) returns a
    ``stalled`` result with the states reported so far when it runs out; inside another
    run the enclosing budget applies too. A :class:`SolverError` gives an ``error``
    result holding the initial state; a :class:`ProblemError` is raised naming the
    problem's file.
    """
    if isinstance(options, ResolvedOptions) and options.trusted_for(problem, method):
        m, opts = options.method, options
    else:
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
            result = m.run(problem, dict(opts), prog)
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
