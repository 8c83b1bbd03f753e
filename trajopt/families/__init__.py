"""Problem families and their one registry.

Each package ``trajopt.families.<name>`` defines the family's
:class:`~trajopt.models.problem.Problem` subclass and one :class:`Family` instance,
``FAMILY``, that says everything the rest of trajopt asks of a family: how to parse its
file, its ``[generate]`` kinds and team limit, what its state is (and how it runs between
samples), and the initial state of a problem. The loader, the result, the results of
failed and time-limited solves (:func:`trajopt.planners.failed`) and the recorder ask
:func:`get` / :func:`of`, never a family's name.

The judge and the recorder sit above the families (they must not import planners, and
families must not import them): they keep their own per-family implementations, looked
up by the same name, in :func:`trajopt.metrics.measure_for` and
:func:`trajopt.record.recorder_for` (docs/architecture.md, "How to add a family").
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import numpy as np

from trajopt.core.plugins import Registry
from trajopt.models.problem import Problem
from trajopt.models.state import StateKind

if TYPE_CHECKING:
    from trajopt.io.reader import Reader

#: A ``[generate]`` kind: reader over the table -> TOML-like data in the file's units.
Generator = Callable[["Reader"], dict[str, Any]]

#: Team size of a family that does not set :attr:`Family.max_agents`.
DEFAULT_MAX_AGENTS = 500


class InitialState(NamedTuple):
    """The state a problem starts in (what a failed or time-limited solve returns)."""

    states: np.ndarray  #: (n, c): ``x`` (n, d) metres / unit vectors, or ``q`` (n, 4)
    key: str  #: ``"x"`` or ``"q"``: the :class:`~trajopt.models.result.Result` field
    radii: np.ndarray | None  #: physical radii r* (n,), metres, or None
    safety_radii: np.ndarray | None  #: safety radii r* + E (n,), metres, or None


class MemoryEstimate(NamedTuple):
    """Arrays a solve would hold (:meth:`Family.memory_estimates`)."""

    bytes: float  #: estimated size, bytes (a float: no overflow for absurd sizes)
    what: str  #: what they are, for the message ("the trajectory of 100 agents ...")
    field: str  #: the field to change
    fix: str  #: how to make them smaller


class Family(ABC):
    """What a problem family provides. Subclass it once per family and put one instance,
    ``FAMILY = register(MyFamily())``, in the family's package (:func:`get` finds it
    there), or :func:`register` an instance from anywhere.

    Class attributes
    ----------------
    name
        The file's ``family = "<name>"``; also the key of the family's planners,
        judge (:mod:`trajopt.metrics`) and recorder (:mod:`trajopt.record`).
    problem_type
        The family's :class:`~trajopt.models.problem.Problem` subclass; its class
        attribute ``state`` is the family's :attr:`state`.
    generators
        ``[generate]`` kinds (docs/problem-format.md, "Generated problems").
    max_agents
        Largest team a file may hold (``TRAJOPT_MAX_AGENTS`` overrides every family).
    """

    name: ClassVar[str]
    problem_type: ClassVar[type[Problem]] = Problem
    generators: ClassVar[Mapping[str, Generator]] = MappingProxyType({})
    max_agents: ClassVar[int] = DEFAULT_MAX_AGENTS

    @property
    def state(self) -> StateKind:
        """The kind of per-agent state (``key`` "x" or "q", how it interpolates)."""
        return self.problem_type.state

    @abstractmethod
    def parse(self, reader: Reader, common: dict[str, Any]) -> Problem:
        """Build the family's problem from a file: ``reader`` over the whole document,
        ``common`` the header fields (``name, family, title, description, source,
        method, time_limit, options``) to pass to the problem class."""

    @abstractmethod
    def initial_state(self, problem: Problem) -> InitialState:
        """The states at t = 0, with the radii the metrics use (None where the family has
        none)."""

    def state_floats(self, problem: Problem) -> int:
        """Numbers per agent and step of a trajectory (the loader's memory estimate):
        the state and whatever planners keep beside it. Default: the problem's ``dim``."""
        return int(getattr(problem, "dim", 3))

    def memory_estimates(self, problem: Problem) -> list[MemoryEstimate]:
        """The arrays a solve of ``problem`` holds whatever its method (the loader refuses
        a problem whose estimate passes :func:`trajopt.core.limits.max_memory_bytes`;
        each method's ``validate`` estimates its own program). Default: the trajectory,
        every agent's :meth:`state_floats` at each of ``max_steps + 1`` samples."""
        n, steps = getattr(problem, "n", None), getattr(problem, "max_steps", None)
        if not isinstance(n, int) or not isinstance(steps, int):
            return []
        return [MemoryEstimate(8.0 * n * (steps + 1.0) * self.state_floats(problem),
                               f"the trajectory of {n} agents over max_steps = {steps} steps",
                               "consensus.max_steps", "lower consensus.max_steps")]

    def __repr__(self) -> str:
        return f"<family {self.name!r}>"


#: Every known family, by name: the bundled ones join it from their packages
#: (``FAMILY = register(MyFamily())`` in ``trajopt/families/<name>/__init__.py``), found by
#: the one scan of :class:`~trajopt.core.plugins.Registry`.
FAMILIES: Registry[Family] = Registry("problem family", __name__)


def register(family: Family) -> Family:
    """Make ``family`` known under ``family.name`` (replacing a family of that name);
    returns it. A bundled family's package calls it for its ``FAMILY``; a family outside
    trajopt calls it from anywhere."""
    if not isinstance(family, Family):
        raise TypeError(f"{family!r} is not a trajopt.families.Family")
    return FAMILIES.add(family)


def unregister(name: str) -> None:
    """Forget a family added with :func:`register` (tests)."""
    FAMILIES.remove(name)


def names() -> list[str]:
    """Names of the problem families this installation knows, sorted."""
    return sorted(FAMILIES)


def find(name: str) -> Family | None:
    """The family called ``name``, or None when there is none."""
    return FAMILIES.get(name) if isinstance(name, str) else None


def get(name: str) -> Family:
    """The family called ``name``; KeyError (naming the known ones) when there is none."""
    family = find(name)
    if family is None:
        raise KeyError(f"no problem family {name!r}; known: {', '.join(names())}")
    return family


def of(problem: Problem) -> Family:
    """The family of ``problem`` (``problem.family``)."""
    return get(problem.family)
