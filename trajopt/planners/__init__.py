"""Methods by family: a registry that planners join with :func:`register`.

A planner module lives in this package (``trajopt/planners/<family>_<method>.py``); it is
imported on first use, so adding a method needs no edit here. A method is a function
``run(problem, options, progress) -> Result`` plus its option defaults; the options a user
may set are exactly the keys of ``defaults`` (file ``[method.<name>]`` table, then keyword
arguments of :func:`trajopt.solve`).
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from ..errors import ProblemError, SolverNotFound
from ..problem import Problem
from ..progress import Progress
from ..result import Result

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


_REGISTRY: dict[tuple[str, str], Method] = {}
_LOADED = False


def register(family: str, name: str, *, defaults: Mapping[str, Any] | None = None,
             description: str = "", priority: int = 100) -> Callable[[Run], Run]:
    """Decorator: register ``run`` as method ``name`` of ``family``."""

    def deco(run: Run) -> Run:
        _REGISTRY[(family, name)] = Method(family, name, run,
                                           MappingProxyType(dict(defaults or {})),
                                           description or (run.__doc__ or "").strip()
                                           .split("\n")[0], priority)
        return run

    return deco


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
            opts[k] = float(v) if isinstance(d, float) else v
    for k in problem.options:
        if k not in {m.name for m in methods(problem.family)}:
            raise ProblemError(f"'{k}' is not a method of family '{problem.family}'",
                               file=problem.source, field=f"method.{k}",
                               fix="methods: " + ", ".join(
                                   m.name for m in methods(problem.family)))
    return opts
