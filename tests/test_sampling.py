"""The sampling front end (trajopt.frontends.sampling, OMPL RRT-Connect): exact-clearance paths,
moving sub-goals, the walls-with-windows problems under the positions methods, a sealed
goal, and the error without OMPL."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.frontends import sampling
from trajopt.io.loader import load
from trajopt.models.geometry import point_obstacle_distance

pytest.importorskip("ompl")  # the 'plan' extra (in 'test': CI has it)

DATA = Path(__file__).parent / "data"


def _dense_clearance(path: np.ndarray, obstacles: tuple) -> float:
    """Independent check: the least obstacle distance at 400 samples per segment."""
    s = np.linspace(0.0, 1.0, 400)[:, None]
    pts = np.vstack([a + s * (b - a) for a, b in zip(path[:-1], path[1:], strict=True)])
    return min(point_obstacle_distance(p, ob) for p in pts[::7] for ob in obstacles)


def test_room_paths_keep_their_clearance_and_join_start_to_goal():
    p = load("room_windows_4")
    g = sampling.guide_paths(p)
    assert g.ok and g.message == ""
    for a, q, rho in zip(p.agents, g.paths, g.rho, strict=True):
        np.testing.assert_allclose(q[0], a.start)
        np.testing.assert_allclose(q[-1], a.goal)
        chk = sampling.Clearance(p.obstacles, rho)
        assert chk.segments_ok(q[:-1], q[1:]).all()
        assert _dense_clearance(q, p.obstacles) >= rho - 1e-9
        # the walls force a detour: longer than the straight line, not absurdly so
        length = np.linalg.norm(np.diff(q, axis=0), axis=1).sum()
        assert np.linalg.norm(a.goal - a.start) < length < 1.3 * 14.8
    assert sampling.guide_paths(p) is g  # computed once per problem
    # the four start and end side by side: later ones reuse an earlier path (checked
    # above like the others)
    assert g.reused >= 1


def test_scalar_and_vector_clearance_agree():
    p = load("warehouse_aisles_8")  # boxes and oriented boxes
    chk = sampling.Clearance(p.obstacles, 0.45)
    fast = sampling.ScalarClearance(chk)
    rng = np.random.default_rng(0)
    a = rng.uniform([0, 0], [24, 10], size=(300, 2))
    b = a + rng.normal(size=(300, 2)) * 2
    vec = chk.segments_ok(a, b)
    assert vec.any() and not vec.all()
    assert [fast.segment_ok(tuple(x), tuple(y)) for x, y in zip(a, b, strict=True)] == \
        list(vec)
    assert [fast.point_ok(tuple(x)) for x in a] == [chk.point_ok(x) for x in a]


def test_subgoals_advance_only_along_clear_lines():
    p = load("room_windows_1")
    g = sampling.guide_paths(p)
    sub = sampling.SubGoals(g.paths, p.safety_radii, p.obstacles)
    goals, changed = sub.update(p.starts)
    chk = sampling.Clearance(p.obstacles, p.safety_radii[0])
    assert chk.segments_ok(p.starts, goals).all()
    assert not np.allclose(goals, p.goals)  # the goal is behind the walls
    # a vehicle moved along its path sees its sub-goal move on, to the goal at the end
    seen = []
    for q in g.paths[0]:
        goals, _ = sub.update(q[None])
        seen.append(int(sub.idx[0]))
        assert chk.segments_ok(q[None], goals).all()
    assert seen == sorted(seen)
    np.testing.assert_allclose(goals, p.goals)


@pytest.mark.parametrize("method", ["relax", "crowd", "scp"])
def test_walls_with_windows_reached_without_collision(method):
    r = trajopt.solve("room_windows_4", method)
    s = r.summary
    assert s["status"] == "reached", s["message"]
    assert s["collisions"] == 0 and s["min_clearance"] >= 0


def test_sealed_goal_ends_infeasible_with_a_message_in_bounded_time():
    p = load(DATA / "sealed_room.toml")
    t0 = time.perf_counter()
    for method in ("relax", "crowd"):
        r = trajopt.solve(p, method)
        assert r.summary["status"] == "infeasible"
        assert "no path" in r.message and "uav" in r.message
    assert time.perf_counter() - t0 < 30.0  # time_s = 0.3 s each, plus the setup


def test_missing_ompl_is_a_clear_error(monkeypatch):
    p = load("room_windows_1")
    from dataclasses import replace

    q = replace(p)  # a fresh problem object: no cached paths
    monkeypatch.setitem(sys.modules, "ompl", None)
    with pytest.raises(ProblemError) as e:
        trajopt.solve(q, "relax")
    assert "pip install" in str(e.value) and "sampling" in str(e.value)


def test_sampling_table_is_validated(write_problem):
    text = (DATA / "sealed_room.toml").read_text()
    bad = text.replace('planner = "rrt_connect"', 'planner = "prm"')
    with pytest.raises(ProblemError) as e:
        load(write_problem(bad))
    assert "sampling.planner" in str(e.value)
    bad = text.replace("time_s = 0.3", "time_s = -1")
    with pytest.raises(ProblemError) as e:
        load(write_problem(bad))
    assert "sampling.time_s" in str(e.value)


def _dense_trajectory_clearance(x: np.ndarray, obstacles: tuple) -> float:
    """Independent check of a trajectory (K, n, d): the least obstacle distance at 20
    samples per step segment of every vehicle."""
    s = np.linspace(0.0, 1.0, 20)[:, None, None, None]
    pts = (x[:-1][None] + s * (x[1:] - x[:-1])[None]).reshape(-1, x.shape[-1])
    return min(float(np.min([point_obstacle_distance(p, ob) for p in pts[::3]]))
               for ob in obstacles)


def test_nlp_guards_only_the_knots_near_the_walls_and_keeps_clear():
    r = trajopt.solve("room_windows_1", "nlp")
    s, st = r.summary, r.stats
    assert s["status"] == "reached", s["message"]
    assert s["collisions"] == 0
    # about 60 knot segments, guards on a fraction of the (piece, knot) pairs
    assert st["stride"] > 1 and st["knots"] <= 70
    assert 0 < st["guards"] < st["guards_all"] / 2
    assert _dense_trajectory_clearance(np.asarray(r.x), r.problem.obstacles) >= \
        r.problem.radii[0] - 1e-6


def test_nlp_adds_the_guards_a_solution_needs(monkeypatch):
    # no guard at first (as if the guess passed near nothing): the first solution cuts
    # through the walls, and the rounds must add guards until it does not
    from trajopt.planners import positions_nlp

    real, calls = positions_nlp.near_guards, []

    def none_at_first(*args, **kw):
        calls.append(1)
        return {} if len(calls) == 1 else real(*args, **kw)

    monkeypatch.setattr(positions_nlp, "near_guards", none_at_first)
    r = trajopt.solve(load("room_windows_1"), "nlp")
    s, st = r.summary, r.stats
    assert s["status"] == "reached", s["message"]
    assert s["collisions"] == 0 and not st["repaired"]
    assert st["guard_rounds"] >= 1 and st["guards"] > 0
    assert _dense_trajectory_clearance(np.asarray(r.x), r.problem.obstacles) >= \
        r.problem.radii[0] - 1e-6


def test_subgoal_out_of_sight_for_long_goes_back_along_the_path():
    p = load("room_windows_1")
    g = sampling.guide_paths(p)
    q = g.paths[0]
    sub = sampling.SubGoals(g.paths, p.safety_radii, p.obstacles)
    chk = sampling.Clearance(p.obstacles, p.safety_radii[0])
    between = int(np.flatnonzero((q[:, 0] > 3.5) & (q[:, 0] < 6.5))[0])  # between walls
    sub.idx[0] = between
    x = np.array([[1.0, 2.0, 2.0]])  # in the first room, far below the first window
    assert not chk.segments_ok(x, q[between][None])[0]
    for _ in range(sampling.BACKTRACK_STEPS - 1):
        goals, _ = sub.update(x)
        assert sub.idx[0] == between and not sub.clear[0]  # a short block: it waits
    goals, changed = sub.update(x)
    assert changed[0] and sub.clear[0] and sub.idx[0] < between and sub.backtracked == 1
    assert chk.segments_ok(x, goals)[0]


def test_relax_queue_slows_only_the_follower_of_a_moving_leader():
    from trajopt.planners.positions_relax import DEFAULTS, QUEUE_STEPS, _Planner

    p = load("room_windows_4")
    pl = _Planner(p, {**DEFAULTS, "fitted_radii": None})
    s, r = p.step_limits, pl.r
    gap = r[0] + r[1] + 0.5 * QUEUE_STEPS * (s[0] + s[1])  # inside the queue distance
    x = p.starts.copy()
    x[1] = x[0] + np.array([gap, 0.0, 0.0])  # vehicle 1 ahead of 0 along +x
    x[2:] = x[0] + np.array([[0.0, 3.0, 0.0], [0.0, -3.0, 0.0]])  # far away
    steps = np.zeros_like(x)
    steps[:, 0] = s  # everyone at full speed along +x
    pl.last = steps.copy()  # the leader moved last step
    out = pl.queue(x, steps)
    np.testing.assert_allclose(out[1:], steps[1:])  # the leader and the far ones: as before
    np.testing.assert_allclose(out[0], 0.5 * steps[0])  # half the queue gap left: half step
    # a leader that is held itself: nobody queues behind it
    pl.last[1] = 0.0
    np.testing.assert_allclose(pl.queue(x, steps), steps)
    # headings 90 degrees apart: no queue either
    turned = steps.copy()
    turned[1] = [0.0, s[1], 0.0]
    pl.last = turned.copy()
    np.testing.assert_allclose(pl.queue(x, turned), turned)


def test_relax_queue_shortens_the_room_paths():
    p = load("room_windows_4")
    on = trajopt.solve(p, "relax")
    off = trajopt.solve(p, "relax", queue=False)
    for r in (on, off):
        assert r.summary["status"] == "reached" and r.summary["collisions"] == 0
    assert on.summary["path_length_total"] < 0.97 * off.summary["path_length_total"]
