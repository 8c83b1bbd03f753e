"""Benchmark: airspaces of 30, 100 and 200 aircraft (issue 16), both sphere methods.

Random airspaces from the ``[generate] kind = "airspace"`` generator
(trajopt/families/sphere/airspace.py): starts and goals uniform in a spherical cap of
25° (30 aircraft), 46.55° (100) and 67.95° (200) -- the same density --, each set at least
4° apart, separation β = 3°, max_step 0.5°, one virtual leader per aircraft (protocol
``reconfigure``). Reporting seeds 0, 1, 2 (the deadlock rules were tuned on seeds
100-107, which are not reported). Plus the bundled ``airspace_central_europe`` (58
designed flights, 5 nmi) and an enclosed goal (must end ``stalled``).

Columns: status, steps, ms per step (relax: the mean of the filter's steps, and the
worst step), wall (the planner's ``solve_wall_s``, without the metrics), minimum
separation (the metrics' certified bound on the great-circle arcs, degrees or km),
violations (``collisions``), path ratio (the summed arc length over the summed
great-circle distances start -> goal; 1 is straight).

Writes the ``airspace`` section of docs/BENCHMARKS.md. From the repository root:
``python benchmarks/airspace.py [--quick] [--no-write]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, write_section  # noqa: E402

import trajopt  # noqa: E402
from trajopt.families.sphere.airspace import (  # noqa: E402
    cap_radius_for_density,
    enclosed_goal_document,
)
from trajopt.io.loader import parse_data  # noqa: E402
from trajopt.maths.sphere_geometry import angle  # noqa: E402

SIZES = (30, 100, 200)
SEEDS = (0, 1, 2)


def airspace(n: int, seed: int):
    return parse_data({"family": "sphere", "name": f"airspace_{n}_s{seed}",
                       "units": {"angle": "deg"},
                       "generate": {"kind": "airspace", "n": n, "seed": seed,
                                    "cap_radius": math.degrees(cap_radius_for_density(n)),
                                    "separation": 3.0, "min_spacing": 4.0,
                                    "max_step": 0.5}})


def row(label: str, r, km: bool = False) -> list:
    s, st, p = r.summary, r.stats, r.problem
    gc = float(angle(p.starts, p.goals).sum())
    ratio = s["path_length_total"] / gc if gc > 0 else float("nan")
    ms = (f"{st['step_ms_mean']:.2f} (worst {st['step_ms_max']:.1f})" if "step_ms_mean" in st
          else f"{1e3 * s['solve_wall_s'] / max(st['steps'], 1):.1f} (whole run)")
    sep = (f"{s['min_separation_km']:.3f} km" if km
           else f"{s['min_pair_angle_deg']:.4f}°")
    extra = ""
    if r.method == "scp" and "seed_objective" in st:
        extra = (f"SCP: stride {st['stride']}, {st['accepted']}/{st['iterations']} iterations "
                 f"accepted, {st['variables']} variables, length objective "
                 f"{st['seed_objective']:.4g} -> {st['objective']:.4g}")
    elif "follow_vehicle_steps" in st:
        extra = (f"filter: {st['turn_vehicle_steps']} right turns, "
                 f"{st['follow_vehicle_steps']} boundary-following vehicle-steps")
    print(label, r.method, s["status"], st["steps"], ms, f"{s['solve_wall_s']:.2f}s", sep,
          s["collisions"], f"{ratio:.3f}", flush=True)
    return [label, r.method, s["status"], st["steps"], ms, f"{s['solve_wall_s']:.2f}", sep,
            s["collisions"], f"{ratio:.3f}", extra]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="one seed, relax only at 200")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args()
    seeds = SEEDS[:1] if a.quick else SEEDS
    t0 = time.perf_counter()
    rows, summary = [], {}
    for n in SIZES:
        for seed in seeds:
            p = airspace(n, seed)
            for method in ("relax", "scp"):
                if a.quick and method == "scp" and n == 200:
                    continue
                r = trajopt.solve(p, method)
                rows.append(row(f"{n} (seed {seed})", r))
                summary.setdefault((n, method), []).append(r)
    bundled = trajopt.load("airspace_central_europe")
    for method in ("relax", "scp"):
        rows.append(row(f"airspace_central_europe ({bundled.n})", trajopt.solve(bundled, method),
                        km=True))
    enc = parse_data(enclosed_goal_document(patience=400))
    r = trajopt.solve(enc, "relax")
    rows.append(row(f"enclosed goal ({enc.n}, patience 400)", r)[:-1] + [r.message])
    head = ["airspace", "method", "status", "steps", "ms/step", "wall s", "min separation",
            "violations", "path ratio", "notes"]
    lines = []
    for (n, method), rs in summary.items():
        reached = sum(x.summary["status"] == "reached" for x in rs)
        walls = [x.summary["solve_wall_s"] for x in rs]
        viol = sum(x.summary["collisions"] for x in rs)
        ms = ""
        if method == "relax":
            ms = (f", {np.mean([x.stats['step_ms_mean'] for x in rs]):.2f} ms per step (mean "
                  f"of the runs), worst step {max(x.stats['step_ms_max'] for x in rs):.1f} ms")
        lines.append(f"- {n} aircraft, {method}: {reached}/{len(rs)} reached, {viol} "
                     f"violations on the arcs, wall {min(walls):.1f}-{max(walls):.1f} s{ms}")
    body = (
        "Issue 16: random airspaces at the same density (30 aircraft in a 25° cap, 100 in "
        "46.55°, 200 in 67.95°; starts and goals 4° apart, β = 3°, max_step 0.5°, one "
        "virtual leader per aircraft), generated by `[generate] kind = \"airspace\"`, "
        "reporting seeds 0-2 (the deadlock rules were tuned on seeds 100-107). `relax` runs "
        "its tangent-plane filter mode (auto beyond 12 vehicles), `scp` the sequential "
        "convex programme on OSQP (time_budget 40 s, anytime; `nlp`'s Ipopt declines "
        "airspaces beyond 12 vehicles). "
        "Min separation is the metrics' certified lower bound on the great-circle arcs; "
        "path ratio = summed arc length / summed great-circle distance. Timings on a "
        "shared 2-core machine (other sessions were running): pessimistic.\n\n"
        + "\n".join(lines) + "\n\n" + markdown_table(head, rows)
        + f"\n\nBenchmark wall {time.perf_counter() - t0:.0f} s.")
    print(body)
    if not a.no_write:
        write_section("airspace", "Airspaces: 30 to 200 aircraft on the sphere (issue 16)",
                      body)


if __name__ == "__main__":
    main()
