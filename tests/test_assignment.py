"""Goal assignment (trajopt.frontends.assignment): optimal against brute force, groups, tours per
leg, the file's [assignment] table and its errors, the summary fields."""

from __future__ import annotations

import itertools
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.frontends.assignment import assign
from trajopt.io.loader import parse_data


def load_text(text: str):
    return parse_data(tomllib.loads(text), "test.toml")


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 6), seed=st.integers(0, 2**31 - 1),
       kind=st.sampled_from(["distance", "squared"]))
def test_assignment_is_optimal_against_every_permutation(n, seed, kind):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    owner, cost = assign(a, b, kind)
    assert sorted(owner) == list(range(n))
    p = 1 if kind == "distance" else 2
    best = min(sum(np.linalg.norm(a[i] - b[j]) ** p for i, j in enumerate(perm))
               for perm in itertools.permutations(range(n)))
    assert cost == pytest.approx(best, rel=1e-12, abs=1e-12)
    assert cost == pytest.approx(sum(np.linalg.norm(a - b[owner], axis=1) ** p))


TEAM = """
family = "positions"
[team]
radius = 0.1
[graph]
topology = "complete"
[[agents]]
name = "a"
start = [0.0, 0.0]
goal = [10.0, 0.0]
{wa}
[[agents]]
name = "b"
start = [10.0, 0.0]
goal = [0.0, 0.0]
{wb}
[[agents]]
name = "keeper"
start = [5.0, 5.0]
goal = [0.0, 3.0]
{wk}
"""


def team(assignment: str = "", wa: str = "", wb: str = "", wk: str = ""):
    return load_text(TEAM.format(wa=wa, wb=wb, wk=wk) + assignment)


def test_groups_swap_only_their_members():
    p = team('[assignment]\ngroups = [["a", "b"]]\n')
    np.testing.assert_allclose(p.goals, [[0, 0], [10, 0], [0, 3]])  # keeper kept his
    a = p.assignment
    assert a.cost == pytest.approx(np.hypot(5, 2))
    assert a.cost_file == pytest.approx(20 + np.hypot(5, 2))
    assert a.describe(["a", "b", "keeper"]) == "a->b, b->a"


def test_all_interchangeable_with_squared_cost():
    p = team('[assignment]\ngroups = "all"\ncost = "squared"\n')
    a = p.assignment
    assert a.cost_kind == "squared" and a.groups == ((0, 1, 2),)
    ref = assign(np.array([[0, 0], [10, 0], [5, 5]]),
                 np.array([[10, 0], [0, 0], [0, 3]]), "squared")[1]
    assert a.cost == pytest.approx(ref)


def test_tours_are_assigned_leg_by_leg():
    p = team('[assignment]\ngroups = [["a", "b"]]\n', wa="waypoints = [[10.0, 1.0]]",
             wb="waypoints = [[0.0, 1.0]]", wk="waypoints = [[5.0, 6.0]]")
    # leg 1 from the starts: a stays left, b right; leg 2 from there
    np.testing.assert_allclose(p.legs[0][:2], [[0, 1], [10, 1]])
    np.testing.assert_allclose(p.legs[1][:2], [[0, 0], [10, 0]])
    assert len(p.assignment.owners) == 2


@pytest.mark.parametrize("table, field", [
    ('groups = [["a", "zed"]]', "assignment.groups[0]"),
    ('groups = [["a", "b"], ["b", "keeper"]]', "assignment.groups[1]"),
    ('groups = "some"', "assignment.groups"),
    ('cost = "manhattan"', "assignment.cost"),
    ('groups = "all"\ncolour = 1', "assignment.colour"),
])
def test_bad_assignment_tables_name_the_field(table, field):
    with pytest.raises(ProblemError) as e:
        team("[assignment]\n" + table + "\n")
    assert field in str(e.value)


def test_soccer_with_assignment_is_shorter_and_reports_it():
    plain = trajopt.solve("soccer_play_off", "relax")
    assigned = trajopt.solve("soccer_play_off_assigned", "relax")
    s, t = plain.summary, assigned.summary
    assert t["status"] == "reached" and t["collisions"] == 0
    assert t["path_length_total"] < s["path_length_total"]
    assert assigned.stats["avoidance_attempts"] < plain.stats["avoidance_attempts"]
    assert "r2->" in t["assignment"]
    assert t["assignment_cost"] < t["assignment_cost_file"]
    assert "assignment" not in s or s["assignment"] is None
