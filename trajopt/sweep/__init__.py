"""Sweeps: many ordinary solves over problems x methods x option overrides x seeds x
repetitions, run as Dask tasks (docs/sweeps.md).

A sweep file (TOML) names problem files and/or ``[[generate]]`` entries, the methods, a
grid and/or a list of overrides (any field of the problem document, by its dotted name:
``generate.n``, ``team.safety``, ``method.relax.phi_deg``), seeds and repetitions.
:func:`load_sweep` expands it into :class:`Run` s, each validated like ``trajopt check``
before any work and keyed by a hash of its resolved problem document, method, resolved
options, seed and repetition. :func:`run_sweep` executes the runs that are not done yet
(serially, on a ``distributed.LocalCluster`` or on an existing Dask scheduler), each one an
ordinary :func:`trajopt.solve` in a forked child process (so that a per-run time limit can
stop a hang, and a crash takes down only that run) whose result folder is written whole
(:meth:`trajopt.models.result.Result.save`), and writes one table of every run (Parquet + CSV).

Sweep folder layout::

    OUT/sweep.json          the sweep's name, axes and file (for ``trajopt report``)
    OUT/runs/<key>/         one result folder per run (summary.json, trajectory.npz)
    OUT/results.parquet     one row per run: coordinates + summary (pyarrow)
    OUT/results.csv         the same table as CSV
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import select
import signal
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajopt.core import limits
from trajopt.core.errors import ProblemError, SolverNotFound
from trajopt.core.progress import Progress
from trajopt.models.result import Result, write_whole
from trajopt.sweep.folder import check_folder, complete_run, text_hash

#: Keys a sweep file may have.
SWEEP_KEYS = ("name", "description", "problems", "generate", "methods", "grid", "cases",
              "seeds", "seed_field", "repetitions", "time_limit_s", "scheduler", "workers")
#: Keys of a ``[[generate]]`` entry that go to the problem document's header (every other
#: scalar key is a parameter of the ``[generate]`` table; a table value is a problem table).
_HEADER = ("family", "name", "title", "description", "units", "method")
#: Coordinates of a run, the first columns of the table.
COORDINATES = ("run", "key", "problem", "source", "method", "seed", "repetition")
#: Columns that differ between two executions of the same sweep (wall times).
TIMING_COLUMNS = ("solve_wall_s",)
#: How long to try to reach a given Dask scheduler, seconds.
CONNECT_TIMEOUT_S = 10
#: Least grace between a run's time limit and the kill of its process, seconds.
KILL_GRACE_S = 10.0
#: Default per-run time limit, seconds.
DEFAULT_TIME_LIMIT_S = 600.0
#: Longest single wait for a run's process, seconds (a longer time limit is waited for in
#: slices: ``select`` cannot take a timeout past the platform's ``time_t``).
SELECT_SLICE_S = 3600.0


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


def _problem_entries(r: dict[str, Any], file: Path) -> list[tuple[str, str, dict, str]]:
    """(label, source, document, validation file) of every problem of the sweep."""
    from trajopt.io.bundled import resolve
    from trajopt.io.tables import read_toml

    out = []
    probs = r.get("problems", [])
    if isinstance(probs, str):
        probs = [probs]
    if not isinstance(probs, list) or not all(isinstance(p, str) for p in probs):
        raise _err(file, "problems", "must be a list of problem files or bundled names",
                   fix='e.g. problems = ["head_on_2", "my_problem.toml"]')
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
    gens = r.get("generate", [])
    if isinstance(gens, dict):
        gens = [gens]
    if not isinstance(gens, list) or not all(isinstance(g, dict) for g in gens):
        raise _err(file, "generate", "must be an array of tables",
                   fix="write each entry as [[generate]] with family, kind and parameters")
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
    check`` does, so a bad field fails the sweep before any work (a :class:`ProblemError`
    naming the sweep file and the entry); a method that turns a problem down as a whole
    makes a ``rejected`` run instead. Runs whose key repeats (a swept field that does not
    apply to them) are kept once.
    """
    from trajopt import planners
    from trajopt.io.loader import parse_data
    from trajopt.io.tables import read_toml

    file = resolve_sweep(path)
    try:
        data = read_toml(file, syntax_doc="docs/sweeps.md")
    except FileNotFoundError:
        raise _err(file, None, "no such sweep file or bundled sweep",
                   fix="check the path; bundled sweeps: " + ", ".join(
                       sorted(p.stem for p in sweeps_dir().glob("*.toml")))) from None
    text = file.read_text(encoding="utf-8-sig")  # kept with the sweep's results
    for k in data:
        if k not in SWEEP_KEYS:
            import difflib

            close = difflib.get_close_matches(k, SWEEP_KEYS, n=1)
            raise _err(file, k, "is not a field of a sweep file",
                       fix=(f"did you mean '{close[0]}'? " if close else "")
                       + "fields: " + ", ".join(SWEEP_KEYS))
    name = data.get("name", file.stem)
    entries = _problem_entries(data, file)
    methods = _method_names(data.get("methods"), file)
    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise _err(file, "grid", "must be a table of dotted field names and value lists",
                   fix='e.g. [grid] "generate.n" = [11, 30]')
    grid = _flatten(grid, file, "grid")
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise _err(file, f"grid.{k}", "must be a non-empty list of values",
                       fix=f'e.g. "{k}" = [1, 2]')
    cases = data.get("cases", [{}])
    if not isinstance(cases, list) or not all(isinstance(c, dict) for c in cases) or not cases:
        raise _err(file, "cases", "must be an array of tables of dotted field names",
                   fix='write each as [[cases]] with e.g. "team.safety" = 0.2')
    cases = [_flatten(c, file, f"cases[{i}]") for i, c in enumerate(cases)]
    seeds = _int_list(data.get("seeds"), file, "seeds", [0])
    reps = data.get("repetitions", 1)
    if not isinstance(reps, int) or isinstance(reps, bool) or reps < 1:
        raise _err(file, "repetitions", "must be a positive integer", fix="e.g. repetitions = 3")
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
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool)
                                or workers < 1):
        raise _err(file, "workers", "must be a positive integer", fix="e.g. workers = 2")
    axes = list(dict.fromkeys([k for c in cases for k in c] + list(grid)))
    if seed_field in axes:
        raise _err(file, seed_field, f"is swept and is also the seed field (seed_field = "
                   f"'{seed_field}')", fix="sweep seeds with seeds = [...] instead")

    runs: list[Run] = []
    keys: set[str] = set()
    problems: dict[str, Any] = {}
    used_methods: set[str] = set()
    families: set[str] = set()
    per_entry: list[list[str]] = []
    for _, _, base, _ in entries:
        family = str(base.get("family", ""))
        families.add(family)
        family_methods = [m.name for m in _safe_methods(family)]  # unknown: parse_data names it
        default = (base.get("method") or {}).get("default") if isinstance(
            base.get("method"), dict) else None
        if methods is None:
            names = [default or (family_methods[0] if family_methods else "")]
        elif methods == "all":
            names = family_methods
        else:
            names = [m for m in methods if m in family_methods]
            used_methods.update(names)
        per_entry.append(names)
    check_size(file, per_entry, len(cases), [len(v) for v in grid.values()], len(seeds), reps)
    _check_method_fields(file, axes, per_entry, families)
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
            ckey = json.dumps(doc, sort_keys=True, default=repr)
            try:
                if ckey not in problems:
                    problems[ckey] = parse_data(copy.deepcopy(doc), Path(vfile),
                                                default_name=label)
                p = problems[ckey]
                planners.check_default(p)
                m = planners.get(p.family, mname)
            except (ProblemError, SolverNotFound) as e:
                msg = e.message if isinstance(e, ProblemError) else str(e)
                raise _err(file, getattr(e, "field", None),
                           f"{where}: {msg}", getattr(e, "fix", None)) from None
            rejected = None
            try:
                opts = planners.resolve_options(p, m, None)
            except ProblemError as e:
                if e.field != f"method.{mname}":
                    raise _err(file, e.field, f"{where}, method {mname}: {e.message}",
                               e.fix) from None
                rejected = f"{REJECTED}{e.message}" + (f" (fix: {e.fix})" if e.fix else "")
                opts = {}
            except SolverNotFound as e:
                raise _err(file, "methods", f"{where}, method {mname}: {e}") from None
            key = run_key(doc, mname, opts, applied_seed, rep)
            if key in keys:
                continue
            keys.add(key)
            runs.append(Run(len(runs), key, label, source, mname, applied_seed, rep, coords,
                            doc, vfile, rejected))
    if isinstance(methods, list):
        unknown = [m for m in methods if m not in used_methods]
        if unknown:
            known = sorted({m.name for f in families for m in _safe_methods(f)})
            raise _err(file, "methods", "no problem of the sweep has the method(s) "
                       + ", ".join(unknown), fix="methods of its families: " + ", ".join(known))
    unused = [k for k in axes if k not in applied]
    if unused and runs:
        raise _err(file, unused[0], "applies to no run of the sweep (a generate.* field "
                   "with no [[generate]] entry of a kind that reads it, a method.M.* field "
                   "of a method that does not run)",
                   fix="remove it, or add the problems or methods it is meant for")
    desc = data.get("description", "")
    return Sweep(name=str(name), file=file, runs=runs, axes=axes, description=str(desc),
                 time_limit_s=float(limit), scheduler=scheduler, workers=workers, text=text)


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
    known = sorted({m.name for f in families for m in _safe_methods(f)})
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


def _safe_methods(family: str) -> list[Any]:
    from trajopt import planners

    try:
        return planners.methods(family)
    except Exception:
        return []


def _has_path(doc: dict[str, Any], path: str) -> bool:
    node: Any = doc
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return isinstance(node, dict)


# -- executing one run ---------------------------------------------------------------------

#: ``solver(problem, method) -> Result``: what a run calls (default :func:`trajopt.solve`).
Solver = Callable[[Any, str], Result]


def _default_solver(problem: Any, method: str, time_limit_s: float | None = None) -> Result:
    """:func:`trajopt.solve` with the run's time limit as its own budget (the smaller of
    the sweep's and the file's ``[method] time_limit``): a run that uses it up ends
    ``stalled`` with the states computed so far, as ``trajopt solve --time-limit`` does."""
    from trajopt import api

    own = getattr(problem, "time_limit", None)
    budgets = [v for v in (time_limit_s, own) if v is not None]
    return api.solve(problem, method, time_limit=min(budgets) if budgets else None)


def hard_limit(time_limit_s: float) -> float:
    """When a run's process is killed, seconds after its start: the time limit plus a grace
    of a tenth of it (at least :data:`KILL_GRACE_S`) for the solve to stop at its own
    budget and be saved."""
    return time_limit_s + max(KILL_GRACE_S, 0.1 * time_limit_s)


def _problem(run: Run) -> Any:
    from trajopt.io.loader import parse_data

    return parse_data(copy.deepcopy(run.document), Path(run.file), default_name=run.problem)


def _save_failed(run: Run, folder: Path, message: str, wall: float) -> dict[str, Any]:
    """Record a run that produced no result (rejected, raised, timed out, crashed): a
    result folder holding the initial state, status ``error`` and ``message``."""
    from trajopt import planners
    from trajopt.metrics import evaluate

    r = planners.failed(_problem(run), run.method, message, wall)
    evaluate(r)
    r.save(folder)
    return r.summary


def _solve_and_save(run: Run, folder: Path, solver: Solver | None,
                    time_limit_s: float | None = None) -> dict[str, Any]:
    t0 = time.perf_counter()
    try:
        r = (_default_solver(_problem(run), run.method, time_limit_s) if solver is None
             else solver(_problem(run), run.method))
    except Exception as e:  # a run that raises is recorded, the sweep goes on
        return _save_failed(run, folder, f"raised {type(e).__name__}: {e}",
                            time.perf_counter() - t0)
    r.save(folder)
    return r.summary


def _signal_name(status: int) -> str:
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            return f"killed by signal {signal.Signals(sig).name}"
        except ValueError:
            return f"killed by signal {sig}"
    return f"exited with code {os.WEXITSTATUS(status)}"


def _die_with_parent() -> None:
    """In a forked child: be killed when the parent (the worker) dies, so that a run
    orphaned by a killed worker does not race the retry of the same run (Linux; elsewhere
    the orphan finishes its run)."""
    parent = os.getppid()
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before prctl
        os._exit(70)


def execute(run: Run, out: str | Path, time_limit_s: float | None = DEFAULT_TIME_LIMIT_S,
            solver: Solver | None = None) -> dict[str, Any]:
    """Execute one run (on a Dask worker, or in this process for a serial sweep) and return
    its summary; its result folder ``out/runs/<key>`` is written whole.

    The solve runs in a forked child process (where ``os.fork`` exists). The default
    solver gets ``time_limit_s`` as its own budget (a run that uses it up ends ``stalled``,
    holding the states computed so far); a run still going at :func:`hard_limit` (a
    planner stuck in native code, or a ``solver`` that ignores the limit) is killed and
    recorded as ``error`` ("timed out"), and one that crashes (a signal, ``os._exit``) is
    recorded with how it died; this process (the worker) goes on. A run that raises is
    recorded with its exception.
    """
    folder = Path(out) / "runs" / run.key
    if run.rejected:
        return _save_failed(run, folder, run.rejected, 0.0)
    if not hasattr(os, "fork"):
        return _solve_and_save(run, folder, solver, time_limit_s)
    t0 = time.perf_counter()
    rfd, wfd = os.pipe()
    with warnings.catch_warnings():  # Python >= 3.12 warns about fork in a threaded process
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:  # the child: solve, save, report the summary, leave without cleanup
        code = 0
        try:
            os.close(rfd)
            _die_with_parent()
            # Ctrl-C reaches the whole process group: the parent (worker or serial sweep)
            # decides, and kills this child if it stops; a run is not an error for it
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            summary = _solve_and_save(run, folder, solver, time_limit_s)
            payload = json.dumps(summary, default=repr).encode()
            view = memoryview(payload)
            while view:
                view = view[os.write(wfd, view):]
        except BaseException:  # noqa: B036  (nothing may escape a forked child)
            code = 70
        finally:
            os._exit(code)
    os.close(wfd)
    chunks: list[bytes] = []
    deadline = None if time_limit_s is None else t0 + hard_limit(time_limit_s)
    timed_out = False
    stop = True  # kill the child unless it finished (timed out, or this process stops)
    try:
        while True:
            wait = None if deadline is None else max(0.0, deadline - time.perf_counter())
            ready, _, _ = select.select([rfd], [], [], None if wait is None
                                        else min(wait, SELECT_SLICE_S))
            if not ready:
                if wait is not None and wait <= SELECT_SLICE_S:
                    timed_out = True
                    break
                continue
            chunk = os.read(rfd, 1 << 16)
            if not chunk:
                stop = False
                break
            chunks.append(chunk)
    finally:
        os.close(rfd)
        if stop:
            os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
    wall = time.perf_counter() - t0
    if timed_out:
        return _save_failed(run, folder, f"timed out: killed still running "
                            f"{hard_limit(time_limit_s):g} s after its start (the sweep's "
                            f"per-run time limit is {time_limit_s:g} s)", wall)
    if chunks and status == 0:
        return json.loads(b"".join(chunks))
    return _save_failed(run, folder, f"the run's process {_signal_name(status)}", wall)


def _execute_packed(run: Run, out: str, time_limit_s: float | None,
                    solver: bytes | None) -> dict[str, Any]:
    """:func:`execute` with the solver as cloudpickle bytes (a Dask task)."""
    import cloudpickle

    return execute(run, out, time_limit_s, None if solver is None else cloudpickle.loads(solver))


# -- the sweep ------------------------------------------------------------------------------

def done_runs(sweep: Sweep, out: str | Path, *, retry_errors: bool = False
              ) -> dict[str, dict[str, Any]]:
    """Summaries of the runs whose result folder already exists in ``out`` (by key); with
    ``retry_errors``, runs recorded as ``error`` count as not done."""
    done = {}
    for run in sweep.runs:
        s = complete_run(Path(out) / "runs" / run.key)
        if s is None or (retry_errors and s.get("status") == "error"):
            continue
        done[run.key] = s
    return done


def row(run: Run, summary: dict[str, Any]) -> dict[str, Any]:
    """One row of the table: the run's coordinates then its summary (without the summary's
    ``problem`` and ``method``, which the coordinates hold)."""
    out = run.coordinates()
    out["family"] = summary.get("family")
    for k, v in summary.items():
        if k not in ("problem", "method", "family"):
            out[k] = v
    return out


def _column(values: list[Any]) -> Any:
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, pa.int64())
    if present and all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else v if isinstance(v, str) else
                     json.dumps(v, default=repr) for v in values], pa.string())


def write_table(rows: Sequence[dict[str, Any]], out: str | Path) -> Path:
    """Write ``rows`` to ``out/results.parquet`` and ``out/results.csv`` (columns: the
    union of the rows' keys in order of first appearance; each file replaced whole)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    out = Path(out)
    cols = list(dict.fromkeys(k for r in rows for k in r))
    table = pa.table({c: _column([r.get(c) for r in rows]) for c in cols}) if cols else (
        pa.table({c: pa.array([], pa.string()) for c in COORDINATES}))
    write_whole(out / "results.csv", lambda p: pacsv.write_csv(table, p))
    return write_whole(out / "results.parquet", lambda p: pq.write_table(table, p))


def read_table(out: str | Path) -> list[dict[str, Any]]:
    """The sweep's table (``out/results.parquet``) as a list of row dicts."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(out) / "results.parquet").to_pylist()


def same_table(a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]], *,
               ignore: Iterable[str] = TIMING_COLUMNS, rtol: float = 1e-9) -> list[str]:
    """The differences between two sweep tables (empty when they agree): same runs, same
    columns, equal values except the ``ignore`` d ones, floats within ``rtol``."""
    skip = set(ignore)
    diffs = []
    if len(a) != len(b):
        return [f"{len(a)} rows against {len(b)}"]
    for ra, rb in zip(a, b, strict=True):
        if set(ra) != set(rb):
            diffs.append(f"run {ra.get('run')}: columns {sorted(set(ra) ^ set(rb))} differ")
            continue
        for k, va in ra.items():
            vb = rb[k]
            if k in skip or va == vb:
                continue
            if isinstance(va, float) and isinstance(vb, float) and (
                    abs(va - vb) <= rtol * max(abs(va), abs(vb)) or (va != va and vb != vb)):
                continue
            diffs.append(f"run {ra.get('run')} ({ra.get('problem')}, {ra.get('method')}): "
                         f"{k} = {va!r} against {vb!r}")
    return diffs


def check_sweep_folder(sweep: Sweep, out: str | Path, flag: str = "out") -> None:
    """Check, before any run, that ``out`` can take ``sweep``'s folder: new, empty, or
    this sweep file's own (:func:`trajopt.sweep.folder.check_folder`); a
    :class:`ProblemError` naming the folder, ``flag`` and the fix otherwise."""
    check_folder(out, flag, file=sweep.file, text=sweep.text, name=sweep.name)


def _write_meta(sweep: Sweep, out: Path) -> None:
    meta = {"name": sweep.name, "description": sweep.description,
            "file": str(sweep.file.resolve()), "sha256": text_hash(sweep.text),
            "axes": sweep.axes, "runs": len(sweep.runs), **sweep.meta}
    write_whole(out / "sweep.json", lambda p: p.write_text(json.dumps(meta, indent=2) + "\n"))
    write_whole(out / "sweep.toml", lambda p: p.write_text(sweep.text))


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did: the table's rows and how many runs it executed now."""

    rows: list[dict[str, Any]]
    executed: int
    skipped: int
    table: Path


#: Scheduler settings for sweeps (set for the local cluster; give them to a scheduler you
#: start, e.g. as ``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=1`` and
#: ``DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION=1.0``, see docs/sweeps.md).
SCHEDULER_CONFIG = {"distributed.scheduler.allowed-failures": 1,
                    "distributed.scheduler.worker-saturation": 1.0}


def _local_cluster(workers: int | None) -> Any:
    import dask
    from distributed import LocalCluster

    # a run that kills its worker is retried once on another (the kill may not have been
    # the run's fault), then recorded as error; a worker holds one run at a time, so that a
    # worker's death makes only the run it was executing suspect
    with dask.config.set(SCHEDULER_CONFIG):
        return LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                            processes=True, host="127.0.0.1", dashboard_address=None)


def run_sweep(sweep: Sweep, out: str | Path, *, scheduler: str | None = None,
              workers: int | None = None, serial: bool = False,
              time_limit_s: float | None = None, retry_errors: bool = False,
              progress: bool = False, solver: Solver | None = None,
              client: Any = None) -> SweepOutcome:
    """Execute the sweep's runs that are not done in ``out`` yet and write its table.

    Parameters
    ----------
    out
        The sweep folder (see the module docstring): new, empty, or this sweep's own
        (:func:`check_sweep_folder`; another sweep's folder, or one holding other files, is
        a :class:`ProblemError` before any run). Runs whose result folder holds a whole
        result there are skipped (with ``retry_errors``, except those recorded as
        ``error``); an incomplete one (:func:`complete_run`) runs again.
    scheduler
        Address of an existing Dask scheduler (``tcp://HOST:PORT``); default: the sweep
        file's ``scheduler``, else a ``distributed.LocalCluster`` of ``workers`` processes
        (default: the file's ``workers``, else the number of cores) on 127.0.0.1. Its
        workers must see ``out`` at the same path (one machine, or a shared filesystem).
    serial
        Run in this process, one run after another, without Dask.
    time_limit_s
        Per-run limit, seconds (default: the file's ``time_limit_s``).
    progress
        Show the progress over runs on stderr (:class:`trajopt.core.progress.Progress`: a bar
        on a terminal, a line every few seconds elsewhere).
    solver
        ``solver(problem, method) -> Result`` instead of :func:`trajopt.solve` (tests).
    client
        A ``distributed.Client`` to use as is.
    """
    out = Path(out)
    check_sweep_folder(sweep, out)
    out.mkdir(parents=True, exist_ok=True)
    _write_meta(sweep, out)  # first: the folder is this sweep's from now on
    (out / "runs").mkdir(exist_ok=True)
    limit = sweep.time_limit_s if time_limit_s is None else time_limit_s
    done = done_runs(sweep, out, retry_errors=retry_errors)
    todo = [r for r in sweep.runs if r.key not in done]
    summaries = dict(done)
    prog = _RunsProgress(enabled=progress, desc=f"sweep {sweep.name}")
    prog.start(len(todo))
    errors = 0

    def record(run: Run, summary: dict[str, Any]) -> None:
        nonlocal errors
        summaries[run.key] = summary
        errors += summary.get("status") == "error"
        prog.update(1, errors=errors)

    try:
        if serial or not todo:
            for run in todo:
                record(run, execute(run, out, limit, solver))
        else:
            _run_on_dask(todo, out, limit, solver, record,
                         client=client, scheduler=scheduler or sweep.scheduler,
                         workers=workers or sweep.workers, source=sweep.file)
    finally:
        prog.close()
        rows = [row(r, summaries[r.key]) for r in sweep.runs if r.key in summaries]
        table = write_table(rows, out)
    return SweepOutcome(rows=rows, executed=len(summaries) - len(done), skipped=len(done),
                        table=table)


class _RunsProgress(Progress):
    """The progress of trajopt.core.progress (a bar on a terminal, a line every few seconds
    elsewhere), counting runs; its last line says how many ran and how long they took."""

    def final_line(self, steps: int | None = None) -> str:
        return f"{self.desc}: {self._n} runs in {time.perf_counter() - self._t0:.1f} s"


def _run_on_dask(todo: list[Run], out: Path, limit: float | None, solver: Solver | None,
                 record: Callable[[Run, dict[str, Any]], None], *, client: Any,
                 scheduler: str | None, workers: int | None,
                 source: Path | None = None) -> None:
    """Submit every run as a Dask task and record each as it completes; a task that fails
    outside the run (its worker died more often than the scheduler allows) is recorded as
    ``error`` with the scheduler's message."""
    from distributed import Client, as_completed

    own: list[Any] = []
    if client is None:
        if scheduler:
            try:
                client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as e:
                raise ProblemError(f"cannot reach the Dask scheduler at '{scheduler}' "
                                   f"({type(e).__name__}: {e})", file=source,
                                   field="scheduler (or --scheduler)",
                                   fix="start one (dask scheduler; dask worker ADDRESS), or "
                                   "leave the scheduler out for a local cluster") from None
        else:
            cluster = _local_cluster(workers)
            own.append(cluster)
            client = Client(cluster)
        own.insert(0, client)
    try:
        by_key = {}
        futures = []
        # a solver other than trajopt.solve travels as cloudpickle bytes: Dask pickles a
        # task by reference when it can, and the scheduler unpickles it
        packed = None
        if solver is not None:
            import cloudpickle

            packed = cloudpickle.dumps(solver)
        # the task's key names the run and the sweep folder: two sweeps on one scheduler
        # with the same run (into two folders) are two tasks
        where = hashlib.sha256(str(Path(out).resolve()).encode()).hexdigest()[:8]
        for run in todo:
            fut = client.submit(_execute_packed, run, str(out), limit, packed,
                                key=f"trajopt-run-{run.key}-{where}", pure=False)
            by_key[fut.key] = run
            futures.append(fut)
        for fut in as_completed(futures):
            run = by_key[fut.key]
            if fut.status == "cancelled":  # not run: a restart of the sweep does it
                continue
            if fut.status == "finished":
                summary = fut.result()
            else:
                exc = fut.exception()
                msg = f"{type(exc).__name__}: {exc}"
                if type(exc).__name__ == "KilledWorker":
                    msg = f"killed its worker (the scheduler gave up on it): {exc}"
                summary = _save_failed(run, out / "runs" / run.key, msg, 0.0)
            fut.release()
            record(run, summary)
    finally:
        for obj in own:
            obj.close()


#: The message prefix of a run its method declined without solving (recorded as ``error``).
REJECTED = "rejected: "


def is_rejected(row: dict[str, Any]) -> bool:
    """Whether a table row is a run its method declined without solving (message
    ``rejected: ...``): neither a success nor a failure of the method."""
    return str(row.get("message") or "").startswith(REJECTED)


def status_counts(rows: Iterable[dict[str, Any]]) -> dict[str, int]:
    """Runs per status, e.g. ``{"reached": 40, "stalled": 2}``."""
    counts: dict[str, int] = {}
    for r in rows:
        counts[str(r.get("status"))] = counts.get(str(r.get("status")), 0) + 1
    return counts


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: trajopt sweep SWEEP.toml")
