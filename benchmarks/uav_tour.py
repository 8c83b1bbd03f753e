"""Benchmark: the 12-UAV three-region tour (thesis 3.5.4) with the relax and consensus methods.

Writes steps per leg, avoidance attempts, conic solves and wall time to the ``uav_tour``
section of docs/BENCHMARKS.md, next to the thesis's published 4.165 s (Matlab, 2012).
Run from the repository root: ``python benchmarks/uav_tour.py``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, thesis_reference, write_section  # noqa: E402

import trajopt  # noqa: E402

NAME = "uav_three_region_tour"
REPEATS = 3
RUNS = [("relax", {"mode": "centralized"}), ("relax", {"mode": "decentralized"}),
        ("consensus", {})]


def main() -> None:
    ref = thesis_reference("3.5.4_uavs")
    rows = []
    for method, opts in RUNS:
        best = None
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            r = trajopt.solve(NAME, method, **opts)
            wall = time.perf_counter() - t0
            if best is None or wall < best[0]:
                best = (wall, r)
        wall, r = best
        s, st = r.summary, r.stats
        done = [int(k) for k in r.arrays["leg_done"]]
        per_leg = [b - a if b >= 0 else None for a, b in zip([0, *done[:-1]], done,
                                                               strict=True)]
        rows.append([method, opts.get("mode", "-"), s["status"], f"{st['legs_done']}/{st['legs']}",
                     st["steps"], " / ".join(str(n) for n in per_leg),
                     st.get("avoidance_attempts", "-"), st.get("conic_solves", "-"),
                     s["collisions"], round(s["min_clearance"] * 1e3, 1), round(wall, 3),
                     round(st["step_ms_mean"], 3) if "step_ms_mean" in st else "-",
                     ref.get("published_wall_s")])
        print(*rows[-1])
    body = (
        f"`{NAME}`: 12 UAVs, r* = 0.045 m, E = 0.09 m, Topology 1, (3.4.12); starts about "
        "REGION_1 -> arc about REGION_2 -> circle about REGION_3 -> home (designed "
        f"coordinates, see the file). Default options, best of {REPEATS} runs. `consensus` is "
        "the protocol without avoidance (the collisions avoidance prevents). The thesis "
        "(Matlab) reports 4.165 s and no collisions for its own coordinates.\n\n"
        + markdown_table(
            ["method", "mode", "status", "legs", "steps", "steps per leg",
             "avoidance attempts", "conic solves", "collisions", "min clearance (mm)",
             "wall (s)", "step mean (ms)", "thesis wall (s)"], rows))
    write_section("uav_tour", "12-UAV three-region tour (positions, thesis 3.5.4)", body)


if __name__ == "__main__":
    main()
