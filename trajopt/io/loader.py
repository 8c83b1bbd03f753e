"""Reading problem files (TOML) into validated :class:`~trajopt.models.problem.Problem` objects.

One loader serves every family: :func:`load` reads the common header (``family``,
``name``, ``title``, ``units``, ``[method]``) and hands a :class:`Reader` to the parser of
the family module ``trajopt.families.<family>``. Every mistake raises
:class:`~trajopt.core.errors.ProblemError` naming the file, the field and the fix.
"""

from __future__ import annotations

import difflib
import importlib
import pkgutil
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.core import limits
from trajopt.core.errors import ProblemError
from trajopt.core.units import DEFAULT_UNITS, UNIT_KINDS
from trajopt.io.reader import Reader
from trajopt.models.problem import GraphSpec, Problem, frozen_array, frozen_mapping

#: A family parser: (reader of the whole file, common fields) -> Problem.
FamilyParser = Callable[[Reader, dict[str, Any]], Problem]


def families() -> list[str]:
    """Names of the problem families this installation knows."""
    from trajopt import families as _fam

    return sorted(m.name for m in pkgutil.iter_modules(_fam.__path__) if not m.name.startswith("_"))


def _family_parser(name: str, reader: Reader) -> FamilyParser:
    module = importlib.import_module(f"trajopt.families.{_family_name(name, reader)}")
    return module.parse


def parse_units(reader: Reader) -> dict[str, str]:
    """The file's ``units`` table, e.g. ``units = { length = "mm", angle = "deg" }``."""
    u = reader.table("units")
    units = dict(DEFAULT_UNITS)
    for kind, table in UNIT_KINDS.items():
        units[kind] = u.str(kind, DEFAULT_UNITS[kind], choices=list(table))
    u.finish()
    return units


#: Top-level keys a generator may not produce (the file's own header).
_HEADER_KEYS = ("family", "name", "title", "units", "generate", "method")


def to_file_units(reader: Reader, value: Any, kind: str) -> Any:
    """An SI ``value`` (a number or a nested list/array of numbers) expressed in the
    file's unit of ``kind`` (``"length"``, ``"angle"``, ``"time"``), as plain Python
    floats: what a generator writes so its output reads like the rest of the file."""
    factor = UNIT_KINDS[kind][reader.units[kind]]
    return (np.asarray(value, dtype=float) / factor).tolist()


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

    ``trajopt.families.<family>.GENERATORS[kind](reader)`` turns the table (through a
    :class:`Reader` named ``generate``, in the file's units) into TOML-like data, written
    in the file's units (see :func:`to_file_units`), which is merged into the document:
    tables key by key with the file's explicit keys winning, any other key set by both is
    a :class:`ProblemError`. The generator parameters are appended to ``description``.
    Returns the document without ``generate``; a document without it is returned as is.
    """
    if "generate" not in data:
        return data
    top = Reader(data, file, units=units)
    family = top.str("family")
    gen = top.table("generate", required=True)
    module = importlib.import_module(f"trajopt.families.{_family_name(family, top)}")
    generators: dict[str, Callable[[Reader], dict[str, Any]]] = getattr(module, "GENERATORS",
                                                                        {})
    if not generators:
        raise gen.error(None, f"family '{family}' has no generators",
                        fix="remove [generate] and write the data out, or use a family that "
                        "has generators")
    if not gen.has("kind"):
        raise gen.error("kind", "is required but missing",
                        fix="add kind = \"...\", one of: " + ", ".join(sorted(generators)))
    kind = gen.str("kind", choices=sorted(generators))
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


def _family_name(name: str, reader: Reader) -> str:
    known = families()
    if name not in known:
        raise reader.error("family", f"'{name}' is not a known family",
                           fix="one of: " + ", ".join(known))
    return name


def _check_sizes(data: dict[str, Any], file: str | Path | None) -> None:
    """Refuse, before any parsing work, nesting deeper than :data:`limits.MAX_DEPTH` and a
    team (any top-level array of tables, or a generator's ``n``) beyond the family's
    :func:`limits.max_agents` (docs/problem-format.md, "Input limits")."""
    depth = limits.nesting_depth(data)
    if depth > limits.MAX_DEPTH:
        deepest = next((k for k, v in data.items()
                        if limits.nesting_depth(v) + 1 >= depth), None)
        raise ProblemError(f"nests arrays or tables more than {limits.MAX_DEPTH} levels deep",
                           file=file, field=deepest,
                           fix="problem files need a few levels; flatten or remove the field")
    family = data.get("family")
    family = family if isinstance(family, str) else ""
    for key, v in data.items():
        if isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
            limits.check_team(len(v), family, file=file, field=key)
    gen = data.get("generate")
    if isinstance(gen, dict):
        n = gen.get("n")
        if isinstance(n, int) and not isinstance(n, bool):
            limits.check_team(n, family, file=file, field="generate.n")


def _check_grid(problem: Problem) -> None:
    """Refuse a step budget whose trajectory (every agent's state at every step) would not
    fit in :func:`limits.max_memory_bytes`."""
    n, steps = getattr(problem, "n", None), getattr(problem, "max_steps", None)
    if not isinstance(n, int) or not isinstance(steps, int):
        return
    floats = limits.STATE_FLOATS.get(problem.family, getattr(problem, "dim", 3))
    limits.check_memory(limits.grid_bytes(n, steps + 1, floats),
                        f"the trajectory of {n} agents over max_steps = {steps} steps",
                        file=problem.source, field="consensus.max_steps",
                        fix="lower consensus.max_steps")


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
    parser = _family_parser(family, top)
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
        "options": frozen_mapping(options),
    }
    problem = parser(top, common)
    top.finish()
    _check_default_method(method, family, default_method)
    _check_grid(problem)
    return problem


def _check_default_method(method: Reader, family: str, name: str) -> None:
    """``[method] default`` must name an installed method of the family."""
    if not name:
        return
    from trajopt.planners import methods

    known = [m.name for m in methods(family)]
    if known and name not in known:
        close = difflib.get_close_matches(name, known, n=1)
        raise method.error("default", f"'{name}' is not a method of family '{family}'",
                           fix=(f"did you mean '{close[0]}'? " if close else "")
                           + "one of: " + ", ".join(known))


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


def read_toml(p: Path, *, syntax_doc: str = "docs/problem-format.md") -> dict[str, Any]:
    """The TOML document in file ``p``, read within trajopt's input limits (file size,
    nesting; docs/problem-format.md, 'Input limits'); a UTF-8 byte-order mark is no error.

    Raises FileNotFoundError when there is no such file (the caller says what it expected
    there) and :class:`ProblemError` naming ``p`` for any other reason it cannot be read;
    ``syntax_doc`` is the page a TOML syntax error points to.
    """
    try:
        size = p.stat().st_size if p.is_file() else 0
        if size > limits.max_file_bytes():
            raise ProblemError(
                f"is {size / 1e6:.1f} MB, more than the {limits.max_file_bytes() / 1e6:g} MB "
                "trajopt reads", file=p, fix="use a [generate] table for large teams, or "
                "raise the limit with the environment variable "
                f"TRAJOPT_MAX_FILE_MB={int(size / 1e6) + 1} (docs/problem-format.md, "
                "'Input limits')")
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise
    except UnicodeDecodeError as e:
        raise ProblemError(f"is not UTF-8 text (byte {e.start}: {e.reason})", file=p,
                           fix="save the file as UTF-8 (TOML files are UTF-8)") from None
    except OSError as e:
        raise ProblemError(f"cannot be read ({e.strerror or e})", file=p,
                           fix="check that it is a readable file") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ProblemError(f"is not valid TOML: {e}", file=p,
                           fix=f"see {syntax_doc} for the syntax") from None
    except RecursionError:  # tomllib recurses once per level of [ or {
        raise ProblemError(f"nests arrays or tables more than {limits.MAX_DEPTH} levels deep "
                           "(too deep to read)", file=p,
                           fix="these files need a few levels; flatten the nesting") from None


def parse_graph(reader: Reader, names: Sequence[str], *, key: str = "graph",
                need_spanning_tree: bool = True, default_topology: str | None = None
                ) -> GraphSpec:
    """The ``[graph]`` table: a named ``topology`` or an ``edges`` list.

    ``edges = [[i, j], ...]`` means agent i uses agent j's state; entries are 0-based
    indices or agent names. ``directed = false`` adds each edge both ways; ``weights``
    gives positive edge weights. With ``need_spanning_tree`` (consensus needs one), a
    graph without a rooted spanning tree is an error.
    """
    from trajopt.maths import graph as g

    n = len(names)
    r = reader.table(key)
    has_topo, has_edges = r.has("topology"), r.has("edges")
    if has_topo and has_edges:
        raise r.error("edges", "cannot be given together with 'topology'",
                      fix="keep one of them")
    if not has_topo and not has_edges and default_topology is None:
        raise r.error(None, "needs a 'topology' or an 'edges' list",
                      fix='add topology = "complete" (or leader_follower, cycle, ...)')
    directed = True
    if has_edges:
        directed = r.bool("directed", True)
        raw = r.raw("edges")
        if not isinstance(raw, list) or not all(isinstance(e, list) and len(e) == 2 for e in raw):
            raise r.error("edges", "must be a list of [i, j] pairs",
                          fix='write edges = [[1, 0], [2, 1]] (agent i uses agent j)')
        index = {nm: k for k, nm in enumerate(names)}
        edges = []
        for e_no, e in enumerate(raw):
            pair = []
            for v in e:
                if isinstance(v, str) and v in index:
                    pair.append(index[v])
                elif isinstance(v, int) and not isinstance(v, bool) and 0 <= v < n:
                    pair.append(v)
                else:
                    raise r.error(f"edges[{e_no}]", f"names agent {v!r}, which does not exist",
                                  fix=f"use an index 0..{n - 1} or one of the agent names")
            if pair[0] == pair[1]:
                raise r.error(f"edges[{e_no}]", "is a self-loop", fix="remove it")
            edges.append(pair)
        weights = r.vector("weights", len(edges), None) if r.has("weights") else None
        if weights is not None and (weights <= 0).any():
            raise r.error("weights", "must all be positive")
        A = g.adjacency_from_edges(n, edges, directed=directed, weights=weights)
        topo = None
    else:
        topo = r.str("topology", default_topology, choices=g.TOPOLOGIES)
        A = g.topology(topo, n)
        directed = not g.is_symmetric(A)
    r.finish()
    if need_spanning_tree and n > 1 and topo != "virtual_leaders" and not g.has_spanning_tree(A):
        raise r.error(None, "has no rooted spanning tree, so consensus cannot be reached "
                      "(some agents never hear, even indirectly, from a common agent)",
                      fix="add edges so that one agent's state reaches every other agent")
    return GraphSpec(adjacency=frozen_array(A), topology=topo, directed=directed)
