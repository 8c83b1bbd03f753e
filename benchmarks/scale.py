"""Benchmark: ``relax`` on random teams of 10 to 200 vehicles, 2D and 3D.

Random reconfigurations from
:func:`trajopt.scenarios.random_reconfiguration` (leaderless
protocol on the complete graph, bias 0.5/n, r* = 0.1 m, E = 0.1 m, dt = 0.1 s, 3000 steps;
starts and goals uniform in a square/cube of side 1.2 n^(1/d) m, 0.6 m apart). For each
size: success over seeds, steps, planner wall time (``solve_wall_s``: the run without the
metrics), milliseconds per step (mean over the runs of each run's mean, and the worst single
step), avoidance attempts. Runs one at a time (timings), default options.

Writes the ``scale`` section of docs/BENCHMARKS.md. Run from the repository root:
``python benchmarks/scale.py [--quick] [--no-write]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, write_section  # noqa: E402

import trajopt  # noqa: E402
from trajopt.scenarios import random_reconfiguration  # noqa: E402

#: Seeds per team size (fewer for the big teams, which take longer).
SEEDS = {10: 10, 25: 10, 50: 10, 100: 5, 200: 3}
#: Decentralized rows: (n, seeds).
DECENTRALIZED = {25: 5, 100: 2}


def measure(n: int, dim: int, seeds: int, mode: str) -> list:
    runs = []
    for seed in range(seeds):
        p = random_reconfiguration(n, dim, seed)
        r = trajopt.solve(p, "relax", mode=mode)
        s, st = r.summary, r.stats
        runs.append(dict(status=s["status"], steps=st["steps"], wall=s["solve_wall_s"],
                         ms_mean=st["step_ms_mean"], ms_max=st["step_ms_max"],
                         attempts=st["avoidance_attempts"], clearance=s["min_clearance"],
                         seed=seed))
        print(f"{dim}D n={n} {mode} seed {seed}: {s['status']} {st['steps']} steps "
              f"{s['solve_wall_s']:.2f} s {st['step_ms_mean']:.2f} ms/step", flush=True)
    c = Counter(r["status"] for r in runs)
    steps = [r["steps"] for r in runs]
    walls = [r["wall"] for r in runs]
    return [f"{dim}D", n, mode, len(runs), round(100 * c["reached"] / len(runs), 1),
            c["stalled"], c["collided"], int(np.median(steps)), max(steps),
            round(float(np.median(walls)), 2), round(max(walls), 2),
            round(float(np.mean([r["ms_mean"] for r in runs])), 2),
            round(max(r["ms_max"] for r in runs), 1),
            int(np.median([r["attempts"] for r in runs])),
            round(min(r["clearance"] for r in runs), 3)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="two seeds per size, up to 100")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args()
    seeds = {n: 2 for n in (10, 25, 50, 100)} if a.quick else SEEDS
    t0 = time.perf_counter()
    rows = []
    for dim in (2, 3):
        for n, k in seeds.items():
            rows.append(measure(n, dim, k, "centralized"))
        for n, k in ({} if a.quick else DECENTRALIZED).items():
            rows.append(measure(n, dim, k, "decentralized"))
    head = ["dim", "n", "mode", "runs", "reached %", "stalled", "collided", "steps (median)",
            "steps (max)", "wall s (median)", "wall s (max)", "ms/step (mean)",
            "ms/step (worst step)", "avoidance attempts (median)", "min clearance (m)"]
    md = markdown_table(head, rows)
    print(md)
    print(f"benchmark wall {time.perf_counter() - t0:.0f} s")
    if a.no_write:
        return
    body = (
        "`relax` (default options) on random reconfigurations "
        "(`trajopt.scenarios.random_reconfiguration`: leaderless "
        "protocol on the complete "
        "graph, bias 0.5/n, r* = 0.1 m, E = 0.1 m, dt = 0.1 s, 3000-step budget; starts and "
        "goals uniform in a square/cube of side 1.2 n^(1/d) m, at least 0.6 m apart), seeds "
        "0, 1, ... per size, one run at a time. Wall time is the planner's own "
        "(`solve_wall_s`, without the metrics); ms/step is the mean over runs of each run's "
        "mean step, and the worst single step of any run. A stalled run used the whole "
        "budget.\n\n" + md)
    write_section("scale", "Relax at scale: random teams of 10 to 200 (positions)", body)


if __name__ == "__main__":
    main()
