"""Stress harness: ``relax`` on generated reconfigurations, counted reached / stalled /
collided.

Sets (see :mod:`trajopt.families.positions.generate`): random 2D and 3D
teams of 10, 25 and 50 vehicles over
20 seeds each (and 25 in decentralized mode), antipodal swaps on a circle / sphere, and a
dense 2D set of 50 at twice the density (beyond the target: it shows the limits). Prints
one line per run and a table per set, and writes the ``relax_stress`` section of
docs/BENCHMARKS.md.

Run from the repository root: ``python benchmarks/relax_stress.py [--seeds 20] [--jobs 2]
[--no-write] [--only "2D n=25"]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, write_section  # noqa: E402

SEEDS = 20
SIZES = (10, 25, 50)
ANTIPODAL = ((2, 4), (2, 8), (2, 12), (2, 20), (3, 8), (3, 20), (3, 40))


#: What the same harness measured before the fixes of the scale issue (commit fc9cdef).
BEFORE = (
    "Before the scale fixes (commit fc9cdef, same sets, centralized): random 2D reached "
    "19/20 (n = 10), 13/20 (n = 25), 17/20 (n = 50), 81.7 % overall; 3D 60/60; antipodal "
    "7/7 (but the 3D swap of 40 took 47 s, 190 ms per step, on conic solves). The 11 "
    "stalled 2D seeds are regression tests in tests/test_relax_scale.py.")
#: The dense set (beyond the target): twice the density, side 0.85 sqrt(n) m.
DENSE, DENSE_N = 0.85, 50
#: Decentralized sets: (dim, n).
DECENTRALIZED = ((2, 25), (3, 25))


def cases(seeds: int) -> list[tuple[str, str, int, int, int, str]]:
    """(set name, kind, dim, n, seed, mode) of every run."""
    out = []
    for dim in (2, 3):
        for n in SIZES:
            out += [(f"random {dim}D n={n}", "random", dim, n, s, "centralized")
                    for s in range(seeds)]
    out += [(f"random {dim}D n={n} decentralized", "random", dim, n, s, "decentralized")
            for dim, n in DECENTRALIZED for s in range(seeds)]
    out += [(f"antipodal {dim}D n={n}", "antipodal", dim, n, 0, "centralized")
            for dim, n in ANTIPODAL]
    out += [(f"dense 2D n={DENSE_N} (side {DENSE} sqrt(n))", "dense", 2, DENSE_N, s,
             "centralized") for s in range(seeds)]
    return out


def run_case(case: tuple[str, str, int, int, int, str]) -> dict:
    """Solve one case; the summary fields the tables need."""
    import trajopt
    from trajopt.scenarios import antipodal_swap, random_reconfiguration

    name, kind, dim, n, seed, mode = case
    if kind == "antipodal":
        p = antipodal_swap(n, dim)
    else:
        p = random_reconfiguration(n, dim, seed, density=DENSE if kind == "dense" else 1.2)
    t0 = time.perf_counter()
    r = trajopt.solve(p, "relax", mode=mode)
    s, st = r.summary, r.stats
    return dict(set=name, seed=seed, status=s["status"], steps=st["steps"],
                wall=time.perf_counter() - t0, collisions=s["collisions"],
                clearance=s["min_clearance"], error=s["goal_error_max"],
                attempts=st["avoidance_attempts"], following=st["boundary_following"],
                message=s["message"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=SEEDS)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", default="",
                    help="run only the sets whose name contains this, e.g. '2D n=25'")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args()
    todo = [c for c in cases(a.seeds) if a.only in c[0]]
    rows: dict[str, list[dict]] = {}
    with ProcessPoolExecutor(a.jobs) as ex:
        for res in ex.map(run_case, todo):
            rows.setdefault(res["set"], []).append(res)
            if res["status"] != "reached":
                print(f"{res['set']} seed {res['seed']}: {res['status']} {res['message']}",
                      flush=True)
    table = []
    for name, rs in rows.items():
        c = Counter(r["status"] for r in rs)
        table.append([name, len(rs), c["reached"], c["stalled"], c["collided"],
                      round(100 * c["reached"] / len(rs), 1),
                      max(r["steps"] for r in rs), round(max(r["wall"] for r in rs), 2),
                      round(min(r["clearance"] for r in rs), 4),
                      ", ".join(str(r["seed"]) for r in rs if r["status"] != "reached")
                      or "-"])
    head = ["set", "runs", "reached", "stalled", "collided", "reached %", "max steps",
            "max wall (s)", "min clearance (m)", "not reached (seeds)"]
    md = markdown_table(head, table)
    print(md)
    if not a.no_write:
        target = [r for name, rs in rows.items() if not name.startswith("dense")
                  for r in rs]
        dense = [r for name, rs in rows.items() if name.startswith("dense") for r in rs]
        total, ok = len(target), sum(r["status"] == "reached" for r in target)
        nd, okd = len(dense), sum(r["status"] == "reached" for r in dense)
        bad = sum(r["status"] == "collided" for r in target)
        badd = sum(r["status"] == "collided" for r in dense)
        body = (
            "`relax` (default options; centralized unless the set says decentralized) on "
            "generated reconfigurations "
            "(`trajopt.families.positions.generate`): leaderless protocol on the complete "
            "graph, bias 0.5/n, "
            "r* = 0.1 m, E = 0.1 m, dt = 0.1 s, 3000 steps. Random sets: starts and goals "
            "uniform in a square/cube of side 1.2 n^(1/d) m, 0.6 m apart, seeds "
            f"0..{a.seeds - 1}. Antipodal: every vehicle crosses the centre of a circle / "
            f"sphere. Target sets: {ok} of {total} reached "
            f"({100 * ok / max(total, 1):.1f} %), {bad} collided. The dense set (twice the "
            f"density, beyond the target) shows the limits: {okd} of {nd} reached, "
            f"{badd} collided, the others stalled (see docs/positions.md).\n\n"
            + md + "\n\n" + BEFORE)
        write_section("relax_stress", "Relax stress sets (positions)", body)


if __name__ == "__main__":
    main()
