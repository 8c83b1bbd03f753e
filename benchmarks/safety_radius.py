"""Benchmark: the safety radius kept (issue 25) -- the issue's table re-measured.

Cases are the issue's held-out crowds, built by the ``[generate]`` kinds: antipodal and
random swaps (seed 0), 2D and 3D, N = 20, r* = 0.09 m, E = 0.03 m (a kept margin, the
default ``safety_meaning``), neighbours 3 r* apart, 1 m/s, max_step r*/2; and the
antipodal 2D swap of N = 100 for the per-step methods. Every avoiding positions method of
the registry that accepts the case runs with its default options (each solve under
``--limit`` seconds, default 300). Columns: the verdict, the plan's smallest pair
clearance beyond 2 r* on the continuous segments ("pair distance - 2 r*", the issue's
column: r* + E is kept by a pair when it is at least 2 E = 0.06 m),
``min_safety_clearance`` (against the kept radii r* + E; negative = entered) and the
solve's wall time.

Run it on another tree to compare (the numbers before this work):
``PYTHONPATH=/path/to/other/tree python benchmarks/safety_radius.py --no-write``.

Writes the ``safety_radius`` section of docs/BENCHMARKS.md. From the repository root:
``python benchmarks/safety_radius.py [--limit 300] [--methods relax scp] [--no-write]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, write_section  # noqa: E402

import trajopt  # noqa: E402
from trajopt.core.errors import ProblemError  # noqa: E402
from trajopt.io.loader import parse_data  # noqa: E402
from trajopt.metrics.positions import pair_clearances  # noqa: E402

#: The issue's parameters: r* and E (metres), spacing in radii, speed (m/s), step (m).
ISSUE = {"radius": 0.09, "safety": 0.03, "spacing_radii": 3, "speed": 1.0,
         "max_step": 0.045}
#: (label, [generate] keys besides the issue's, methods: None = every avoiding one).
CASES = [
    ("antipodal 2D N = 20", {"kind": "antipodal", "dim": 2, "n": 20}, None),
    ("random swap 2D N = 20", {"kind": "random_swap", "dim": 2, "n": 20, "seed": 0}, None),
    ("antipodal 3D N = 20", {"kind": "antipodal", "dim": 3, "n": 20}, None),
    ("random swap 3D N = 20", {"kind": "random_swap", "dim": 3, "n": 20, "seed": 0}, None),
    ("antipodal 2D N = 100", {"kind": "antipodal", "dim": 2, "n": 100}, ("relax", "crowd")),
]
#: Positions methods that plan no avoidance.
NOT_AVOIDING = {"consensus"}


def case(gen: dict):
    """The generated problem of one case."""
    return parse_data({"family": "positions", "generate": {**ISSUE, **gen}},
                      Path(f"issue25_{gen['kind']}_{gen['dim']}d_{gen['n']}.toml"))


def row(label: str, p, method: str, limit: float) -> list[object]:
    """One table row: case, method, status, pair clearance - 2 r*, safety clearance, wall."""
    try:
        r = trajopt.solve(p, method, time_limit=limit)
    except ProblemError as e:
        return [label, method, f"declined: {e.message[:60]}", None, None, None]
    s = r.summary
    gap = float(pair_clearances(np.asarray(r.x, float), np.asarray(p.radii, float))[0].min())
    return [label, method, s["status"], gap, s["min_safety_clearance"], s["solve_wall_s"]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit", type=float, default=300.0, help="time limit per solve, s")
    ap.add_argument("--methods", nargs="*", help="only these methods")
    ap.add_argument("--no-write", action="store_true", help="print, do not write the doc")
    a = ap.parse_args()
    avoiding = [m for m in trajopt.methods("positions") if m not in NOT_AVOIDING]
    rows = []
    for label, gen, only in CASES:
        p = case(gen)
        for m in avoiding:
            if (only is not None and m not in only) or (a.methods and m not in a.methods):
                continue
            rows.append(row(label, p, m, a.limit))
            print(" | ".join("-" if v is None else f"{v:.4g}" if isinstance(v, float)
                             else str(v) for v in rows[-1]), flush=True)
    table = markdown_table(["case", "method", "status", "pair distance - 2 r*, m",
                            "min_safety_clearance (vs r* + E), m", "wall s"], rows)
    body = f"""`python benchmarks/safety_radius.py`: issue 25's held-out crowds (r* = 0.09 m,
E = 0.03 m a kept margin, neighbours 3 r* apart, 1 m/s), every avoiding method with its
defaults. r* + E is kept when the pair clearance beyond 2 r* is at least 2 E = 0.06 m
(issue's column) and `min_safety_clearance` is at least -1e-6 m (`SAFETY_TOL`); a run
that keeps r* but not r* + E is `unsafe`.

{table}
"""
    if a.no_write:
        print(body)
    else:
        write_section("safety_radius", "Safety radius kept (issue 25)", body)


if __name__ == "__main__":
    main()
