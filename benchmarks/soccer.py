"""Benchmark: the three RoboCup SSL soccer reconfigurations with the relax method.

Writes steps, avoidance attempts and wall time (and the per-step cost) to the ``soccer``
section of docs/BENCHMARKS.md, next to the thesis's published numbers (Matlab, 2012).
Run from the repository root: ``python benchmarks/soccer.py``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, thesis_reference, write_section  # noqa: E402

import trajopt  # noqa: E402

PROBLEMS = {"soccer_play_off": "play_off", "soccer_free_kick_defence": "free_kick_defence",
            "soccer_corner_kick_defence": "corner_kick_defence"}
REPEATS = 3


def main() -> None:
    ref = thesis_reference("3.5_soccer")["published"]
    rows = []
    for mode in ("centralized", "decentralized"):
        for name, key in PROBLEMS.items():
            best = None
            for _ in range(REPEATS):
                t0 = time.perf_counter()
                r = trajopt.solve(name, "relax", mode=mode)
                wall = time.perf_counter() - t0
                if best is None or wall < best[0]:
                    best = (wall, r)
            wall, r = best
            s, st = r.summary, r.stats
            pub = ref.get(key, {})
            rows.append([name, mode, s["status"], st["steps"], st["avoidance_attempts"],
                         st["conic_solves"], s["collisions"], round(s["min_clearance"] * 1e3, 1),
                         round(wall, 3), round(st["step_ms_mean"], 3), round(st["step_ms_max"], 3),
                         pub.get("steps"), pub.get("avoidance_attempts"), pub.get("wall_s")])
            print(*rows[-1])
    body = (
        "Relax method (consensus (3.4.12) on Topology 1 with Q-CAC), default options, best "
        f"of {REPEATS} runs. Coordinates are designed (the thesis prints none), so step and "
        "attempt counts compare only in magnitude with the thesis's Matlab runs (last three "
        "columns). Goal: < 1 s per problem and < 5 ms per step for 11 robots.\n\n"
        + markdown_table(
            ["problem", "mode", "status", "steps", "avoidance attempts", "conic solves",
             "collisions", "min clearance (mm)", "wall (s)", "step mean (ms)", "step max (ms)",
             "thesis steps", "thesis attempts", "thesis wall (s)"], rows))
    write_section("soccer", "Soccer reconfigurations (positions / relax)", body)


if __name__ == "__main__":
    main()
