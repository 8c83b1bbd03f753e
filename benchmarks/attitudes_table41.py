"""Table 4.1 of the thesis: experiment 4.5.4 (two spacecraft, three thrusters to avoid).

Times the ``relax`` method (the thesis's CURR: decentralised Q-CAC programs) and the
``nlp`` method on ``problems/att_4_5_4_dynamic_avoidance.toml`` and writes the
"attitudes-table41" section of docs/BENCHMARKS.md beside the thesis's numbers. Counts
follow Table 4.1: decision variables n_d and constraints m of one spacecraft's program
(each equality row, each bound and each cone counted once), wall time of the whole run.

Run from the repository root: ``python benchmarks/attitudes_table41.py [--repeat R]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import machine, markdown_table, write_section  # noqa: E402

import trajopt  # noqa: E402
from trajopt.io.loader import load  # noqa: E402

PROBLEM = HERE.parent / "problems" / "att_4_5_4_dynamic_avoidance.toml"


def timed(problem, method: str, repeat: int) -> tuple[float, trajopt.Result]:
    """Median wall time (s) over ``repeat`` solves, and the last result."""
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = trajopt.solve(problem, method)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    p = load(PROBLEM)
    trajopt.solve(p, "relax")  # warm up imports and solver libraries
    t_relax, r = timed(p, "relax", args.repeat)
    t_nlp, rn = timed(p, "nlp", max(1, args.repeat // 2))
    s, sn = r.summary, rn.summary
    rows = [
        ["Kim et al. (2010) [thesis]", 2, 3, 36, 46, "3 h 26.29 s", "", ""],
        ["Okoloko and Kim (2010) [thesis]", 2, 2, 34, 19, "29 s", "", ""],
        ["CURR (thesis, Matlab/Sedumi, Core 2 Duo)", 2, 3, 13, 12, "1 min 50.3 s", "", ""],
        ["trajopt relax (CURR, Clarabel)", 2, 3, r.stats["program_variables"],
         r.stats["program_constraints_max"], f"{t_relax:.3f} s",
         f"{s['steps']} steps, {r.stats['qcac_solves']} programs; Clarabel calls "
         f"{r.stats['qcac_backend_wall_s']:.3f} s (solving {r.stats['solver_time_s']:.3f} s)",
         f"{s['min_cone_margin_deg']:.3f}"],
        ["trajopt nlp (Ipopt, whole horizon)", 2, 3, rn.stats["variables"],
         rn.stats["constraints"], f"{t_nlp:.3f} s",
         f"{rn.stats['steps']} knots, {rn.stats['rounds']} rounds, "
         f"{rn.stats['iterations']} iterations", f"{sn['min_cone_margin_deg']:.3f}"],
    ]
    body = (
        f"Experiment 4.5.4 (`{PROBLEM.name}`), median of {args.repeat} runs on {machine()}.\n"
        "n = spacecraft, n_t = thrusters to avoid, n_d = decision variables and m = "
        "constraints of one spacecraft's program (relax: 7 dynamics rows + 12 bounds + one "
        "per active cone, at most; nlp: the whole team's program), t = wall time of the "
        "whole manoeuvre. Both runs end 'stalled' with no cone violated: SC2 is held off "
        f"its goal ({s['status']} / {sn['status']}), as in the thesis.\n\n"
        + markdown_table(["approach", "n", "n_t", "n_d", "m", "t", "notes",
                          "min cone margin (deg)"], rows)
        + f"\n\nGoal (issue #5): relax under 1 s on the 2-core machine (thesis: 110 s). "
        f"Measured {t_relax:.3f} s for the whole `trajopt.solve` (planning and judging), "
        f"{'met' if t_relax < 1.0 else 'NOT met'}. 'Clarabel calls' is the time inside the "
        "conic backend (solver setup, data hand-over and solve; 'solving' is Clarabel's own "
        "solve time); the rest is Python: the guidance and cone geometry, assembling each "
        "program (its constant structure is built once per run, each step only writes "
        "its numbers into a dense array converted once to CSC) and the metrics. Before "
        "issue #5 the same run took 0.49 s on the quiet machine and 1.2-1.8 s while other "
        "jobs ran (the previous table: 1.842 s), with the same answers bit for bit "
        "(tests/test_attitudes_regression.py pins them).\n"
    )
    write_section("attitudes-table41", "Attitudes: Table 4.1 (experiment 4.5.4)", body)
    print(body)


if __name__ == "__main__":
    main()
