"""Problem files: good ones load into SI units; bad ones fail with ProblemError naming the
file, the field and the fix (and `trajopt check` exits with code 2)."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.cli import main
from trajopt.core.errors import ProblemError

GOOD = """
family = "positions"
title = "two robots"
units = { length = "mm" }

[team]
radius = 85
safety = 90

[[agents]]
name = "a"
start = [0, 0]
goal = [1000, 0]

[[agents]]
name = "b"
start = [0, 500]
goal = [1000, 500]

[graph]
topology = "complete"

[consensus]
protocol = "leaderless"
"""


def test_good_file_loads_in_si_units(write_problem):
    p = trajopt.load(write_problem(GOOD))
    assert p.family == "positions" and p.n == 2 and p.dim == 2
    assert p.agents[0].radius == pytest.approx(0.085)
    assert p.agents[0].safety_radius == pytest.approx(0.175)
    assert p.agents[1].goal.tolist() == pytest.approx([1.0, 0.5])
    assert p.agents[0].step_limit == pytest.approx(0.0425)  # r*/2
    assert p.name == "p" and p.title == "two robots"
    with pytest.raises(ValueError):  # problems are immutable data
        p.agents[0].start[0] = 1.0


# (what to change, field named in the message, words in the message)
BAD = [
    ("unknown key", ("[graph]", "[graph]\ncolour = 'red'"), "graph.colour", "not a known key"),
    ("misspelt key", ("protocol =", "protocl ="), "consensus.protocl", "did you mean"),
    ("wrong length", ("start = [0, 500]", "start = [0, 500, 1]"), "agents[1].start",
     "must have 2"),
    ("not a number", ('start = [0, 0]', 'start = [0, "zero"]'), "agents[0].start",
     "only numbers"),
    ("nan", ("goal = [1000, 0]", "goal = [nan, 0]"), "agents[0].goal", "not a finite"),
    ("negative radius", ("radius = 85", "radius = -85"), "team.radius", "at least 0"),
    ("unknown family", ('family = "positions"', 'family = "boats"'), "family",
     "not a known family"),
    ("unknown topology", ('topology = "complete"', 'topology = "star"'), "graph.topology",
     "not a known value"),
    ("disconnected graph", ('topology = "complete"', "edges = []"), "graph",
     "spanning tree"),
    ("edge to nobody", ('topology = "complete"', "edges = [[0, 5]]"), "graph.edges[0]",
     "does not exist"),
    ("goal inside obstacle", ("[graph]", "[[obstacles]]\ntype = 'sphere'\ncenter = [1000, 0]\n"
                              "radius = 100\n\n[graph]"), "agents[0].goal", "inside obstacle"),
    ("overlapping starts", ("start = [0, 500]", "start = [0, 100]"), "agents[1].start",
     "overlaps"),
    ("unknown unit", ('units = { length = "mm" }', 'units = { length = "furlong" }'),
     "units.length", "not a known value"),
    ("duplicate names", ('name = "b"', 'name = "a"'), "agents[1].name", "used by two"),
    ("unknown protocol", ('protocol = "leaderless"', 'protocol = "flocking"'),
     "consensus.protocol", "not a known value"),
    ("dt too large", ('protocol = "leaderless"', 'protocol = "leaderless"\ndt = 5.0'),
     "consensus.dt", "too large"),
    ("inconsistent offsets", ('goal = [1000, 0]', 'goal = [1000, 0]\noffset = [5, 5]'),
     "agents", "inconsistent"),
    ("missing start", ("start = [0, 0]\n", ""), "agents[0].start", "required"),
    ("bad method option", ("[consensus]", "[method.consensus]\nfoo = 1\n\n[consensus]"),
     "method.consensus.foo", "not an option"),
    ("unknown method table", ("[consensus]", "[method.warp]\nfoo = 1\n\n[consensus]"),
     "method.warp", "not a method"),
    ("polygon self-crossing", ("[graph]", "[[obstacles]]\ntype = 'polygon'\nvertices = "
                               "[[3000, 0], [4000, 1000], [4000, 0], [3000, 1000]]\n\n[graph]"),
     "obstacles[0].vertices", "simple polygon"),
]


@pytest.mark.parametrize("what,change,field,words", BAD, ids=[b[0] for b in BAD])
def test_bad_file_names_file_field_and_fix(write_problem, what, change, field, words, capsys):
    old, new = change
    text = textwrap.dedent(GOOD)
    assert old in text, what
    path = write_problem(text.replace(old, new, 1))
    with pytest.raises(ProblemError) as info:
        _check_options(trajopt.load(path))
    e = info.value
    assert e.file == str(path)
    assert e.field == field, str(e)
    assert words in str(e), str(e)
    # the command says the same and exits with code 2, without a traceback
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "Traceback" not in err


def _check_options(p):
    from trajopt.planners import methods, resolve_options

    for m in methods(p.family):
        resolve_options(p, m, None)


def test_missing_file_and_bad_toml(tmp_path, capsys):
    with pytest.raises(ProblemError, match="no such file or bundled problem"):
        trajopt.load(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("family = positions\n")
    with pytest.raises(ProblemError, match="not valid TOML"):
        trajopt.load(bad)
    assert main(["solve", str(bad)]) == 2


def test_bundled_name_resolves():
    p = trajopt.load("rendezvous_10")
    assert p.source.name == "rendezvous_10.toml"


# --- fuzz: random mutations of a good file never raise anything but ProblemError --------
VALUES = st.one_of(
    st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5), st.booleans(), st.lists(st.floats(-1e4, 1e4), max_size=4),
    st.lists(st.lists(st.integers(-3, 12), max_size=3), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _paths(d, prefix=()):
    for k, v in d.items():
        yield (*prefix, k)
        if isinstance(v, dict):
            yield from _paths(v, (*prefix, k))
        elif isinstance(v, list):
            for i, e in enumerate(v):
                if isinstance(e, dict):
                    yield from _paths(e, (*prefix, k, i))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_random_bad_files_give_problem_error(data):
    import tomllib

    from trajopt.io.loader import parse_data

    doc = tomllib.loads(textwrap.dedent(GOOD))
    doc["obstacles"] = [{"type": "sphere", "center": [5000, 5000], "radius": 10}]
    paths = list(_paths(doc))
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        node = doc
        try:  # an earlier mutation may have replaced part of the path
            for k in path[:-1]:
                node = node[k]
        except (KeyError, IndexError, TypeError):
            continue
        if not isinstance(node, dict | list):
            continue
        action = data.draw(st.sampled_from(["set", "delete", "add"]))
        if action == "delete":
            node.pop(path[-1], None) if isinstance(node, dict) else None
        elif action == "add" and isinstance(node, dict):
            node[data.draw(st.text(min_size=1, max_size=6))] = data.draw(VALUES)
        else:
            try:
                node[path[-1]] = data.draw(VALUES)
            except (IndexError, TypeError):
                pass
    try:
        p = parse_data(doc, "fuzz.toml")
    except ProblemError as e:
        assert e.file == "fuzz.toml"
        return
    # whatever loads must be valid: finite numbers, consistent shapes
    assert all(np.isfinite(a.start).all() for a in p.agents)
    assert len({a.start.size for a in p.agents}) == 1
    assert all(math.isfinite(a.radius) and a.radius >= 0 for a in p.agents)
