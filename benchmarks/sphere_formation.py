"""Wall time of the ten-vehicle sphere formation of thesis 5.6.2 (all 45 pairwise angle
constraints, one obstacle cone) and of the other bundled sphere problems.

Goal (issue #6): the 5.6.2 formation (Topology 2) under 2 s with the ``relax`` method on
the 2-core machine. The ``relax`` time is the planner's own wall time (every per-step SDP
and its setup, the rigid-rotation phase); "SDP s" is Clarabel's solve time alone. The
``nlp`` column times one Ipopt solve over the whole horizon.

Run from the repository root: ``python benchmarks/sphere_formation.py [--repeat R]
[--no-nlp]``. Writes the "sphere-formation" section of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, write_section  # noqa: E402

import trajopt  # noqa: E402

PROBLEMS = ["sphere_formation_t2", "sphere_formation_t4", "sphere_formation_4",
            "sphere_no_fly_zones", "atc_frankfurt_sector", "sphere_rendezvous_t2",
            "sphere_rendezvous_t3", "sphere_rendezvous_leader"]
GOAL_S = 2.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-nlp", action="store_true")
    args = ap.parse_args()
    rows = []
    for name in PROBLEMS:
        p = trajopt.load(name)
        walls, r = [], None
        for _ in range(args.repeat):
            r = trajopt.solve(p, "relax")
            walls.append(r.solve_wall_s)
        s = r.summary
        row = [name, p.n, int((p.separation > 0).sum() // 2), s["status"], s["steps"],
               statistics.median(walls), r.stats.get("sdp_time_s", 0.0),
               r.stats.get("max_pairs_in_play", 0)]
        if not args.no_nlp:
            rn = trajopt.solve(p, "nlp")
            row += [rn.summary["status"], rn.solve_wall_s, rn.stats.get("knots")]
        rows.append(row)
        print(row, flush=True)
    head = ["problem", "n", "pairs", "relax status", "steps", "relax wall s (median)",
            "SDP s", "pairs in play (max)"]
    if not args.no_nlp:
        head += ["nlp status", "nlp wall s", "knots"]
    t2 = next(r for r in rows if r[0] == "sphere_formation_t2")
    verdict = "meets" if t2[5] < GOAL_S else "misses"
    body = (f"5.6.2, Topology 2 (ten vehicles, all 45 pairwise constraints at β = 20°, one "
            f"α = 30° cone): **{t2[5]:.3g} s** with `relax`, which {verdict} the goal of "
            f"{GOAL_S:g} s. Only the constraints one step can reach enter each SDP "
            "(\"pairs in play\"); the others hold whatever the step.\n\n"
            + markdown_table(head, rows)
            + f"\n\nMedian of {args.repeat} runs for `relax`; one run for `nlp`. "
            "The 5.6.2 formation runs 120 extra steps of rigid rotation (5.6.1) after "
            "settling, included in its step count.")
    write_section("sphere-formation", "Sphere family: 5.6.2 formation and the other "
                  "chapter 5 problems", body)


if __name__ == "__main__":
    main()
