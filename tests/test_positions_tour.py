"""Tours of the positions family: per-agent ``waypoints`` read as a sequence of team goals
(legs), validated like goals, and followed by the consensus and relax methods."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.families.positions import require_no_legs
from trajopt.io.loader import parse_data
from trajopt.metrics.positions import leg_visits

# Two vehicles on a square tour: A -> B -> C -> D(goal); they swap sides on the second leg
# (a head-on encounter), so avoidance is needed mid-tour.
TOUR = """
family = "positions"
[team]
radius = 0.1
safety = 0.1
[graph]
topology = "complete"
[consensus]
protocol = "leaderless"
dt = 0.1
max_steps = 3000
[[agents]]
name = "a"
start = [0.0, 0.0]
waypoints = [[0.0, 2.0], [3.0, 2.0]]
goal = [3.0, 0.0]
[[agents]]
name = "b"
start = [1.0, 0.0]
waypoints = [[3.0, 2.05], [0.0, 2.05]]
goal = [1.0, 0.0]
"""


def parse(text: str):
    return parse_data(tomllib.loads(text), Path("tour.toml"), default_name="tour")


def visits(r) -> list[int]:
    """Leg visits judged by the metrics' own rule."""
    return leg_visits(r.x, r.problem.legs, r.problem.goal_tolerance)


def test_waypoints_become_legs_with_the_goal_last():
    p = parse(TOUR)
    assert p.n_legs == 3 and all(leg.shape == (2, 2) for leg in p.legs)
    np.testing.assert_array_equal(p.legs[0], [[0.0, 2.0], [3.0, 2.05]])
    np.testing.assert_array_equal(p.legs[1], [[3.0, 2.0], [0.0, 2.05]])
    np.testing.assert_array_equal(p.legs[2], p.goals)
    for m in range(3):
        leg = p.leg(m)
        np.testing.assert_array_equal(leg.goals, p.legs[m])
        np.testing.assert_array_equal(leg.offsets, p.legs[m])  # x_off follows the leg
        np.testing.assert_array_equal(leg.starts, p.starts)
        assert leg.n_legs == 1 and leg.legs == ()
    with pytest.raises(IndexError):
        p.leg(3)


def test_a_plain_problem_is_its_own_single_leg():
    p = trajopt.load("head_on_2")
    assert p.legs == () and p.n_legs == 1 and p.leg(0) is p
    require_no_legs(p, "nlp")  # no error


def test_methods_without_tours_get_a_clear_error():
    with pytest.raises(ProblemError, match="tour of 3 legs") as e:
        require_no_legs(parse(TOUR), "nlp")
    assert e.value.field == "agents[0].waypoints"


@pytest.mark.parametrize("method", ["consensus", "relax"])
def test_methods_visit_the_legs_in_order(method):
    r = trajopt.solve(parse(TOUR), method)
    v = visits(r)
    assert min(v) > 0 and v == sorted(v) and v[-1] == len(r.t) - 1, v
    assert list(r.arrays["leg_done"]) == v
    assert r.stats["legs"] == 3 and r.stats["legs_done"] == 3
    assert r.summary["status"] in ("reached", "collided")
    assert r.summary["goal_error_max"] <= r.problem.goal_tolerance
    np.testing.assert_allclose(r.targets, r.problem.legs[-1], atol=1e-12)
    if method == "relax":
        assert r.summary["status"] == "reached" and r.summary["collisions"] == 0
        assert r.stats["head_on"] > 0  # the second leg's swap


def test_the_leg_swap_needs_avoidance():
    """Without avoidance the second leg (b and a swap ends of a line 5 cm apart) collides."""
    r = trajopt.solve(parse(TOUR), "consensus")
    assert r.summary["collisions"] > 0


def test_consensus_budget_is_for_the_whole_tour():
    r = trajopt.solve(parse(TOUR.replace("max_steps = 3000", "max_steps = 120")), "consensus")
    assert r.summary["status"] != "reached" and len(r.t) - 1 == 120
    assert r.stats["legs_done"] < 3 and "leg" in r.message


def test_relax_stalls_honestly_mid_tour():
    r = trajopt.solve(parse(TOUR.replace("max_steps = 3000", "max_steps = 60")), "relax")
    assert r.summary["status"] == "stalled" and r.stats["legs_done"] == 0
    assert "leg 1 of 3" in r.message and r.arrays["leg_done"].tolist() == [-1, -1, -1]


@pytest.mark.parametrize("edit,field,match", [
    (("waypoints = [[0.0, 2.0], [3.0, 2.0]]", "waypoints = [[0.0, 2.0]]"),
     "agents[1].waypoints", "same number"),
    (("goal = [3.0, 0.0]", ""), "agents[0]", "no 'goal'"),
    (('name = "a"', 'name = "a"\noffset = [0.0, 0.0]'), "agents[0].offset", "offset"),
    (('protocol = "leaderless"', 'protocol = "rendezvous"'), "consensus.protocol", "goals"),
    (("[3.0, 2.05], [0.0, 2.05]", "[0.05, 2.0], [0.0, 2.05]"), "agents[1].waypoints[0]",
     "overlaps"),
    (("max_steps = 3000", "max_steps = 3000\n[[obstacles]]\ntype = \"sphere\"\n"
      "center = [3.0, 2.6]\nradius = 0.5"), "agents[1].waypoints[0]", "inside obstacle"),
    (("waypoints = [[0.0, 2.0], [3.0, 2.0]]", "waypoints = [[0.0, 2.0], [3.0, 2.0, 1.0]]"),
     "agents[0].waypoints[1]", "must have 2"),
])
def test_bad_waypoints_are_problem_errors(edit, field, match):
    with pytest.raises(ProblemError, match=match) as e:
        parse(TOUR.replace(*edit))
    assert e.value.field == field


def test_waypoints_within_the_avoidance_distance_are_rejected_by_relax():
    # inside the safety radii (a kept margin): rejected at load, as Q-CAC alone would
    with pytest.raises(ProblemError, match="safety radii sum|avoidance distance") as e:
        trajopt.solve(parse(TOUR.replace("[3.0, 2.05], [0.0, 2.05]",
                                         "[0.3, 2.0], [0.0, 2.05]")), "relax",
                      safety_layer=False)
    assert e.value.field == "agents[1].waypoints[0]"


def test_tracking_waypoint_files_still_reject_agent_waypoints():
    text = """
family = "tracking"
[[agents]]
name = "d"
start = [0.0, 0.0]
radius = 0.1
waypoints = [[1.0, 0.0]]
[plan]
source = "waypoints"
waypoints = { d = [[1.0, 1.0]] }
"""
    with pytest.raises(ProblemError, match="not a known key"):
        parse(text)


def test_a_run_that_skips_a_leg_is_not_reached():
    """The metrics judge the tour itself: arriving at the final goals without visiting the
    waypoints in order is 'stalled', whatever the planner says."""
    from trajopt.metrics import evaluate
    from trajopt.models.result import Outcome, Result

    p = parse(TOUR.split('[[agents]]\nname = "b"')[0])  # vehicle "a" alone
    s = np.linspace(0.0, 1.0, 200)[:, None, None]
    goal = p.legs[-1]
    x = (1 - s) * p.starts[None] + s * goal[None]  # straight to the goal, no waypoints
    r = Result(problem=p, method="handmade", outcome=Outcome.CONVERGED, t=s[:, 0, 0] * 20,
               x=x, targets=goal, radii=p.radii, safety_radii=p.safety_radii,
               stats={"step_bounded": False})
    summary = evaluate(r)
    assert summary["goal_error_max"] < 1e-12
    assert summary["status"] == "stalled"
    assert summary["legs_visited"] == 0 and "tour legs" in summary["message"]
    assert leg_visits(x, p.legs, p.goal_tolerance) == [-1, -1, -1]
