"""Benchmark: retiming (toppra) and the PID flight of the tracking problems, and how they
scale with the team size. Writes the "tracking" section of docs/BENCHMARKS.md.

Run from the repository root: ``python benchmarks/tracking.py``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import markdown_table, write_section  # noqa: E402

import trajopt  # noqa: E402
from trajopt.tracking.retime import check_limits, retime  # noqa: E402
from trajopt.tracking.tracker import PID, Disturbances, simulate  # noqa: E402

FILES = ("track_a61_waypoints", "track_a62_two_drone", "track_half_pitch_gusts")
TEAM_SIZES = (1, 10, 50, 100)
REPEATS = 3
#: Safety width of the scaling teams, metres (the issue-25 crowds' E), and the tracking
#: family's default deviation budget, a quarter of it.
SCALING_E = 0.03
SCALING_BUDGET = SCALING_E / 4


def best_of(f, repeats: int = REPEATS) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t0)
    return best, out


def problems_table() -> str:
    rows = []
    for name in FILES:
        wall, r = best_of(lambda name=name: trajopt.solve(name))
        s, st = r.summary, r.stats
        rows.append([name, s["n_agents"], s["plan_method"], st.get("plan_wall_s"),
                     st["retime_wall_s"], st["sim_wall_s"], wall, s["steps"],
                     s["retime_duration"], s["tracking_rmse"], s["goal_error_max"],
                     s["retime_path_deviation"], s["tracking_budget"],
                     s["tracking_budget_margin"], s["status"]])
    return markdown_table(["problem", "n", "plan", "plan s", "retime s", "sim s", "total s",
                           "samples", "flight s", "rmse m", "end err m", "ref dev m",
                           "budget left m", "after flight m", "status"], rows)


def scaling_table() -> str:
    rng = np.random.default_rng(0)
    rows = []
    for n in TEAM_SIZES:
        starts = rng.uniform(-10, 10, (n, 2))
        goals = rng.uniform(-10, 10, (n, 2))
        s = np.linspace(0, 1, 200)[:, None, None]
        plan = starts + s * (goals - starts) + 0.2 * np.sin(6 * np.pi * s) * rng.normal(
            size=(1, n, 2))
        t_rt, traj = best_of(lambda plan=plan: retime(plan, 1.0, 0.5, simplify=0.01))
        t_chk, chk = best_of(lambda traj=traj: check_limits(traj, 1 / 30))
        t = np.arange(int(traj.duration * 30) + 1) / 30
        ref = traj(t)
        dist = Disturbances(noise_std=0.005, dropout=0.05, gust_std=0.1,
                            proximity_accel=0.3, proximity_range=3.0, seed=1)
        t_sim, _ = best_of(lambda ref=ref, dist=dist: simulate(
            ref, 1 / 30, PID(kp=0.9, ki=0.2, kd=1.0), disturbances=dist))
        t_bud, held = best_of(lambda plan=plan: retime(plan, 1.0, 0.5, simplify=0.01,
                                                       max_deviation=SCALING_BUDGET))
        rows.append([n, 2 * n, traj.pieces, traj.duration, t_rt, t_chk, len(t), t_sim,
                     1e6 * t_sim / len(t), chk.ok, 1e3 * traj.path_deviation,
                     1e3 * held.path_deviation, held.pieces, held.duration, t_bud,
                     check_limits(held, 1 / 30).ok])
    return markdown_table(["drones", "joint dims", "pieces", "duration s", "retime s",
                           "check s", "samples", "sim s", "sim us/sample", "limits ok",
                           "dev mm", "budget: dev mm", "pieces", "duration s", "retime s",
                           "limits ok"], rows)


def main() -> None:
    retime(np.array([[0.0, 0.0], [1.0, 0.0]]))  # import toppra outside the timings
    body = (
        f"Best of {REPEATS} runs. `plan s` is the positions planner called through "
        "`trajopt.solve`, `retime s` toppra including the limits check, `sim s` the PID "
        "flight at 30 Hz (noise, drop-outs, gusts and downwash where the file has them). "
        "`ref dev m` is the certified distance of the reference from the plan (within "
        "E/4 = 2.5 cm), `budget left m` E minus it (min over drones), `after flight m` that "
        "less the flown max tracking error (negative: the flight used more than the plan's "
        "margin affords).\n\n"
        + problems_table()
        + "\n\nScaling: random wavy 200-sample plans in a 20 m square, retimed jointly "
        "(`simplify` 1 cm), then flown with every disturbance on (downwash is O(n^2) per "
        "sample). `dev mm`: the certified deviation of the reference from the plan without "
        f"a budget (best effort, `retime()`'s default); `budget:` the same plans retimed "
        f"with the tracking family's budget for E = {SCALING_E * 100:g} cm "
        f"(E/4 = {SCALING_BUDGET * 1e3:g} mm per drone).\n\n" + scaling_table())
    write_section("tracking", "Tracking: toppra retiming and the PID flight", body)
    print(body)


if __name__ == "__main__":
    main()
