"""The sweep file (docs/sweeps.md): its fields, read and validated
(:func:`read_sweep_file`), and the records it expands into (:class:`Run`, :class:`Sweep`;
the expansion: :mod:`trajopt.sweep.expand`).

A sweep file (TOML) names problem files and/or ``[[generate]]`` entries, the methods, a
grid and/or a list of overrides (any field of the problem document, by its dotted name:
``generate.n``, ``team.safety``, ``method.relax.phi_deg``), seeds and repetitions.
"""

from __future__ import annotations

import copy
import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajopt.core import limits
from trajopt.core.errors import ProblemError

#: Keys a sweep file may have.
SWEEP_KEYS = ("name", "description", "problems", "generate", "methods", "grid", "cases",
              "seeds", "seed_field", "repetitions", "time_limit_s", "scheduler", "workers")
#: Keys of a ``[[generate]]`` entry that go to the problem document's header (every other
#: scalar key is a parameter of the ``[generate]`` table; a table value is a problem table).
_HEADER = ("family", "name", "title", "description", "units", "method")
#: Coordinates of a run, the first columns of the table.
COORDINATES = ("run", "key", "problem", "source", "method", "seed", "repetition")
#: Default per-run time limit, seconds.
DEFAULT_TIME_LIMIT_S = 600.0
#: The message prefix of a run its method declined without solving (recorded as ``error``).
REJECTED = "rejected: "



def sweeps_dir() -> Path:
    """Folder of the bundled sweeps: ``trajopt/_sweeps`` in a wheel, ``sweeps/`` in a
    source checkout."""
    here = Path(__file__).resolve().parents[1]  # the trajopt package folder
    for cand in (here / "_sweeps", here.parent / "sweeps"):
        if cand.is_dir():
            return cand
    return here.parent / "sweeps"


def resolve_sweep(name_or_path: str | Path) -> Path:
    """A path as given when it exists or looks like one, else the bundled sweep of that
    name (``"crowds"`` -> ``sweeps/crowds.toml``)."""
    p = Path(name_or_path)
    if p.exists() or p.suffix == ".toml" or len(p.parts) > 1:
        return p
    cand = sweeps_dir() / f"{p}.toml"
    return cand if cand.is_file() else p


@dataclass(frozen=True)
class Run:
    """One run of a sweep: an ordinary solve of ``document`` with ``method``.

    Attributes
    ----------
    index
        Position in the sweep's expansion order (the table's ``run`` column).
    key
        Hash of the resolved problem document, method, options, seed and repetition: the
        name of the run's result folder, and what a restarted sweep skips.
    problem, source
        Label of the problem (bundled name, file stem or the generate entry's name) and
        where it came from (file path, or ``SWEEP.toml:generate[i]``).
    method, seed, repetition
        The method's name; the seed written into the document (``None`` when the problem
        has no field for it); the repetition number (0-based).
    overrides
        Swept field (dotted name) -> value; ``None`` where the field does not apply to this
        run (``generate.*`` on a problem file, ``method.M.*`` on another method).
    document
        The problem document (TOML data) with the overrides and seed applied.
    file
        Path the document is validated against (named in its error messages).
    rejected
        Why the method turns the problem down as a whole (e.g. a team too large for the
        NLP), else ``None``: the run is recorded as ``error`` without solving.
    """

    index: int
    key: str
    problem: str
    source: str
    method: str
    seed: int | None
    repetition: int
    overrides: dict[str, Any]
    document: dict[str, Any]
    file: str
    rejected: str | None = None

    def coordinates(self) -> dict[str, Any]:
        """The run's columns of the table: :data:`COORDINATES` then the swept fields."""
        return {"run": self.index, "key": self.key, "problem": self.problem,
                "source": self.source, "method": self.method, "seed": self.seed,
                "repetition": self.repetition, **self.overrides}


@dataclass
class Sweep:
    """A loaded sweep file: its runs and settings (see :func:`load_sweep`)."""

    name: str
    file: Path
    runs: list[Run]
    axes: list[str]
    description: str = ""
    time_limit_s: float | None = DEFAULT_TIME_LIMIT_S
    scheduler: str | None = None
    workers: int | None = None
    text: str = ""
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SweepFile:
    """A sweep file's fields, validated (:func:`read_sweep_file`; docs/sweeps.md).

    Attributes
    ----------
    file, text
        The file's path and text (kept with the sweep's results).
    name, description
        Its ``name`` (default: the file's stem) and ``description``.
    entries
        ``(label, source, document, validation file)`` of every problem: the problem
        files and the ``[[generate]]`` entries, each document as TOML data.
    methods
        The ``methods`` list, ``"all"``, or None (each problem's default).
    grid, cases
        The swept fields (dotted names): ``[grid]`` name -> values, and the ``[[cases]]``.
    seeds, repetitions, seed_field
        The seeds, written into ``seed_field`` of every document that has its table; the
        number of repetitions of each run.
    time_limit_s, scheduler, workers
        Per-run time limit (seconds), Dask scheduler address and local workers.
    axes
        Every swept field, cases' first, then the grid's.
    """

    file: Path
    text: str
    name: str
    description: str
    entries: list[tuple[str, str, dict[str, Any], str]]
    methods: list[str] | str | None
    grid: dict[str, list[Any]]
    cases: list[dict[str, Any]]
    seeds: list[int]
    repetitions: int
    seed_field: str
    time_limit_s: float
    scheduler: str | None
    workers: int | None
    axes: list[str]


def read_sweep_file(path: str | Path) -> SweepFile:
    """Read a sweep file (a path, or a bundled sweep's name) and validate its fields: a
    :class:`ProblemError` naming the file and the field otherwise. The problems are read
    as documents, not built yet (:func:`trajopt.sweep.expand.load_sweep` builds them)."""
    file, data, text = _read_data(path)
    entries = _problem_entries(data, file)
    methods = _method_names(data.get("methods"), file)
    grid = _grid(data.get("grid", {}), file)
    cases = _cases(data.get("cases", [{}]), file)
    seeds = _int_list(data.get("seeds"), file, "seeds", [0])
    reps = _positive_int(data.get("repetitions", 1), file, "repetitions", 3)
    seed_field = data.get("seed_field", "generate.seed")
    if not isinstance(seed_field, str) or not seed_field:
        raise field_error(file, "seed_field", "must be a dotted field name",
                          fix='e.g. seed_field = "generate.seed"')
    limit = data.get("time_limit_s", DEFAULT_TIME_LIMIT_S)
    if (not isinstance(limit, int | float) or isinstance(limit, bool)
            or not (0 < limit <= limits.MAX_MAGNITUDE)):
        raise field_error(file, "time_limit_s", "must be a positive, finite number of "
                          f"seconds (at most {limits.MAX_MAGNITUDE:g}), not {limit!r}",
                          fix="e.g. time_limit_s = 300")
    scheduler = data.get("scheduler")
    if scheduler is not None and not isinstance(scheduler, str):
        raise field_error(file, "scheduler", "must be an address", fix='e.g. "tcp://127.0.0.1:8786"')
    workers = data.get("workers")
    if workers is not None:
        _positive_int(workers, file, "workers", 2)
    axes = list(dict.fromkeys([k for c in cases for k in c] + list(grid)))
    if seed_field in axes:
        raise field_error(file, seed_field, f"is swept and is also the seed field (seed_field = "
                          f"'{seed_field}')", fix="sweep seeds with seeds = [...] instead")
    return SweepFile(file=file, text=text, name=str(data.get("name", file.stem)),
                     description=str(data.get("description", "")), entries=entries,
                     methods=methods, grid=grid, cases=cases, seeds=seeds, repetitions=reps,
                     seed_field=seed_field, time_limit_s=float(limit), scheduler=scheduler,
                     workers=workers, axes=axes)


def field_error(file: Path, field_: str | None, message: str, fix: str | None = None
                ) -> ProblemError:
    """The :class:`ProblemError` of the sweep file ``file``'s field ``field_``."""
    return ProblemError(message, file=file, field=field_, fix=fix)


def _read_data(path: str | Path) -> tuple[Path, dict[str, Any], str]:
    """The sweep file's path (:func:`resolve_sweep`), its data (every key one of
    :data:`SWEEP_KEYS`) and its text (kept with the sweep's results)."""
    from trajopt.io.tables import read_toml

    file = resolve_sweep(path)
    try:
        data = read_toml(file, syntax_doc="docs/sweeps.md")
    except FileNotFoundError:
        raise field_error(file, None, "no such sweep file or bundled sweep",
                          fix="check the path; bundled sweeps: " + ", ".join(
                              sorted(p.stem for p in sweeps_dir().glob("*.toml")))) from None
    text = file.read_text(encoding="utf-8-sig")
    for k in data:
        if k not in SWEEP_KEYS:
            close = difflib.get_close_matches(k, SWEEP_KEYS, n=1)
            raise field_error(file, k, "is not a field of a sweep file",
                              fix=(f"did you mean '{close[0]}'? " if close else "")
                              + "fields: " + ", ".join(SWEEP_KEYS))
    return file, data, text


def _flatten(table: dict[str, Any], file: Path, where: str, prefix: str = ""
             ) -> dict[str, Any]:
    """``{"generate": {"n": [..]}, "team.safety": [..]}`` -> ``{"generate.n": [..], ...}``."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, file, where, name + "."))
        else:
            out[name] = v
    return out


def _list_of(data: dict[str, Any], key: str, kind: type, file: Path, message: str,
             fix: str) -> list[Any]:
    """``data[key]`` as a list of ``kind`` (none when absent; a single one as a list of
    one), else a :class:`ProblemError` on the field ``key`` with ``message`` and ``fix``."""
    value = data.get(key, [])
    if isinstance(value, kind):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, kind) for v in value):
        raise field_error(file, key, message, fix=fix)
    return value


def _problem_entries(r: dict[str, Any], file: Path) -> list[tuple[str, str, dict, str]]:
    """(label, source, document, validation file) of every problem of the sweep."""
    from trajopt.io.bundled import resolve
    from trajopt.io.tables import read_toml

    out = []
    probs = _list_of(r, "problems", str, file, "must be a list of problem files or bundled "
                     "names", 'e.g. problems = ["head_on_2", "my_problem.toml"]')
    for i, name in enumerate(probs):
        p = Path(name)
        path = file.parent / p if not p.is_absolute() and (file.parent / p).exists() else (
            resolve(name))
        try:
            doc = read_toml(path)
        except FileNotFoundError:
            raise field_error(file, f"problems[{i}]", f"'{name}' is no problem file (relative to "
                              "the sweep file) and no bundled problem",
                              fix="check the path, or run 'trajopt list'") from None
        out.append((p.stem, str(path), doc, str(path)))
    gens = _list_of(r, "generate", dict, file, "must be an array of tables",
                    "write each entry as [[generate]] with family, kind and parameters")
    for i, g in enumerate(gens):
        where = f"generate[{i}]"
        if "family" not in g:
            raise field_error(file, f"{where}.family", "is required but missing",
                              fix='add family = "positions" (or attitudes)')
        doc: dict[str, Any] = {}
        params: dict[str, Any] = {}
        for k, v in g.items():
            if k in _HEADER or isinstance(v, dict):
                doc[k] = copy.deepcopy(v)
            else:
                params[k] = v
        label = str(g.get("name") or f"{g.get('kind', 'generated')}_{i}")
        doc.setdefault("name", label)
        doc["generate"] = params
        out.append((label, f"{file.name}:{where}", doc, f"{file}[{where}]"))
    if not out:
        raise field_error(file, "problems", "the sweep names no problem",
                          fix="add problems = [...] or a [[generate]] entry")
    return out


def _method_names(value: Any, file: Path) -> list[str] | str | None:
    if value is None or value == "all":
        return value
    if isinstance(value, str):
        return [value]
    if not isinstance(value, list) or not all(isinstance(m, str) for m in value):
        raise field_error(file, "methods", "must be a list of method names, or \"all\"",
                          fix='e.g. methods = ["relax", "crowd"] or methods = "all"')
    if not value:
        raise field_error(file, "methods", "names no method",
                          fix='name one or more, e.g. methods = ["relax"], leave it out for '
                          'each problem\'s default, or methods = "all"')
    return value


def _int_list(value: Any, file: Path, key: str, default: list[int]) -> list[int]:
    if value is None:
        return default
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            raise field_error(file, key, "must be at least 1")
        return list(range(value))
    if (not isinstance(value, list) or not value
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0
                       for v in value)):
        raise field_error(file, key, "must be a count or a non-empty list of non-negative integers",
                          fix=f"e.g. {key} = [0, 1, 2] or {key} = 3")
    return list(value)


def _grid(grid: Any, file: Path) -> dict[str, list[Any]]:
    """The ``[grid]`` table flattened to dotted field names, each a non-empty value list."""
    if not isinstance(grid, dict):
        raise field_error(file, "grid", "must be a table of dotted field names and value lists",
                          fix='e.g. [grid] "generate.n" = [11, 30]')
    grid = _flatten(grid, file, "grid")
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise field_error(file, f"grid.{k}", "must be a non-empty list of values",
                              fix=f'e.g. "{k}" = [1, 2]')
    return grid


def _cases(cases: Any, file: Path) -> list[dict[str, Any]]:
    """The ``[[cases]]`` tables, each flattened to dotted field names."""
    if not isinstance(cases, list) or not all(isinstance(c, dict) for c in cases) or not cases:
        raise field_error(file, "cases", "must be an array of tables of dotted field names",
                          fix='write each as [[cases]] with e.g. "team.safety" = 0.2')
    return [_flatten(c, file, f"cases[{i}]") for i, c in enumerate(cases)]


def _positive_int(value: Any, file: Path, key: str, example: int) -> int:
    """``value`` of the field ``key`` when a positive integer, else a :class:`ProblemError`
    (its fix ``e.g. KEY = EXAMPLE``)."""
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise field_error(file, key, "must be a positive integer", fix=f"e.g. {key} = {example}")
    return value
