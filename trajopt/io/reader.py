"""The :class:`Reader`: a view of one TOML table that converts units to SI, validates
values and names the file and field in every error (used by every family's parser)."""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.core.errors import ProblemError
from trajopt.core.limits import MAX_INT, MAX_MAGNITUDE, MIN_POSITIVE
from trajopt.core.units import DEFAULT_UNITS, UNIT_KINDS
from trajopt.models.problem import frozen_array

_MISSING = object()

#: Tolerance on |q| - 1 for quaternions given in a file (they are then normalised).
QUATERNION_NORM_TOL = 1e-3
#: Tolerance on ||x|| - 1 for unit vectors given in a file (they are then normalised).
UNIT_VECTOR_NORM_TOL = 1e-3


def _type_name(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a table"}.get(type(v), type(v).__name__)


def _short(v: int) -> str:
    """A huge integer for a message (its digit count, not its digits)."""
    text = str(v)
    return text if len(text) <= 20 else f"{text[:8]}... ({len(text)} digits)"


class Reader:
    """A view of one TOML table that converts, validates and remembers what it read.

    Every accessor names the field in its errors (``agents[2].start``), converts units
    to SI, and rejects NaN and infinities. :meth:`finish` rejects keys nobody read, with
    a "did you mean" hint.

    Parameters
    ----------
    data
        The table.
    file
        The file it came from (for messages).
    path
        Dotted path of the table inside the file (``""`` at the top).
    units
        Unit names per kind (``{"length": "mm", "angle": "deg", "time": "s"}``).
    """

    def __init__(
        self,
        data: dict[str, Any],
        file: str | Path | None,
        path: str = "",
        units: dict[str, str] | None = None,
    ) -> None:
        if not isinstance(data, dict):
            raise ProblemError(f"must be a table, not {_type_name(data)}", file=file,
                               field=path or None, fix="write it as [table] or {...}")
        self.data = data
        self.file = file
        self.path = path
        self.units = dict(DEFAULT_UNITS if units is None else units)
        self._read: set[str] = set()
        #: Read-only facts from the enclosing document that a table's reading depends on
        #: (a ``[generate]`` table gets the file's ``team`` table: its ``safety_meaning``
        #: decides which radii the generated starts must clear); never validated here.
        self.context: dict[str, Any] = {}

    # -- plumbing ---------------------------------------------------------------------
    def field(self, key: str | int) -> str:
        """Dotted path of ``key`` inside this table."""
        if isinstance(key, int):
            return f"{self.path}[{key}]"
        if not key or not key.strip():
            key = f'"{key}"'  # an empty (or blank) TOML key, shown quoted
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str | int | None, message: str, fix: str | None = None) -> ProblemError:
        """A :class:`ProblemError` about ``key`` of this table (or the table itself)."""
        return ProblemError(message, file=self.file,
                            field=self.field(key) if key is not None else (self.path or None),
                            fix=fix)

    def has(self, key: str) -> bool:
        """True when the table holds ``key``."""
        return key in self.data

    def keys(self) -> list[str]:
        """The keys of the table."""
        return list(self.data)

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        """The value as TOML gave it; a missing key without default is an error."""
        self._read.add(key)
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            raise self.error(key, "is required but missing", fix=f"add '{key} = ...'")
        return default

    def finish(self) -> None:
        """Raise on any key that was never read (a typo or an unsupported option)."""
        unknown = [k for k in self.data if k not in self._read]
        if unknown:
            k = unknown[0]
            close = difflib.get_close_matches(k, sorted(self._read), n=1)
            hint = f"did you mean '{close[0]}'?" if close else (
                "known keys here: " + ", ".join(sorted(self._read)) if self._read
                else "remove it")
            raise self.error(k, "is not a known key", fix=hint)

    def _unit_factor(self, unit: str | None) -> float:
        if unit is None:
            return 1.0
        return UNIT_KINDS[unit][self.units[unit]]

    # -- scalars ----------------------------------------------------------------------
    def str(self, key: str, default: Any = _MISSING, *, choices: Iterable[str] | None = None
            ) -> str:
        """A string, optionally one of ``choices``."""
        v = self.raw(key, default)
        if v is default and default is not _MISSING:
            return v
        if not isinstance(v, str):
            raise self.error(key, f"must be a string, not {_type_name(v)}",
                             fix=f'write {key} = "..."')
        if choices is not None:
            choices = list(choices)
            if v not in choices:
                close = difflib.get_close_matches(v, choices, n=1)
                fix = (f"did you mean '{close[0]}'? " if close else "") + "one of: " + ", ".join(
                    choices)
                raise self.error(key, f"'{v}' is not a known value", fix=fix)
        return v

    def bool(self, key: str, default: Any = _MISSING) -> bool:
        """A boolean (TOML ``true``/``false``)."""
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"must be true or false, not {_type_name(v)}")
        return v

    def int(self, key: str, default: Any = _MISSING, *, min: int | None = None,
            max: int | None = None) -> int:
        """An integer within ``[min, max]``."""
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"must be an integer, not {_type_name(v)}")
        if abs(v) > MAX_INT:
            raise self.error(key, f"is {_short(v)}, beyond the largest integer trajopt "
                             f"reads (2^53)", fix=f"use a value of at most {max or MAX_INT}")
        if min is not None and v < min:
            raise self.error(key, f"is {v}, must be at least {min}")
        if max is not None and v > max:
            raise self.error(key, f"is {v}, must be at most {max}")
        return v

    def float(self, key: str, default: Any = _MISSING, *, unit: str | None = None,
              min: float | None = None, max: float | None = None,
              positive: bool = False) -> float:
        """A finite number, converted to SI by ``unit`` kind (``"length"``, ``"angle"``,
        ``"time"``); ``min``/``max`` are in the file's units. The SI value passes
        :meth:`check_si`."""
        v = self.raw(key, default)
        if v is default and default is not _MISSING:
            return v
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(key, f"must be a number, not {_type_name(v)}")
        factor = self._unit_factor(unit)
        self.check_si(key, [v], factor)
        v = float(v)
        if positive and v <= 0:
            raise self.error(key, f"is {v:g}, must be positive")
        if positive and v * factor < MIN_POSITIVE:
            raise self.error(key, f"is {v:g}, below the smallest positive value trajopt takes "
                             f"({MIN_POSITIVE:g} in SI units: metres, radians, seconds)",
                             fix="use a larger value, or other units")
        if min is not None and v < min:
            raise self.error(key, f"is {v:g}, must be at least {min:g}")
        if max is not None and v > max:
            raise self.error(key, f"is {v:g}, must be at most {max:g}")
        return v * factor

    def _check_finite(self, key: str | int, values: Sequence[int | float],
                      unit: str | None = None) -> None:
        self.check_si(key, values, self._unit_factor(unit))

    def check_si(self, key: str | int, values: Sequence[int | float], factor: float = 1.0
                 ) -> None:
        """The one check every number of a file passes, wherever it is converted: each of
        ``values`` (as the file wrote them) is finite and, times ``factor`` (its unit's
        size in SI: metres, radians, seconds and their products), finite and at most
        :data:`~trajopt.core.limits.MAX_MAGNITUDE`; otherwise a :class:`ProblemError`
        naming ``key``. Parsers that convert a number themselves (a length given as
        ``"35000 ft"``, a rate in length / time^2) call it with their factor."""
        for v in values:
            if isinstance(v, int) and abs(v) > MAX_INT:  # float(v) may overflow
                raise self.error(key, f"contains {_short(v)}, too large for a number here",
                                 fix=f"use numbers of magnitude at most {MAX_MAGNITUDE:g} "
                                 "(in SI units)")
            if not math.isfinite(v):
                raise self.error(key, f"contains {v}, which is not a finite number",
                                 fix="use finite numbers (TOML nan/inf are not allowed here)")
            if not abs(v) * factor <= MAX_MAGNITUDE:  # also an overflow to inf
                raise self.error(key, f"contains {v:g}, beyond the largest magnitude trajopt "
                                 f"takes ({MAX_MAGNITUDE:g} in SI units: metres, radians, "
                                 "seconds)", fix="use a smaller value, or other units")

    # -- arrays -----------------------------------------------------------------------
    def vector(self, key: str, length: int | Sequence[int] | None = None,
               default: Any = _MISSING, *, unit: str | None = None) -> np.ndarray:
        """A list of numbers of the given length(s), in SI; returns a read-only array."""
        v = self.raw(key, default)
        if v is default and default is not _MISSING:
            return v
        return self._vector_value(key, v, length, unit)

    def _vector_value(self, key: str | int, v: Any, length: int | Sequence[int] | None,
                      unit: str | None) -> np.ndarray:
        if not isinstance(v, list) or not all(
                isinstance(e, int | float) and not isinstance(e, bool) for e in v):
            raise self.error(key, f"must be a list of numbers, not {_type_name(v)}"
                             if not isinstance(v, list) else "must contain only numbers",
                             fix="write it as [1.0, 2.0, ...]")
        lengths = [length] if isinstance(length, int) else (list(length) if length else None)
        if lengths is not None and len(v) not in lengths:
            want = " or ".join(str(n) for n in lengths)
            raise self.error(key, f"has {len(v)} entries, must have {want}")
        self._check_finite(key, v, unit)
        return frozen_array(np.array(v, dtype=float) * self._unit_factor(unit))

    def matrix(self, key: str, cols: int | Sequence[int] | None = None, default: Any = _MISSING,
               *, unit: str | None = None, min_rows: int = 1) -> np.ndarray:
        """A list of equal-length lists of numbers, shape (rows, cols), in SI."""
        v = self.raw(key, default)
        if v is default and default is not _MISSING:
            return v
        if not isinstance(v, list) or len(v) < min_rows:
            raise self.error(key, f"must be a list of at least {min_rows} rows",
                             fix="write it as [[x, y], [x, y], ...]")
        rows = [self._vector_value(f"{key}[{i}]", r, cols, unit)
                for i, r in enumerate(v)]
        if len({r.shape for r in rows}) != 1:
            raise self.error(key, "rows have different lengths")
        return frozen_array(np.array(rows))

    def quaternion(self, key: str, default: Any = _MISSING, *, order: str = "xyzw",
                   tol: float = QUATERNION_NORM_TOL) -> np.ndarray:
        """A unit quaternion, returned scalar-last ``[x, y, z, w]`` and normalised.

        ``order`` is how the file writes it: ``"xyzw"`` (scalar-last, the code's
        convention) or ``"wxyz"`` (scalar-first). Its norm must be 1 within ``tol``.
        """
        v = self.raw(key, default)
        if v is default and default is not _MISSING:
            return v
        q = np.array(self._vector_value(key, v, 4, None))
        return frozen_array(self._unit_quaternion(key, q, order, tol))

    def _unit_quaternion(self, key: str | int, q: np.ndarray, order: str, tol: float
                         ) -> np.ndarray:
        if order == "wxyz":
            q = np.roll(q, -1)
        elif order != "xyzw":
            raise ValueError(f"unknown quaternion order {order}")
        nrm = float(np.linalg.norm(q))
        if abs(nrm - 1.0) > tol:
            raise self.error(key, f"has norm {nrm:.6g}, not 1 within {tol:g}",
                             fix="give a unit quaternion (divide it by its norm)")
        return q / nrm

    def unit_vector(self, key: str, length: int = 3, default: Any = _MISSING, *,
                    tol: float = UNIT_VECTOR_NORM_TOL) -> np.ndarray:
        """A unit vector (norm 1 within ``tol``), normalised."""
        v = self.raw(key, default)
        if v is default and default is not _MISSING:
            return v
        x = np.array(self._vector_value(key, v, length, None))
        nrm = float(np.linalg.norm(x))
        if abs(nrm - 1.0) > tol:
            raise self.error(key, f"has norm {nrm:.6g}, not 1 within {tol:g}",
                             fix="give a unit vector (divide it by its norm)")
        return frozen_array(x / nrm)

    # -- tables -----------------------------------------------------------------------
    def table(self, key: str, required: bool = False) -> Reader:
        """The sub-table ``key`` as a Reader (an empty one when absent and not required)."""
        v = self.raw(key, _MISSING if required else {})
        if not isinstance(v, dict):
            raise self.error(key, f"must be a table, not {_type_name(v)}",
                             fix=f"write it as [{self.field(key)}] or {key} = {{...}}")
        return Reader(v, self.file, self.field(key), self.units)

    def tables(self, key: str, required: bool = False, min_count: int = 0) -> list[Reader]:
        """The array of tables ``key`` (``[[key]]`` in TOML) as Readers."""
        v = self.raw(key, _MISSING if required else [])
        if not isinstance(v, list) or not all(isinstance(e, dict) for e in v):
            raise self.error(key, "must be an array of tables",
                             fix=f"write each entry as [[{self.field(key)}]]")
        if len(v) < min_count:
            raise self.error(key, f"has {len(v)} entries, needs at least {min_count}")
        return [Reader(e, self.file, f"{self.field(key)}[{i}]", self.units)
                for i, e in enumerate(v)]
