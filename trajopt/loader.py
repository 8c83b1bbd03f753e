"""Reading problem files (TOML) into validated :class:`~trajopt.problem.Problem` objects.

One loader serves every family: :func:`load` reads the common header (``family``,
``name``, ``title``, ``units``, ``[method]``) and hands a :class:`Reader` to the parser of
the family module ``trajopt.families.<family>``. Every mistake raises
:class:`~trajopt.errors.ProblemError` naming the file, the field and the fix.
"""

from __future__ import annotations

import difflib
import importlib
import pkgutil
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .errors import ProblemError
from .problem import GraphSpec, Problem, frozen_array, frozen_mapping
from .reader import Reader
from .units import DEFAULT_UNITS, UNIT_KINDS

#: A family parser: (reader of the whole file, common fields) -> Problem.
FamilyParser = Callable[[Reader, dict[str, Any]], Problem]


def families() -> list[str]:
    """Names of the problem families this installation knows."""
    from . import families as _fam

    return sorted(m.name for m in pkgutil.iter_modules(_fam.__path__) if not m.name.startswith("_"))


def _family_parser(name: str, reader: Reader) -> FamilyParser:
    known = families()
    if name not in known:
        raise reader.error("family", f"'{name}' is not a known family",
                           fix="one of: " + ", ".join(known))
    module = importlib.import_module(f"trajopt.families.{name}")
    return module.parse


def parse_units(reader: Reader) -> dict[str, str]:
    """The file's ``units`` table, e.g. ``units = { length = "mm", angle = "deg" }``."""
    u = reader.table("units")
    units = dict(DEFAULT_UNITS)
    for kind, table in UNIT_KINDS.items():
        units[kind] = u.str(kind, DEFAULT_UNITS[kind], choices=list(table))
    u.finish()
    return units


def parse_data(data: dict[str, Any], file: str | Path | None = None,
               default_name: str = "problem") -> Problem:
    """Build a Problem from an already-parsed TOML document (see :func:`load`)."""
    top = Reader(data, file)
    units = parse_units(top)
    top.units = units
    family = top.str("family")
    parser = _family_parser(family, top)
    method = top.table("method")
    default_method = method.str("default", "")
    options: dict[str, dict[str, Any]] = {}
    for key in method.keys():
        if key == "default":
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
        "options": frozen_mapping(options),
    }
    problem = parser(top, common)
    top.finish()
    return problem


def load(path: str | Path) -> Problem:
    """Load and validate a problem file.

    ``path`` is a file path, or the name of a bundled problem (see
    :func:`trajopt.bundled.bundled_problems`).

    Raises
    ------
    ProblemError
        For a missing or unreadable file, bad TOML, or any invalid field.
    """
    from .bundled import resolve

    p = resolve(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        from .bundled import bundled_problems

        close = difflib.get_close_matches(p.stem, list(bundled_problems()), n=3)
        fix = ("did you mean " + " or ".join(f"'{c}'" for c in close) + "? "
               if close else "") + "check the path, or run 'trajopt list' for bundled problems"
        raise ProblemError("no such file or bundled problem", file=p, fix=fix) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ProblemError(f"cannot be read ({e})", file=p) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ProblemError(f"is not valid TOML: {e}", file=p,
                           fix="see docs/problem-format.md for the syntax") from None
    return parse_data(data, p, default_name=p.stem)


def parse_graph(reader: Reader, names: Sequence[str], *, key: str = "graph",
                need_spanning_tree: bool = True, default_topology: str | None = None
                ) -> GraphSpec:
    """The ``[graph]`` table: a named ``topology`` or an ``edges`` list.

    ``edges = [[i, j], ...]`` means agent i uses agent j's state; entries are 0-based
    indices or agent names. ``directed = false`` adds each edge both ways; ``weights``
    gives positive edge weights. With ``need_spanning_tree`` (consensus needs one), a
    graph without a rooted spanning tree is an error.
    """
    from . import graph as g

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
