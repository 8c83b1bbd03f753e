"""Reading problem files (TOML) into validated :class:`~trajopt.models.problem.Problem` objects.

One loader serves every family: :func:`load` reads the common header (``family``,
``name``, ``title``, ``units``, ``[method]``, ``[expect]``) and hands a :class:`Reader` to
the family's :meth:`~trajopt.families.Family.parse` (the registry
:func:`trajopt.families.get`).
Every mistake raises :class:`~trajopt.core.errors.ProblemError` naming the file, the field
and the fix.
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Any

from trajopt import families as registry
from trajopt.core import limits
from trajopt.core.errors import ProblemError
from trajopt.families import Family
from trajopt.io.reader import Reader
from trajopt.io.tables import parse_expect, parse_units, read_toml
from trajopt.models.problem import Problem, frozen_mapping

#: Top-level keys a generator may not produce (the file's own header).
_HEADER_KEYS = ("family", "name", "title", "units", "generate", "method", "expect")


def _describe_generate(table: dict[str, Any]) -> str:
    """The generator parameters as one line, e.g. ``generate: kind = "antipodal", n = 100``."""
    def fmt(v: Any) -> str:
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, bool):
            return "true" if v else "false"
        return str(v)

    return "generate: " + ", ".join(f"{k} = {fmt(v)}" for k, v in table.items())


def _merge(explicit: dict[str, Any], generated: dict[str, Any], gen: Reader,
           path: str = "") -> dict[str, Any]:
    """Merge generated data under the file's: tables key by key (recursively) with the
    file's keys winning; anything else set by both at the top level is an error."""
    out = dict(explicit)
    for key, value in generated.items():
        where = f"{path}.{key}" if path else key
        if key not in explicit:
            out[key] = value
        elif isinstance(value, dict) and isinstance(explicit[key], dict):
            out[key] = _merge(explicit[key], value, gen, where)
        elif path:
            continue  # a key inside a table: the file's explicit value wins
        else:
            raise gen.error(None, f"generates '{where}', which the file also sets explicitly",
                            fix=f"remove '{where}' from the file (or the [generate] table)")
    return out


def apply_generate(data: dict[str, Any], file: str | Path | None,
                   units: dict[str, str] | None = None) -> dict[str, Any]:
    """Expand a ``[generate]`` table (docs/problem-format.md, "Generated problems").

    The family's ``generators[kind](reader)`` (:attr:`trajopt.families.Family.generators`)
    turns the table (through a :class:`Reader` named ``generate``, in the file's units)
    into TOML-like data, written in the file's units (see :func:`to_file_units`), which is
    merged into the document: tables key by key with the file's explicit keys winning, any
    other key set by both is a :class:`ProblemError`. The generator parameters are appended
    to ``description``. Returns the document without ``generate``; a document without it is
    returned as is.
    """
    if "generate" not in data:
        return data
    top = Reader(data, file, units=units)
    family = top.str("family")
    gen = top.table("generate", required=True)
    generators = _family(family, top).generators
    if not generators:
        raise gen.error(None, f"family '{family}' has no generators",
                        fix="remove [generate] and write the data out, or use a family that "
                        "has generators")
    if not gen.has("kind"):
        raise gen.error("kind", "is required but missing",
                        fix="add kind = \"...\", one of: " + ", ".join(sorted(generators)))
    kind = gen.str("kind", choices=sorted(generators))
    team = data.get("team")
    gen.context = {"team": team if isinstance(team, dict) else {}}
    generated = generators[kind](gen)
    gen.finish()
    for key in generated:
        if key in _HEADER_KEYS:
            raise RuntimeError(f"generator {family}.{kind} produced header key '{key}'")
    explicit = {k: v for k, v in data.items() if k != "generate"}
    text = generated.pop("description", "")
    merged = _merge(explicit, generated, gen)
    own = explicit.get("description", "")
    if isinstance(own, str):  # else the family's parser reports the bad type
        parts = [p for p in (own, text, _describe_generate(data["generate"])) if p]
        merged["description"] = "\n".join(parts)
    return merged


def _family(name: str, reader: Reader) -> Family:
    """The family ``name`` of the file ``reader`` reads, or a ProblemError listing the
    known ones."""
    family = registry.find(name)
    if family is None:
        raise reader.error("family", f"'{name}' is not a known family",
                           fix="one of: " + ", ".join(registry.names()))
    return family


def _check_sizes(data: dict[str, Any], file: str | Path | None) -> None:
    """Refuse, before any parsing work, nesting deeper than :data:`limits.MAX_DEPTH` and a
    team (any top-level array of tables, or a generator's ``n``) beyond the family's
    :attr:`~trajopt.families.Family.max_agents` (``TRAJOPT_MAX_AGENTS`` overrides it;
    docs/problem-format.md, "Input limits")."""
    depth = limits.nesting_depth(data)
    if depth > limits.MAX_DEPTH:
        deepest = next((k for k, v in data.items()
                        if limits.nesting_depth(v) + 1 >= depth), None)
        raise ProblemError(f"nests arrays or tables more than {limits.MAX_DEPTH} levels deep",
                           file=file, field=deepest,
                           fix="problem files need a few levels; flatten or remove the field")
    family = data.get("family")
    family = family if isinstance(family, str) else ""
    known = registry.find(family)
    default = known.max_agents if known is not None else limits.MAX_AGENTS_OTHER
    for key, v in data.items():
        if isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
            limits.check_team(len(v), family, default, file=file, field=key)
    gen = data.get("generate")
    if isinstance(gen, dict):
        n = gen.get("n")
        if isinstance(n, int) and not isinstance(n, bool):
            limits.check_team(n, family, default, file=file, field="generate.n")


def _check_grid(problem: Problem) -> None:
    """Refuse a problem whose arrays (its family's
    :meth:`~trajopt.families.Family.memory_estimates`: the trajectory, and what the judge
    holds beside it) would not fit in :func:`limits.max_memory_bytes`."""
    for e in registry.get(problem.family).memory_estimates(problem):
        limits.check_memory(e.bytes, e.what, file=problem.source, field=e.field, fix=e.fix)


def parse_data(data: dict[str, Any], file: str | Path | None = None,
               default_name: str = "problem") -> Problem:
    """Build a Problem from an already-parsed TOML document (see :func:`load`); a
    ``[generate]`` table is expanded first (:func:`apply_generate`). Sizes are checked
    first (:mod:`trajopt.core.limits`)."""
    top = Reader(data, file)
    _check_sizes(data, file)
    units = parse_units(top)
    if "generate" in data:
        data = apply_generate(data, file, units)
        _check_sizes(data, file)
        top = Reader(data, file)
        parse_units(top)
    top.units = units
    family = top.str("family")
    parser = _family(family, top).parse
    method = top.table("method")
    default_method = method.str("default", "")
    # wall-clock budget of a solve, seconds whatever the file's time unit (trajopt.core.deadline)
    time_limit = method.float("time_limit_s", None, positive=True)
    options: dict[str, dict[str, Any]] = {}
    for key in method.keys():
        if key in ("default", "time_limit_s"):
            continue
        sub = method.raw(key)
        if not isinstance(sub, dict):
            raise method.error(key, "must be a table of the method's parameters",
                               fix=f"write it as [method.{key}]")
        options[key] = dict(sub)
    common = {
        "name": top.str("name", default_name),
        "family": family,
        "title": top.str("title", ""),
        "description": top.str("description", ""),
        "source": Path(file) if file is not None else None,
        "method": default_method,
        "time_limit": time_limit,
        "expect": parse_expect(top),
        "options": frozen_mapping(options),
    }
    problem = parser(top, common)
    top.finish()
    _check_grid(problem)
    return problem


def load(path: str | Path) -> Problem:
    """Load and validate a problem file.

    ``path`` is a file path, or the name of a bundled problem (see
    :func:`trajopt.io.bundled.bundled_problems`).

    Raises
    ------
    ProblemError
        For a missing or unreadable file, bad TOML, or any invalid field.
    """
    from trajopt.io.bundled import resolve

    p = resolve(path)
    try:
        data = read_toml(p)
    except FileNotFoundError:
        from trajopt.io.bundled import bundled_problems

        close = difflib.get_close_matches(p.stem, list(bundled_problems()), n=3)
        fix = ("did you mean " + " or ".join(f"'{c}'" for c in close) + "? "
               if close else "") + "check the path, or run 'trajopt list' for bundled problems"
        raise ProblemError("no such file or bundled problem", file=p, fix=fix) from None
    return parse_data(data, p, default_name=p.stem)


