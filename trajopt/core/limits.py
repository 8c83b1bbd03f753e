"""Input limits: how large a problem file, a team and a planner's arrays may be.

``trajopt check`` and every solve refuse, before any work, a file, a team or a grid
beyond these limits, with a :class:`~trajopt.core.errors.ProblemError` that names the field
and says how to raise the limit (docs/problem-format.md, "Input limits"). Each limit is
raised through an environment variable, read when a file is loaded::

    TRAJOPT_MAX_FILE_MB      size of a problem file, MB                 (default 8)
    TRAJOPT_MAX_AGENTS       vehicles / spacecraft / aircraft per team  (per family)
    TRAJOPT_MAX_MEMORY_GB    estimated size of a planner's arrays, GB   (default 4)

The defaults are sizes whose checks take seconds and whose arrays fit a workstation's
memory; past them a run would take hours or more memory than the machine has, and the
limit or an estimate refuses it up front instead of a ``MemoryError`` half-way (or a
machine that swaps).
"""

from __future__ import annotations

import math
import os

from trajopt.core.errors import ProblemError

#: default for ``TRAJOPT_MAX_FILE_MB``: tomllib reads dense arrays at about 2 MB per CPU second
MAX_FILE_MB = 8.0
#: default for ``TRAJOPT_MAX_MEMORY_GB``: the largest estimated planner array set
MAX_MEMORY_GB = 4.0
#: team size of a file whose family is unknown; each family sets its own default
#: (:attr:`trajopt.families.Family.max_agents`); ``TRAJOPT_MAX_AGENTS`` overrides every family
MAX_AGENTS_OTHER = 500
#: nesting depth of arrays and tables in a problem file (the deepest bundled file has 4)
MAX_DEPTH = 32
#: largest magnitude of a number in SI units (metres, radians, seconds, ...); beyond it
#: squares and sums overflow or keep no precision
MAX_MAGNITUDE = 1e9
#: smallest value of a field that must be positive, in SI units: below it steps, gains and
#: tolerances vanish next to their neighbours (a singular consensus matrix at gain 1e-300)
MIN_POSITIVE = 1e-9
#: largest magnitude of an integer field (exact in a float)
MAX_INT = 2**53


def _env(name: str, default: float) -> float:
    text = os.environ.get(name)
    if text is None or not text.strip():
        return default
    try:
        value = float(text)
    except ValueError:
        raise ProblemError(f"environment variable {name}={text!r} is not a number",
                           field=name, fix=f"unset it, or set a number such as "
                           f"{name}={default:g}") from None
    if not (math.isfinite(value) and value > 0):
        raise ProblemError(f"environment variable {name}={text!r} must be a positive number",
                           field=name, fix=f"unset it, or set {name}={default:g}")
    return value


def max_file_bytes() -> int:
    """Largest problem file read, in bytes (``TRAJOPT_MAX_FILE_MB``)."""
    return int(_env("TRAJOPT_MAX_FILE_MB", MAX_FILE_MB) * 1e6)


def max_memory_bytes() -> float:
    """Largest estimated size of a planner's arrays, in bytes (``TRAJOPT_MAX_MEMORY_GB``)."""
    return _env("TRAJOPT_MAX_MEMORY_GB", MAX_MEMORY_GB) * 1e9


def max_agents(default: int = MAX_AGENTS_OTHER) -> int:
    """Largest team (``TRAJOPT_MAX_AGENTS``, else ``default``: the family's own limit,
    :attr:`trajopt.families.Family.max_agents`)."""
    return int(_env("TRAJOPT_MAX_AGENTS", default))


def check_team(n: int, family: str, default: int = MAX_AGENTS_OTHER, *, file: object = None,
               field: str | None = None) -> None:
    """Refuse a team of ``n`` beyond :func:`max_agents` of ``default`` (the limit of
    ``family``, named in the message; ``field`` names where n came from)."""
    limit = max_agents(default)
    if n > limit:
        raise ProblemError(
            f"a team of {n} is more than trajopt takes for family '{family}' (at most "
            f"{limit}): "
            "its checks and planners hold every pair of the team", file=file, field=field,
            fix=f"use a smaller team, or raise the limit with the environment variable "
            f"TRAJOPT_MAX_AGENTS={n} (docs/problem-format.md, 'Input limits')")


def check_memory(estimate_bytes: float, what: str, *, file: object = None,
                 field: str | None = None, fix: str | None = None) -> None:
    """Refuse work whose arrays are estimated at more than :func:`max_memory_bytes`.

    ``what`` says what the arrays are ("the trajectory of 100 agents over 10^9 steps");
    ``fix`` is how to make the problem smaller (the limit's variable is added to it)."""
    limit = max_memory_bytes()
    if not estimate_bytes <= limit:  # also refuses a NaN estimate
        gb = estimate_bytes / 1e9
        raise ProblemError(
            f"{what} would need about {gb:.3g} GB, more than the limit of {limit / 1e9:g} GB",
            file=file, field=field,
            fix=(f"{fix}, or " if fix else "") + "raise the limit with the environment "
            f"variable TRAJOPT_MAX_MEMORY_GB={math.ceil(gb)} if the machine has the memory")


def grid_bytes(*dims: float) -> float:
    """Bytes of a float64 array of shape ``dims`` (a float: no overflow for huge dims)."""
    size = 8.0
    for d in dims:
        size *= float(d)
    return size


def nesting_depth(value: object) -> int:
    """Nesting depth of lists and dicts in ``value`` (a scalar is 0), without recursion."""
    deepest = 0
    stack: list[tuple[object, int]] = [(value, 0)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            v = list(v.values())
        if isinstance(v, list):
            d += 1
            deepest = max(deepest, d)
            if d <= MAX_DEPTH:  # deeper is refused anyway: stop walking
                stack.extend((e, d) for e in v if isinstance(e, list | dict))
    return deepest



#: default for ``TRAJOPT_MAX_SWEEP_RUNS``: the runs one sweep file may expand to. Each run
#: is validated like ``trajopt check`` when the file is loaded (milliseconds each) and held
#: in memory with its problem document, so ten thousand load in about a minute; a grid of
#: three 1000-value axes (10^9 runs) is refused by its count before it is expanded.
MAX_SWEEP_RUNS = 10_000


def max_sweep_runs() -> int:
    """Largest number of runs a sweep file may expand to (``TRAJOPT_MAX_SWEEP_RUNS``)."""
    return int(_env("TRAJOPT_MAX_SWEEP_RUNS", MAX_SWEEP_RUNS))
