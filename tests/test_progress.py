"""Progress that means something: the distance covered, solver iterations, a final line."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import trajopt
from trajopt.backends import get_backend
from trajopt.core.progress import (
    DISTANCE_TICKS,
    INTERVAL_ENV,
    LINE_INTERVAL_S,
    Progress,
    active,
    distance_to_go,
    line_interval,
)

ROOT = Path(__file__).resolve().parent.parent
#: Interval between progress lines in the piped runs below, seconds: far below the runs'
#: length (each solves a problem that takes about a second or more), so lines must come.
FAST_INTERVAL_S = 0.05
#: Longest wait for a heartbeat line in the in-process tests, seconds (a line comes after
#: one interval unless the machine is starved; the wait ends as soon as it comes).
WAIT_S = 60.0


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
    pr = Progress(enabled=True, desc="demo", lines=False)  # the terminal's bar
    pr.start(10, target=np.ones((1, 2)))
    for k in range(3):
        pr.report(k, 0.1 * k, x=np.full((1, 2), 0.5 * k))
        pr.update()
    pr.close()
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("demo: finished in ") and "3 steps" in err
    assert "largest distance to go 0" in err


def test_the_line_interval_comes_from_the_environment(monkeypatch):
    monkeypatch.delenv(INTERVAL_ENV, raising=False)
    assert line_interval() == LINE_INTERVAL_S
    for bad in ("0", "-1", "soon", "inf", "nan"):
        monkeypatch.setenv(INTERVAL_ENV, bad)
        assert line_interval() == LINE_INTERVAL_S
    monkeypatch.setenv(INTERVAL_ENV, "0.5")
    assert line_interval() == 0.5


def _wait_for_lines(stream: io.StringIO, count: int) -> list[str]:
    end = time.monotonic() + WAIT_S
    while time.monotonic() < end:
        lines = stream.getvalue().splitlines()
        if len(lines) >= count:
            return lines
        time.sleep(FAST_INTERVAL_S)
    return stream.getvalue().splitlines()


def test_off_a_terminal_a_line_comes_every_interval_and_one_ends_the_run(monkeypatch):
    monkeypatch.setenv(INTERVAL_ENV, str(FAST_INTERVAL_S))
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    pr = Progress(enabled=True, desc="demo")  # stderr is no terminal: lines
    pr.start(10, target=np.ones((1, 2)))
    pr.report(0, 0.0, x=np.zeros((1, 2)))
    pr.report(1, 0.1, x=np.full((1, 2), 0.5))
    pr.update()
    lines = _wait_for_lines(err, 2)
    assert len(lines) >= 2 and all(x.startswith("demo: ") for x in lines), lines
    assert "50 % of the way" in lines[-1] and "step 1" in lines[-1], lines[-1]
    pr.close()
    assert not [t for t in threading.enumerate() if t.name == "trajopt-progress"]
    last = err.getvalue().splitlines()[-1]
    assert last.startswith("demo: finished in ") and "1 steps" in last
    n = len(err.getvalue().splitlines())
    time.sleep(3 * FAST_INTERVAL_S)
    assert len(err.getvalue().splitlines()) == n  # nothing after the end


def test_a_disabled_or_short_progress_prints_nothing(monkeypatch, capsys):
    pr = Progress(enabled=False)
    pr.start(3)
    pr.update()
    pr.close()
    monkeypatch.setenv(INTERVAL_ENV, "600")
    pr = Progress(enabled=True, desc="quick")
    pr.start(3)
    pr.update()
    pr.close()
    assert capsys.readouterr().err == ""


def test_the_last_line_counts_the_results_steps_not_the_nlps_one_program(monkeypatch,
                                                                           capsys):
    # issue 24: an NLP solve's line said "1 steps" where its summary said 155
    monkeypatch.setattr("trajopt.core.progress.SHOW_AFTER_S", 0.0)
    pr = Progress(enabled=True, lines=False)
    r = trajopt.solve("head_on_2", "nlp", progress=pr)
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert r.summary["steps"] > 1
    assert f", {r.summary['steps']} steps" in last, last


def _piped(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, **{INTERVAL_ENV: str(FAST_INTERVAL_S), "PYTHONPATH": str(ROOT)})
    return subprocess.run([sys.executable, "-m", "trajopt", *args], capture_output=True,
                          text=True, env=env, timeout=600, cwd=ROOT)


@pytest.mark.parametrize("args", [
    ("solve", "sphere_formation_t2", "--json"),
    ("solve", "att_4_5_3_formation_same_frame", "--method", "nlp", "--json"),
    ("compare", "att_4_5_2_avoid_same_frame", "--json"),
    ("track", "track_half_pitch_gusts", "--json"),
], ids=["solve-relax", "solve-nlp", "compare", "track"])
def test_a_piped_run_prints_progress_lines_on_stderr_and_one_json_on_stdout(args):
    p = _piped(*args)
    assert p.returncode in (0, 1), p.stderr
    json.loads(p.stdout)  # exactly one JSON document on stdout, nothing else
    assert p.stdout.count("\n") == 1
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    beats = [x for x in lines if " s, " in x or x.endswith(" s")]
    assert beats, p.stderr
    assert any(": finished in " in x for x in lines), p.stderr
    assert "Traceback" not in p.stderr and "\r" not in p.stderr  # lines, not a redrawn bar


def test_a_piped_sweep_prints_progress_lines(tmp_path):
    f = tmp_path / "two.toml"
    f.write_text('problems = ["sphere_formation_t2", "head_on_2"]\n')
    p = _piped("sweep", str(f), "--serial", "--out", str(tmp_path / "o"))
    assert p.returncode == 0, p.stderr
    lines = p.stderr.splitlines()
    assert any(x.startswith("sweep two: ") and " s, " in x for x in lines), p.stderr
    assert any(x.startswith("sweep two: 2 runs in ") for x in lines), p.stderr
    assert "2 runs (2 run now, 0 already done)" in p.stdout
