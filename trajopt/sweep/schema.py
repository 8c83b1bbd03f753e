"""The sweep file (docs/sweeps.md): its fields, its expansion into runs, their keys.

A sweep file (TOML) names problem files and/or ``[[generate]]`` entries, the methods, a
grid and/or a list of overrides (any field of the problem document, by its dotted name:
``generate.n``, ``team.safety``, ``method.relax.phi_deg``), seeds and repetitions.
:func:`load_sweep` expands it into :class:`Run` s, each validated like ``trajopt check``
(:func:`trajopt.api.check`) before any work, refused beyond a size limit before anything
is expanded (:func:`check_size`), and keyed by a hash of its resolved problem document,
method, resolved options, seed and repetition (:func:`run_key`).
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajopt import api
from trajopt.core import limits
from trajopt.core.errors import ProblemError, SolverNotFound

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


def _err(file: Path, field_: str | None, message: str, fix: str | None = None) -> ProblemError:
    return ProblemError(message, file=file, field=field_, fix=fix)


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


def set_field(doc: dict[str, Any], path: str, value: Any) -> None:
    """Set the dotted ``path`` (``team.safety``, ``agents.0.start``) of a problem document
    to ``value``, creating missing tables; a numeric part indexes a list."""
    parts = path.split(".")
    node: Any = doc
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise KeyError(f"'{'.'.join(parts[:i + 1])}' is not an index of a list of "
                               f"{len(node)}")
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = value
            else:
                nxt = node.setdefault(part, {})
                if not isinstance(nxt, dict | list):
                    raise KeyError(f"'{'.'.join(parts[:i + 1])}' is a value, not a table")
                node = nxt
        else:
            raise KeyError(f"'{'.'.join(parts[:i])}' is a value, not a table")


def _applies(path: str, doc: dict[str, Any], method: str) -> bool:
    """Whether the swept field ``path`` applies to a run: ``generate.*`` to generated
    problems only, ``method.M.*`` to runs of method M only, any other field to every run."""
    parts = path.split(".")
    if parts[0] == "generate":
        return "generate" in doc
    if parts[0] == "method" and len(parts) >= 3:
        return parts[1] == method
    return True


def run_key(document: dict[str, Any], method: str, options: dict[str, Any],
            seed: int | None, repetition: int) -> str:
    """The run's key: 16 hex digits of the SHA-256 of its resolved problem document,
    method, resolved options, seed and repetition (canonical JSON)."""
    text = json.dumps({"document": document, "method": method, "options": options,
                       "seed": seed, "repetition": repetition}, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _list_of(data: dict[str, Any], key: str, kind: type, file: Path, message: str,
             fix: str) -> list[Any]:
    """``data[key]`` as a list of ``kind`` (none when absent; a single one as a list of
    one), else a :class:`ProblemError` on the field ``key`` with ``message`` and ``fix``."""
    value = data.get(key, [])
    if isinstance(value, kind):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, kind) for v in value):
        raise _err(file, key, message, fix=fix)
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
            raise _err(file, f"problems[{i}]", f"'{name}' is no problem file (relative to "
                       "the sweep file) and no bundled problem",
                       fix="check the path, or run 'trajopt list'") from None
        out.append((p.stem, str(path), doc, str(path)))
    gens = _list_of(r, "generate", dict, file, "must be an array of tables",
                    "write each entry as [[generate]] with family, kind and parameters")
    for i, g in enumerate(gens):
        where = f"generate[{i}]"
        if "family" not in g:
            raise _err(file, f"{where}.family", "is required but missing",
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
        raise _err(file, "problems", "the sweep names no problem",
                   fix="add problems = [...] or a [[generate]] entry")
    return out


def _method_names(value: Any, file: Path) -> list[str] | str | None:
    if value is None or value == "all":
        return value
    if isinstance(value, str):
        return [value]
    if not isinstance(value, list) or not all(isinstance(m, str) for m in value):
        raise _err(file, "methods", "must be a list of method names, or \"all\"",
                   fix='e.g. methods = ["relax", "crowd"] or methods = "all"')
    if not value:
        raise _err(file, "methods", "names no method", fix='name one or more, e.g. methods = '
                   '["relax"], leave it out for each problem\'s default, or methods = "all"')
    return value


def _int_list(value: Any, file: Path, key: str, default: list[int]) -> list[int]:
    if value is None:
        return default
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            raise _err(file, key, "must be at least 1")
        return list(range(value))
    if (not isinstance(value, list) or not value
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0
                       for v in value)):
        raise _err(file, key, "must be a count or a non-empty list of non-negative integers",
                   fix=f"e.g. {key} = [0, 1, 2] or {key} = 3")
    return list(value)


def load_sweep(path: str | Path) -> Sweep:
    """Read and expand a sweep file (a path, or a bundled sweep's name) into its runs.

    Every run's problem is built and its method's options resolved here, as ``trajopt
    check`` does (:func:`trajopt.api.check`), so a bad field fails the sweep before any
    work (a :class:`ProblemError` naming the sweep file and the entry); a method that turns
    a problem down as a whole makes a ``rejected`` run instead. Runs whose key repeats (a
    swept field that does not apply to them) are kept once.
    """
    file, data, text = _read_sweep_file(path)
    entries = _problem_entries(data, file)
    methods = _method_names(data.get("methods"), file)
    grid = _grid(data.get("grid", {}), file)
    cases = _cases(data.get("cases", [{}]), file)
    seeds = _int_list(data.get("seeds"), file, "seeds", [0])
    reps = _positive_int(data.get("repetitions", 1), file, "repetitions", 3)
    seed_field = data.get("seed_field", "generate.seed")
    if not isinstance(seed_field, str) or not seed_field:
        raise _err(file, "seed_field", "must be a dotted field name",
                   fix='e.g. seed_field = "generate.seed"')
    limit = data.get("time_limit_s", DEFAULT_TIME_LIMIT_S)
    if (not isinstance(limit, int | float) or isinstance(limit, bool)
            or not (0 < limit <= limits.MAX_MAGNITUDE)):
        raise _err(file, "time_limit_s", f"must be a positive, finite number of seconds (at "
                   f"most {limits.MAX_MAGNITUDE:g}), not {limit!r}", fix="e.g. time_limit_s = 300")
    scheduler = data.get("scheduler")
    if scheduler is not None and not isinstance(scheduler, str):
        raise _err(file, "scheduler", "must be an address", fix='e.g. "tcp://127.0.0.1:8786"')
    workers = data.get("workers")
    if workers is not None:
        _positive_int(workers, file, "workers", 2)
    axes = list(dict.fromkeys([k for c in cases for k in c] + list(grid)))
    if seed_field in axes:
        raise _err(file, seed_field, f"is swept and is also the seed field (seed_field = "
                   f"'{seed_field}')", fix="sweep seeds with seeds = [...] instead")

    per_entry, families, used_methods = _methods_per_problem(entries, methods)
    check_size(file, per_entry, len(cases), [len(v) for v in grid.values()], len(seeds), reps)
    _check_method_fields(file, axes, per_entry, families)
    runs, applied = _expand(file, entries, per_entry, grid, cases, seeds, reps, seed_field,
                            axes)
    if isinstance(methods, list):
        unknown = [m for m in methods if m not in used_methods]
        if unknown:
            known = sorted({m for f in families for m in _family_methods(f)})
            raise _err(file, "methods", "no problem of the sweep has the method(s) "
                       + ", ".join(unknown), fix="methods of its families: " + ", ".join(known))
    unused = [k for k in axes if k not in applied]
    if unused and runs:
        raise _err(file, unused[0], "applies to no run of the sweep (a generate.* field "
                   "with no [[generate]] entry of a kind that reads it, a method.M.* field "
                   "of a method that does not run)",
                   fix="remove it, or add the problems or methods it is meant for")
    desc = data.get("description", "")
    return Sweep(name=str(data.get("name", file.stem)), file=file, runs=runs, axes=axes,
                 description=str(desc), time_limit_s=float(limit), scheduler=scheduler,
                 workers=workers, text=text)


def _read_sweep_file(path: str | Path) -> tuple[Path, dict[str, Any], str]:
    """The sweep file's path (:func:`resolve_sweep`), its data (every key one of
    :data:`SWEEP_KEYS`) and its text (kept with the sweep's results)."""
    from trajopt.io.tables import read_toml

    file = resolve_sweep(path)
    try:
        data = read_toml(file, syntax_doc="docs/sweeps.md")
    except FileNotFoundError:
        raise _err(file, None, "no such sweep file or bundled sweep",
                   fix="check the path; bundled sweeps: " + ", ".join(
                       sorted(p.stem for p in sweeps_dir().glob("*.toml")))) from None
    text = file.read_text(encoding="utf-8-sig")
    for k in data:
        if k not in SWEEP_KEYS:
            close = difflib.get_close_matches(k, SWEEP_KEYS, n=1)
            raise _err(file, k, "is not a field of a sweep file",
                       fix=(f"did you mean '{close[0]}'? " if close else "")
                       + "fields: " + ", ".join(SWEEP_KEYS))
    return file, data, text


def _grid(grid: Any, file: Path) -> dict[str, list[Any]]:
    """The ``[grid]`` table flattened to dotted field names, each a non-empty value list."""
    if not isinstance(grid, dict):
        raise _err(file, "grid", "must be a table of dotted field names and value lists",
                   fix='e.g. [grid] "generate.n" = [11, 30]')
    grid = _flatten(grid, file, "grid")
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise _err(file, f"grid.{k}", "must be a non-empty list of values",
                       fix=f'e.g. "{k}" = [1, 2]')
    return grid


def _cases(cases: Any, file: Path) -> list[dict[str, Any]]:
    """The ``[[cases]]`` tables, each flattened to dotted field names."""
    if not isinstance(cases, list) or not all(isinstance(c, dict) for c in cases) or not cases:
        raise _err(file, "cases", "must be an array of tables of dotted field names",
                   fix='write each as [[cases]] with e.g. "team.safety" = 0.2')
    return [_flatten(c, file, f"cases[{i}]") for i, c in enumerate(cases)]


def _positive_int(value: Any, file: Path, key: str, example: int) -> int:
    """``value`` of the field ``key`` when a positive integer, else a :class:`ProblemError`
    (its fix ``e.g. KEY = EXAMPLE``)."""
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise _err(file, key, "must be a positive integer", fix=f"e.g. {key} = {example}")
    return value


def _methods_per_problem(entries: Sequence[tuple[str, str, dict, str]],
                         methods: list[str] | str | None
                         ) -> tuple[list[list[str]], set[str], set[str]]:
    """The methods each problem entry runs (``methods``: a list, ``"all"``, or None for
    each problem's default), the families of the entries, and the listed methods that some
    problem has."""
    used: set[str] = set()
    families: set[str] = set()
    per_entry: list[list[str]] = []
    for _, _, base, _ in entries:
        family = str(base.get("family", ""))
        families.add(family)
        family_methods = _family_methods(family)  # unknown: api.check names it
        default = (base.get("method") or {}).get("default") if isinstance(
            base.get("method"), dict) else None
        if methods is None:
            names = [default or (family_methods[0] if family_methods else "")]
        elif methods == "all":
            names = family_methods
        else:
            names = [m for m in methods if m in family_methods]
            used.update(names)
        per_entry.append(names)
    return per_entry, families, used


def _expand(file: Path, entries: Sequence[tuple[str, str, dict, str]],
            per_entry: Sequence[Sequence[str]], grid: dict[str, list[Any]],
            cases: Sequence[dict[str, Any]], seeds: Sequence[int], reps: int,
            seed_field: str, axes: Sequence[str]) -> tuple[list[Run], set[str]]:
    """Every run: each problem entry x its methods x cases x grid points x seeds x
    repetitions, the overrides and seed applied where they belong, each run checked
    (:func:`trajopt.api.check`) and a repeated key kept once; and the swept fields that
    applied to some run."""
    runs: list[Run] = []
    keys: set[str] = set()
    problems: dict[str, Any] = {}  # canonical document -> its problem, built once
    applied: set[str] = set()
    points = [dict(zip(grid, vals, strict=True)) for vals in itertools.product(*grid.values())]
    for (label, source, base, vfile), names in zip(entries, per_entry, strict=True):
        for case, point, mname, seed, rep in itertools.product(
                cases, points, names, seeds, range(reps)):
            over = {**case, **point}
            doc = copy.deepcopy(base)
            coords: dict[str, Any] = dict.fromkeys(axes)
            for k, v in over.items():
                if not _applies(k, doc, mname):
                    continue
                try:
                    set_field(doc, k, copy.deepcopy(v))
                except KeyError as e:
                    raise _err(file, k, f"cannot be set in {source}: {e.args[0]}") from None
                coords[k] = v
                applied.add(k)
            seed_parent = seed_field.rsplit(".", 1)[0] if "." in seed_field else ""
            applied_seed: int | None = None
            if not seed_parent or _has_path(doc, seed_parent):
                set_field(doc, seed_field, seed)
                applied_seed = seed
            elif seed != seeds[0]:
                continue  # the seed does not change this problem: one run of it
            where = f"{source}" + (f" with {over}" if over else "")
            opts, rejected = _check_run(file, where, problems, doc, vfile, label, mname)
            key = run_key(doc, mname, opts, applied_seed, rep)
            if key in keys:
                continue
            keys.add(key)
            runs.append(Run(len(runs), key, label, source, mname, applied_seed, rep, coords,
                            doc, vfile, rejected))
    return runs, applied


def _check_run(file: Path, where: str, problems: dict[str, Any], doc: dict[str, Any],
               vfile: str, label: str, method: str) -> tuple[dict[str, Any], str | None]:
    """The resolved options of ``method`` on the problem ``doc`` (built once per document
    into ``problems``) and, when the method declines the problem as a whole, why
    (``rejected: ...``, the options then empty); a bad field is a :class:`ProblemError`
    naming the sweep file and ``where``."""
    ckey = json.dumps(doc, sort_keys=True, default=repr)
    try:
        if ckey not in problems:  # the problem and its file's default method
            problems[ckey] = api.check(doc, [], file=Path(vfile), name=label).problem
    except (ProblemError, SolverNotFound) as e:
        msg = e.message if isinstance(e, ProblemError) else str(e)
        raise _err(file, getattr(e, "field", None),
                   f"{where}: {msg}", getattr(e, "fix", None)) from None
    try:
        checked = api.check(problems[ckey], [method])
    except ProblemError as e:
        raise _err(file, e.field, f"{where}, method {method}: {e.message}", e.fix) from None
    except SolverNotFound as e:
        raise _err(file, "methods", f"{where}, method {method}: {e}") from None
    # one method checked: its options, or why it declines the problem as a whole
    opts = next(iter(checked.options.values()), {})
    rejected = next((f"{REJECTED}{why}" for why in checked.declined.values()), None)
    return opts, rejected


def check_size(file: Path, methods_per_problem: Sequence[Sequence[str]], cases: int,
               grid: Sequence[int], seeds: int, repetitions: int) -> int:
    """The number of runs a sweep expands to at most (every problem x its methods x cases
    x grid points x seeds x repetitions, before duplicates are dropped), refused beyond
    :func:`trajopt.core.limits.max_sweep_runs` before anything is expanded. Returns it."""
    points = math.prod(grid)
    total = sum(len(m) for m in methods_per_problem) * cases * points * seeds * repetitions
    limit = limits.max_sweep_runs()
    if total > limit:
        raise _err(file, "grid" if points > 1 else "seeds",
                   f"expands to up to {total:,} runs ({len(methods_per_problem)} problem(s) x "
                   f"their methods x {cases} case(s) x {points:,} grid point(s) x {seeds} "
                   f"seed(s) x {repetitions} repetition(s)), more than a sweep takes "
                   f"({limit:,})", fix="sweep fewer values, or split it into several sweeps; "
                   "the environment variable TRAJOPT_MAX_SWEEP_RUNS raises the limit")
    return total


def _check_method_fields(file: Path, axes: Sequence[str],
                         methods_per_problem: Sequence[Sequence[str]],
                         families: set[str]) -> None:
    """A swept ``method.M.KEY`` must name a method M that runs in the sweep."""
    running = {m for names in methods_per_problem for m in names}
    known = sorted({m for f in families for m in _family_methods(f)})
    for k in axes:
        parts = k.split(".")
        if parts[0] != "method" or len(parts) < 3 or parts[1] in running:
            continue
        if parts[1] in known:
            raise _err(file, k, f"sets an option of method '{parts[1]}', which does not run "
                       "in this sweep", fix="add it to methods = [...], or remove the field "
                       "(runs: " + ", ".join(sorted(running)) + ")")
        raise _err(file, k, f"names method '{parts[1]}', which no problem of the sweep has",
                   fix="methods of its families: " + ", ".join(known))


def _family_methods(family: str) -> list[str]:
    """The names of ``family``'s methods, default first (none for an unknown family)."""
    try:
        return api.methods(family)
    except Exception:
        return []


def _has_path(doc: dict[str, Any], path: str) -> bool:
    node: Any = doc
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return isinstance(node, dict)
