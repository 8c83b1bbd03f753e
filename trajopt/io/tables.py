"""The tables every problem file may have, read the same way by every family: ``units``,
``[graph]`` and ``[network]``; and the bounded TOML read of a whole file.

Every mistake raises :class:`~trajopt.core.errors.ProblemError` naming the file, the field
and the fix. The loader (:mod:`trajopt.io.loader`) and the family parsers use these.
"""

from __future__ import annotations

import math
import re
import stat
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.core import limits
from trajopt.core.errors import ProblemError
from trajopt.core.units import DEFAULT_UNITS, LENGTH_UNITS, UNIT_KINDS
from trajopt.io import toml_depth
from trajopt.io.reader import Reader
from trajopt.models.network import MAX_LOSSY_AGENTS, NetworkSpec, Phase
from trajopt.models.problem import Expectation, GraphSpec, frozen_array
from trajopt.models.result import Status


def parse_expect(reader: Reader) -> Expectation | None:
    """The ``[expect]`` table of a problem file (docs/problem-format.md, "Expected
    outcome"): ``status`` (default ``reached``) and ``why`` (required unless ``reached``);
    None when the file has no such table."""
    if not reader.has("expect"):
        reader.raw("expect", None)  # mark it read
        return None
    e = reader.table("expect")
    status = e.str("status", str(Status.REACHED), choices=[str(s) for s in Status])
    why = e.str("why", "").strip()
    if status != Status.REACHED and not why:
        raise e.error("why", f"is required with status = \"{status}\": a run that is not "
                      "expected to reach its goals must say what holds it back",
                      fix='add why = "..." (e.g. what the thesis reports, or which '
                      'constraint stops the team)')
    e.finish()
    return Expectation(status=status, why=why)


def parse_units(reader: Reader) -> dict[str, str]:
    """The file's ``units`` table, e.g. ``units = { length = "mm", angle = "deg" }``."""
    u = reader.table("units")
    units = dict(DEFAULT_UNITS)
    for kind, table in UNIT_KINDS.items():
        units[kind] = u.str(kind, DEFAULT_UNITS[kind], choices=list(table))
    u.finish()
    return units


def to_file_units(reader: Reader, value: Any, kind: str) -> Any:
    """An SI ``value`` (a number or a nested list/array of numbers) expressed in the
    file's unit of ``kind`` (``"length"``, ``"angle"``, ``"time"``), as plain Python
    floats: what a generator writes so its output reads like the rest of the file."""
    factor = UNIT_KINDS[kind][reader.units[kind]]
    return (np.asarray(value, dtype=float) / factor).tolist()


def read_toml(p: Path, *, syntax_doc: str = "docs/problem-format.md") -> dict[str, Any]:
    """The TOML document in file ``p``, read within trajopt's input limits (file size,
    nesting; docs/problem-format.md, 'Input limits'); a UTF-8 byte-order mark is no error.

    Both limits hold before the parser runs: at most :func:`limits.max_file_bytes` bytes
    are read (a device or a pipe is refused, not read without end), and the text is
    pre-scanned (:func:`trajopt.io.toml_depth.nesting_depth`) for tables, dotted keys and
    brackets nested deeper than :data:`limits.MAX_DEPTH` (a file of dotted keys 100 000
    deep would make ``tomllib`` grow past 23 GB).

    Raises FileNotFoundError when there is no such file (the caller says what it expected
    there) and :class:`ProblemError` naming ``p`` for any other reason it cannot be read;
    ``syntax_doc`` is the page a TOML syntax error points to.
    """
    text = _read_text(p)
    deep = toml_depth.nesting_depth(text, limits.MAX_DEPTH)
    if deep.depth > limits.MAX_DEPTH:
        raise ProblemError(f"nests tables, dotted keys or arrays more than {limits.MAX_DEPTH} "
                           f"levels deep (at line {deep.line}), so it is not read",
                           file=p, field=deep.key,
                           fix="problem files need a few levels; flatten or remove it")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ProblemError(f"is not valid TOML: {e}", file=p,
                           fix=f"see {syntax_doc} for the syntax") from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits (int() refuses it)
        raise ProblemError(f"holds a value TOML cannot read here: {str(e)[:120]}", file=p,
                           fix="write numbers with at most 16 significant digits") from None
    except RecursionError:  # tomllib recurses once per level of [ or { (pre-scanned)
        raise ProblemError(f"nests arrays or tables more than {limits.MAX_DEPTH} levels deep "
                           "(too deep to read)", file=p,
                           fix="these files need a few levels; flatten the nesting") from None


def _read_text(p: Path) -> str:
    """The text of the regular file ``p``, at most :func:`limits.max_file_bytes` bytes
    (read no further), UTF-8 with an optional byte-order mark."""
    limit = limits.max_file_bytes()
    too_big = ProblemError(
        f"is more than the {limit / 1e6:g} MB trajopt reads", file=p,
        fix="use a [generate] table for large teams, or raise the limit with the "
        "environment variable TRAJOPT_MAX_FILE_MB (docs/problem-format.md, 'Input limits')")
    try:
        st = p.stat()
        if stat.S_ISDIR(st.st_mode):
            raise ProblemError("is a folder, not a file", file=p,
                               fix="give the path of a .toml file")
        if not stat.S_ISREG(st.st_mode):
            raise ProblemError("is not a regular file (a device, pipe or socket)", file=p,
                               fix="give the path of a .toml file")
        if st.st_size > limit:
            gb = st.st_size / 1e6
            raise ProblemError(
                f"is {gb:.1f} MB, more than the {limit / 1e6:g} MB trajopt reads", file=p,
                fix="use a [generate] table for large teams, or raise the limit with the "
                f"environment variable TRAJOPT_MAX_FILE_MB={int(gb) + 1} "
                "(docs/problem-format.md, 'Input limits')")
        with p.open("rb") as f:
            raw = f.read(limit + 1)  # a file that grew since stat() is cut here
        if len(raw) > limit:
            raise too_big
        return raw.decode("utf-8-sig")
    except FileNotFoundError:
        raise
    except UnicodeDecodeError as e:
        raise ProblemError(f"is not UTF-8 text (byte {e.start}: {e.reason})", file=p,
                           fix="save the file as UTF-8 (TOML files are UTF-8)") from None
    except OSError as e:
        raise ProblemError(f"cannot be read ({e.strerror or e})", file=p,
                           fix="check that it is a readable file") from None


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


def parse_network(r: Any, names: Sequence[str], adjacency: np.ndarray, dt: float, *,
                  range_unit: str = "length", metric: str = "euclidean"
                  ) -> NetworkSpec | None:
    """The ``[network]`` table of reader ``r`` (the whole file), or None when absent.

    ``adjacency`` is the file's ``[graph]`` (every scheduled graph must be part of it),
    ``dt`` the step in seconds (for a phase's ``duration``), ``range_unit`` the unit kind of
    ``range`` (``"length"`` or ``"angle"``) and ``metric`` how it is measured.
    Every mistake is a :class:`~trajopt.core.errors.ProblemError` naming the field and the fix.
    """
    if not r.has("network"):
        return None
    net = r.table("network")
    loss = net.float("loss", 0.0)
    if loss < 0.0:
        raise net.error("loss", f"is {loss:g}, a probability cannot be negative",
                        fix="use 0 <= loss < 1 (e.g. loss = 0.1 for 10 %)")
    if loss >= 1.0:
        raise net.error("loss", f"is {loss:g}: with every message lost nobody ever hears "
                        "anybody", fix="use 0 <= loss < 1 (e.g. loss = 0.1 for 10 %)")
    if loss > 0 and len(names) > MAX_LOSSY_AGENTS:
        raise net.error("loss", f"is given for {len(names)} agents: a lossy network holds "
                        f"n x n values, at most {MAX_LOSSY_AGENTS} agents are supported",
                        fix="use loss = 0 (range and schedule have no such limit) or a "
                        "smaller team; MAX_LOSSY_AGENTS in trajopt/models/network.py sets "
                        "the limit")
    seed = net.int("seed", 0, min=0, max=2 ** 53)
    rng = net.float("range", None, unit=range_unit)
    if rng is not None and rng <= 0:
        raise net.error("range", "must be positive (agents farther apart than it do not hear "
                        "each other)", fix="give the communication range, e.g. range = "
                        + ("30 (in the file's angle unit)" if range_unit == "angle"
                                              else "1000 (in the file's length unit)"))
    repeat = net.bool("repeat", True)
    phases = []
    if net.has("schedule"):
        entries = net.tables("schedule")
        if not entries:
            raise net.error("schedule", "is empty", fix="give at least one "
                            "[[network.schedule]] entry with steps and a graph, or remove "
                            "'schedule'")
        for e in entries:
            phases.append(_phase(e, names, adjacency, dt, parse_graph))
    net.finish()
    return NetworkSpec(loss=loss, seed=seed, range=rng, metric=metric,
                       schedule=tuple(phases), repeat=repeat)


def _phase(e: Any, names: Sequence[str], adjacency: np.ndarray, dt: float,
           parse_graph: Any) -> Phase:
    """One ``[[network.schedule]]`` entry: ``steps`` or ``duration``, and ``graph``."""
    if e.has("steps") == e.has("duration"):
        raise e.error(None, "needs exactly one of 'steps' and 'duration'",
                      fix="e.g. steps = 20 (or duration = 2.0, in the file's time unit)")
    if e.has("steps"):
        steps = e.int("steps", min=1, max=10 ** 9)
    else:
        duration = e.float("duration", unit="time", positive=True)
        steps = round(duration / dt)
        if steps > 10 ** 9:
            raise e.error("duration", f"is {duration:g} s, more than 10^9 steps of dt",
                          fix="use a shorter duration (the schedule repeats by itself)")
        if steps < 1 or not math.isclose(steps * dt, duration, rel_tol=1e-6, abs_tol=1e-12):
            raise e.error("duration", f"is {duration:g} s, not a whole number of steps of "
                          f"dt = {dt:g} s", fix="use a multiple of consensus.dt, or steps")
    if not e.has("graph"):
        raise e.error("graph", "is required but missing",
                      fix='add graph = { topology = "cycle" } or graph = { edges = [[1, 0]] }')
    spec = parse_graph(e, list(names), key="graph", need_spanning_tree=False)
    mask = np.asarray(spec.adjacency) != 0
    extra = np.argwhere(mask & (np.asarray(adjacency) == 0))
    if extra.size:
        i, j = (int(v) for v in extra[0])
        raise e.error("graph", f"has the edge [{i}, {j}] ('{names[i]}' uses '{names[j]}'), "
                      "which [graph] does not have: [graph] lists the links that may exist",
                      fix=f"add [{i}, {j}] to [graph] (e.g. topology = \"complete\"), or "
                      "remove it here")
    e.finish()
    return Phase(mask=mask, steps=int(steps))


_LENGTH_RE = re.compile(r"^\s*([-+]?[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*([a-zA-Z]+)\s*$")


def read_length(r: Reader, key: str, default: Any = None, *, min: float | None = None
                ) -> float | None:
    """A length in metres: a number in the file's length unit, or a string with a unit
    (``"5 nmi"``, ``"35000 ft"``; units: m, mm, cm, km, nmi, ft)."""
    v = r.raw(key, default)
    if v is default:
        return default
    if isinstance(v, str):
        m = _LENGTH_RE.match(v)
        if not m or m.group(2) not in LENGTH_UNITS:
            raise r.error(key, f"'{v}' is not a length with a unit",
                          fix='write e.g. "5 nmi" or "35000 ft" (units: '
                          + ", ".join(LENGTH_UNITS) + "), or a plain number")
        value_in_file = float(m.group(1))  # "1e999 km" reads as inf: checked below
        r.check_si(key, [value_in_file], LENGTH_UNITS[m.group(2)])
        out = value_in_file * LENGTH_UNITS[m.group(2)]
    else:
        out = r.float(key, unit="length")
        value_in_file = out / LENGTH_UNITS[r.units["length"]]
    if min is not None and out < min:
        raise r.error(key, f"is {value_in_file:g}, must be at least {min:g} m")
    return out
