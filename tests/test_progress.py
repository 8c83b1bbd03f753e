"""Progress that means something: the distance covered, solver iterations, a final line."""

from __future__ import annotations

import casadi as ca
import numpy as np

import trajopt
from trajopt.backends import get_backend
from trajopt.core.progress import DISTANCE_TICKS, Progress, active, distance_to_go


def test_distance_to_go_in_metres_and_radians():
    x = np.array([[0.0, 0.0], [3.0, 4.0]])
    assert distance_to_go({"x": x}, np.zeros((2, 2))) == 5.0
    q = np.array([[0.0, 0.0, 0.0, 1.0]])
    half = np.array([[0.0, 0.0, np.sin(0.25), np.cos(0.25)]])  # 0.5 rad about z
    assert np.isclose(distance_to_go({"q": q}, half), 0.5)
    assert np.isclose(distance_to_go({"q": -q}, half), 0.5)  # q and -q: one attitude
    assert distance_to_go({"x": x}, np.zeros((3, 2))) is None


def test_the_relax_bar_follows_the_distance_covered_not_the_step_budget():
    pr = Progress(enabled=False)
    r = trajopt.solve("soccer_play_off", "relax", progress=pr)
    assert r.summary["status"] == "reached"
    # the step budget is thousands of steps; a run that arrives fills the bar
    assert pr._steps == r.stats["steps"] < r.problem.max_steps / 5
    assert pr._covered >= 0.99 * DISTANCE_TICKS
    assert pr._last_to_go <= r.problem.goal_tolerance


def test_a_target_of_another_shape_falls_back_to_counting_steps():
    pr = Progress(enabled=False)
    pr.start(100, "x", target=np.zeros((3, 2)))
    pr.report(0, 0.0, x=np.zeros((2, 2)))
    pr.update()
    pr.update()
    assert pr._target is None and pr._n == 2 and pr._total == 100


def test_ipopt_reports_every_iteration_to_the_running_solve():
    x = ca.SX.sym("x", 2)
    solver = get_backend("ipopt", kind="nlp").build(
        {"x": x, "f": (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2, "g": x[0] + x[1]})
    seen = []

    class Recorder(Progress):
        def iteration(self, k, objective, infeasibility):
            seen.append((k, objective, infeasibility))
            super().iteration(k, objective, infeasibility)

    pr = Recorder()
    assert active() is None
    with pr.activate():
        assert active() is pr
        sol = solver.solve(x0=np.zeros(2), lbg=-10.0, ubg=1.5)
    assert active() is None
    assert sol.status.name == "OPTIMAL"
    # one report per iteration (Ipopt also calls back at iteration 0), numbered in order
    assert len(seen) == sol.iterations + 1 and [k for k, _, _ in seen] == list(
        range(1, len(seen) + 1))
    assert seen[-1][1] == sol.objective and seen[-1][2] <= 1e-8
    # a second solve counts from 1 again; without an active progress nothing is reported
    seen.clear()
    solver.solve(x0=np.zeros(2), lbg=-10.0, ubg=1.5)
    assert seen == []


def test_a_shown_bar_ends_with_one_plain_line(capsys, monkeypatch):
    monkeypatch.setattr("trajopt.core.progress.SHOW_AFTER_S", 0.0)
    pr = Progress(enabled=True, desc="demo")
    pr.start(10, target=np.ones((1, 2)))
    for k in range(3):
        pr.report(k, 0.1 * k, x=np.full((1, 2), 0.5 * k))
        pr.update()
    pr.close()
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("demo: finished in ") and "3 steps" in err
    assert "largest distance to go 0" in err
