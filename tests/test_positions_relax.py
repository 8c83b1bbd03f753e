"""The ``relax`` method of the positions family (thesis Algorithm 1) on the bundled
problems and on constructed cases."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.io.bundled import bundled_problems
from trajopt.io.loader import load, parse_data
from trajopt.metrics.positions import clearance_fields

POSITIONS = [name for name, path in bundled_problems().items()
             if load(path).family == "positions"]


def legs_visited(r):
    """Sample indices at which every vehicle is first within goal_tolerance of each leg's
    goals, each after the previous one (-1 from the first leg never visited)."""
    p = r.problem
    out, k = [], 0
    for m in range(p.n_legs):
        goal = p.legs[m] if p.legs else r.targets
        err = np.linalg.norm(r.x[k + 1:] - goal, axis=-1).max(axis=1)
        hit = np.flatnonzero(err <= p.goal_tolerance)
        if not hit.size:
            return out + [-1] * (p.n_legs - m)
        k = k + 1 + int(hit[0])
        out.append(k)
    return out


def check_safe_and_reached(r):
    s = r.summary
    assert s["status"] == "reached", s["message"]
    assert s["collisions"] == 0 and s["min_clearance"] >= 0
    # independent re-check on the continuous segments
    f = clearance_fields(r.x, r.radii, r.safety_radii, r.problem.obstacles)
    assert f["collisions"] == 0 and f["min_clearance"] >= 0
    # bounded control 0 <= |u| <= r*/2 every step
    steps = np.linalg.norm(np.diff(r.x, axis=0), axis=-1)
    assert (steps <= r.problem.step_limits * (1 + 1e-9)).all()
    # a tour visits every leg, in order, and ends at the last one (the final goals)
    visited = legs_visited(r)
    assert min(visited) > 0 and visited[-1] == len(r.t) - 1
    assert list(r.arrays["leg_done"]) == visited
    if r.problem.n_legs > 1:
        np.testing.assert_allclose(r.targets, r.problem.legs[-1], atol=1e-12)


#: teams larger than this are the bundled 100-vehicle crowds: relax plans them too (and
#: benchmarks/crowds.py measures it, ~30 s each), but the suite flies them with their file's
#: default method, ``crowd``; tests/test_crowd_relax.py covers relax in crowds
CROWD = 40


@pytest.mark.parametrize("name", POSITIONS)
def test_every_bundled_positions_problem_is_reached_without_collision(name):
    p = load(bundled_problems()[name])
    r = trajopt.solve(p, "relax" if p.n <= CROWD else None)
    check_safe_and_reached(r)
    assert r.stats["steps"] == len(r.t) - 1


def test_uav_tour_is_the_thesis_experiment():
    """3.5.4: twelve UAVs, r* = 0.045, E = 0.09, Topology 1, (3.4.12); three legs about
    the three regions, the last back home (the metrics judge the final leg)."""
    p = load(bundled_problems()["uav_three_region_tour"])
    assert p.n == 12 and p.n_legs == 3 and p.protocol == "leader_follower" and p.log_scaled
    assert np.allclose(p.radii, 0.045) and np.allclose(p.safety_radii, 0.135)
    assert p.graph.topology == "leader_follower"
    np.testing.assert_array_equal(p.legs[-1], p.starts)
    regions = ([-4, -4, -4], [3.5, 3.5, 4], [-4.1, -3.26, 3.2])
    for pts, centre, radius in zip((p.starts, *p.legs[:2]), regions, (1.2, 1.5, 1.2),
                                   strict=True):
        assert np.linalg.norm(pts - centre, axis=1).max() <= radius + 1e-2


def test_relax_is_the_family_default():
    assert trajopt.methods("positions")[0] == "relax"


@pytest.mark.parametrize("name,kind", [("head_on_2", "head_on"),
                                       ("cross_path_2d_2", "cross_path"),
                                       ("cross_path_2d_3", "cross_path"),
                                       ("cross_path_3d_3", "cross_path")])
def test_each_conflict_type_occurs_and_is_resolved(name, kind):
    r = trajopt.solve(name, "relax")
    assert r.stats[kind] > 0 and r.stats["avoidance_attempts"] > 0
    check_safe_and_reached(r)


def test_without_avoidance_the_same_problems_collide():
    """The conflicts are real: the consensus protocol alone collides."""
    for name in ("head_on_2", "cross_path_2d_3", "cross_path_3d_4", "soccer_play_off",
                 "uav_three_region_tour"):
        r = trajopt.solve(name, "consensus")
        assert r.summary["collisions"] > 0, name


@pytest.mark.parametrize("name", ["soccer_play_off", "soccer_free_kick_defence",
                                  "soccer_corner_kick_defence", "cross_path_3d_4",
                                  "polygons_2d"])
def test_decentralized_mode(name):
    r = trajopt.solve(name, "relax", mode="decentralized")
    check_safe_and_reached(r)
    assert r.stats["mode"] == "decentralized"


@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_a_swap_alone_does_not_start_boundary_following(mode):
    """Two vehicles crossing: the swap half-space says which side to pass on, it does not
    hold the vehicle in a pocket (it used to start boundary following, which could then
    circle a parked robot forever: soccer_corner_kick_defence, decentralized)."""
    r = trajopt.solve("cross_path_2d_2", "relax", mode=mode)
    check_safe_and_reached(r)
    assert r.stats["cross_path"] > 0 and r.stats["boundary_following"] == 0


CIRCUIT = """
family = "positions"
[team]
radius = 0.1
safety = 0.075
[graph]
topology = "leader_follower"
[consensus]
protocol = "leader_follower"
max_steps = 400
[[agents]]
name = "post"
start = [0.0, 0.0]
goal = [0.0, 0.0]
[[agents]]
name = "runner"
start = [0.4, 0.0]
goal = [3.0, 0.0]
"""


@pytest.mark.parametrize("fallback", [True, False])
def test_boundary_following_leaves_after_one_circuit(fallback):
    """A vehicle following the boundary of a parked robot whose Bug2 leave threshold can
    never be met (the pocket that began it has gone) leaves after one circuit, near the
    closest point of it (Bug1); without that rule it circles forever."""
    import tomllib

    from trajopt.planners import positions_relax as pr

    p = parse_data(tomllib.loads(CIRCUIT), Path("circuit.toml"), default_name="circuit")
    pl = pr._Planner(p, dict(pr.DEFAULTS))
    pl._start_following(1, 0.0)  # leave threshold 0: unreachable
    if not fallback:
        pl._circuit = lambda i, out: None
    xs = [p.starts]
    for k in range(p.max_steps):
        xs.append(pl.centralized(xs[-1], k))
    X = np.array(xs)
    angle = np.unwrap(np.arctan2(X[:, 1, 1], X[:, 1, 0]))
    err = np.linalg.norm(X[-1, 1] - p.goals[1])
    assert np.linalg.norm(X[:, 1] - X[:, 0], axis=1).min() > p.radii.sum()
    if fallback:
        assert err <= p.goal_tolerance and pl.sense[1] == 0
        assert abs(angle[-1] - angle[0]) >= 2 * np.pi  # it did go round once
    else:
        assert err > 2.5 and pl.sense[1] == 1 and abs(angle[-1] - angle[0]) > 6 * np.pi


@pytest.mark.parametrize("opts", [dict(solver="clarabel"), dict(solver="clarabel", form="lmi"),
                                  dict()])
def test_conic_routes_in_3d(opts):
    """Without the closed forms every multi-cone step is the thesis's program (3.4.9)."""
    r = trajopt.solve("cross_path_3d_4", "relax", fast_path=False, **opts)
    check_safe_and_reached(r)
    assert r.stats["conic_solves"] > 0


BOXED = """
family = "positions"
[team]
radius = 0.1
safety = 0.1
[graph]
topology = "complete"
[consensus]
protocol = "leaderless"
max_steps = 300
[[agents]]
start = [0.0, 0.0]
goal = [3.0, 0.0]
[[obstacles]]
type = "polygon"
vertices = [[0.5, -1.0], [0.7, -1.0], [0.7, 1.0], [0.5, 1.0]]
[[obstacles]]
type = "polygon"
vertices = [[-0.7, -1.0], [-0.5, -1.0], [-0.5, 1.0], [-0.7, 1.0]]
[[obstacles]]
type = "polygon"
vertices = [[-0.7, 0.5], [0.7, 0.5], [0.7, 0.7], [-0.7, 0.7]]
[[obstacles]]
type = "polygon"
vertices = [[-0.7, -0.7], [0.7, -0.7], [0.7, -0.5], [-0.7, -0.5]]
"""


def test_enclosed_vehicle_is_reported_stalled_not_reached():
    import tomllib

    p = parse_data(tomllib.loads(BOXED), Path("boxed.toml"), default_name="boxed")
    r = trajopt.solve(p, "relax")
    assert r.summary["status"] == "stalled" and r.summary["collisions"] == 0
    assert r.summary["goal_error_max"] > 2.0 and r.summary["message"]


def test_goals_inside_the_avoidance_distance_are_a_problem_error():
    import tomllib

    data = tomllib.loads(BOXED.split("[[obstacles]]")[0] + """
[[agents]]
start = [0.0, 2.0]
goal = [3.0, 0.3]
""")
    # goals closer than their safety radii (E a kept margin): the loader rejects them (no
    # method could keep r* + E there), as Q-CAC alone would (it could not reach both)
    with pytest.raises(ProblemError, match="safety radii sum|avoidance distance"):
        trajopt.solve(parse_data(data, Path("close.toml"), default_name="close"), "relax",
                      safety_layer=False)


@pytest.mark.parametrize("bad", [dict(mode="swarm"), dict(phi_deg=60.0), dict(mu=1.0),
                                 dict(form="sdp")])
def test_bad_options_are_problem_errors(bad):
    with pytest.raises(ProblemError):
        trajopt.solve("head_on_2", "relax", **bad)
