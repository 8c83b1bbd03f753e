"""A sweep's runs (docs/sweeps.md): the sweep file's problems x methods x cases x grid
points x seeds x repetitions, each override applied where it belongs, refused beyond a
size limit before anything is expanded (:func:`check_size`), each run checked like
``trajopt check`` (:func:`trajopt.api.check`) before any work and keyed by a hash of its
resolved problem document, method, resolved options, seed and repetition
(:func:`run_key`).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from trajopt import api
from trajopt.core import limits
from trajopt.core.errors import ProblemError, SolverNotFound
from trajopt.sweep.schema import (
    REJECTED,
    Run,
    Sweep,
    SweepFile,
    field_error,
    read_sweep_file,
)


def load_sweep(path: str | Path) -> Sweep:
    """Read and expand a sweep file (a path, or a bundled sweep's name) into its runs.

    Every run's problem is built and its method's options resolved here, as ``trajopt
    check`` does (:func:`trajopt.api.check`), so a bad field fails the sweep before any
    work (a :class:`ProblemError` naming the sweep file and the entry); a method that turns
    a problem down as a whole makes a ``rejected`` run instead. Runs whose key repeats (a
    swept field that does not apply to them) are kept once.
    """
    spec = read_sweep_file(path)
    file, methods, axes = spec.file, spec.methods, spec.axes
    per_entry, families, used_methods = _methods_per_problem(spec.entries, methods)
    check_size(file, per_entry, len(spec.cases), [len(v) for v in spec.grid.values()],
               len(spec.seeds), spec.repetitions)
    _check_method_fields(file, axes, per_entry, families)
    runs, applied = _expand(spec, per_entry)
    if isinstance(methods, list):
        unknown = [m for m in methods if m not in used_methods]
        if unknown:
            known = sorted({m for f in families for m in _family_methods(f)})
            raise field_error(file, "methods", "no problem of the sweep has the method(s) "
                              + ", ".join(unknown),
                              fix="methods of its families: " + ", ".join(known))
    unused = [k for k in axes if k not in applied]
    if unused and runs:
        raise field_error(file, unused[0], "applies to no run of the sweep (a generate.* field "
                          "with no [[generate]] entry of a kind that reads it, a method.M.* field "
                          "of a method that does not run)",
                          fix="remove it, or add the problems or methods it is meant for")
    return Sweep(name=spec.name, file=file, runs=runs, axes=axes,
                 description=spec.description, time_limit_s=spec.time_limit_s,
                 scheduler=spec.scheduler, workers=spec.workers, text=spec.text)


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


def _expand(spec: SweepFile, per_entry: Sequence[Sequence[str]]) -> tuple[list[Run], set[str]]:
    """Every run: each problem entry x its methods x cases x grid points x seeds x
    repetitions, the overrides and seed applied where they belong, each run checked
    (:func:`trajopt.api.check`) and a repeated key kept once; and the swept fields that
    applied to some run."""
    file, grid, seeds, seed_field = spec.file, spec.grid, spec.seeds, spec.seed_field
    runs: list[Run] = []
    keys: set[str] = set()
    problems: dict[str, Any] = {}  # canonical document -> its problem, built once
    applied: set[str] = set()
    points = [dict(zip(grid, vals, strict=True)) for vals in itertools.product(*grid.values())]
    for (label, source, base, vfile), names in zip(spec.entries, per_entry, strict=True):
        for case, point, mname, seed, rep in itertools.product(
                spec.cases, points, names, seeds, range(spec.repetitions)):
            over = {**case, **point}
            doc = copy.deepcopy(base)
            coords: dict[str, Any] = dict.fromkeys(spec.axes)
            for k, v in over.items():
                if not _applies(k, doc, mname):
                    continue
                try:
                    set_field(doc, k, copy.deepcopy(v))
                except KeyError as e:
                    raise field_error(file, k, f"cannot be set in {source}: {e.args[0]}") from None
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
        raise field_error(file, getattr(e, "field", None),
                          f"{where}: {msg}", getattr(e, "fix", None)) from None
    try:
        checked = api.check(problems[ckey], [method])
    except ProblemError as e:
        raise field_error(file, e.field, f"{where}, method {method}: {e.message}", e.fix) from None
    except SolverNotFound as e:
        raise field_error(file, "methods", f"{where}, method {method}: {e}") from None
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
        raise field_error(file, "grid" if points > 1 else "seeds",
                          f"expands to up to {total:,} runs ({len(methods_per_problem)} "
                          f"problem(s) x their methods x {cases} case(s) x {points:,} grid "
                          f"point(s) x {seeds} seed(s) x {repetitions} repetition(s)), more "
                          f"than a sweep takes ({limit:,})",
                          fix="sweep fewer values, or split it into several sweeps; the "
                          "environment variable TRAJOPT_MAX_SWEEP_RUNS raises the limit")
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
            raise field_error(file, k, f"sets an option of method '{parts[1]}', which does not run "
                              "in this sweep", fix="add it to methods = [...], or remove the field "
                              "(runs: " + ", ".join(sorted(running)) + ")")
        raise field_error(file, k, f"names method '{parts[1]}', which no problem of the sweep has",
                          fix="methods of its families: " + ", ".join(known))


def _family_methods(family: str) -> list[str]:
    """The names of ``family``'s methods, default first (none for an unknown family)."""
    try:
        return api.methods(family)
    except Exception:
        return []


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


def _has_path(doc: dict[str, Any], path: str) -> bool:
    node: Any = doc
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return isinstance(node, dict)
def run_key(document: dict[str, Any], method: str, options: dict[str, Any],
            seed: int | None, repetition: int) -> str:
    """The run's key: 16 hex digits of the SHA-256 of its resolved problem document,
    method, resolved options, seed and repetition (canonical JSON)."""
    text = json.dumps({"document": document, "method": method, "options": options,
                       "seed": seed, "repetition": repetition}, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
