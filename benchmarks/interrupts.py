"""Bounded time and Ctrl-C (issue 11): how long after SIGINT ``trajopt solve`` exits, and
how far past ``time_limit`` a solve ends, for every method; writes the "interrupts"
section of docs/BENCHMARKS.md.

Ctrl-C: ``trajopt solve FILE --out DIR`` in a child process, SIGINT 0.2 s after the
solver is seen iterating (the child's progress hook prints a marker, as in
tests/test_interrupt.py); the latency is from the signal to the child's exit (interpreter
teardown included). Time limits: ``trajopt.solve(problem, method, time_limit=L)``;
the overshoot is ``solve_wall_s - L``.

    python benchmarks/interrupts.py [--repeats 3] [--limit 1.0]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from _report import write_section  # noqa: E402

INTERRUPTS = [  # (problem, method, progress hook that marks "iterating")
    ("soccer_play_off", "nlp", "iteration"),  # one long Ipopt solve
    ("att_4_5_5_consensus_plumes", "nlp", "iteration"),  # Ipopt rounds
    ("sphere_no_fly_zones", "nlp", "iteration"),
    ("crowd_antipodal_2d_100", "relax", "update"),  # per-step cone programs and QPs
    ("crowd_antipodal_2d_100", "crowd", "update"),
    ("sphere_formation_t2", "relax", "update"),  # per-step Clarabel SDPs
]


def interrupts(repeats: int) -> str:
    from test_interrupt import _interrupt

    rows = ["| problem | method | runs | exit 130 | latency median / max, s | traceback "
            "| --out written |", "|---|---|---|---|---|---|---|"]
    for prob, method, hook in INTERRUPTS:
        lat, codes, tb, written = [], 0, 0, 0
        for _ in range(repeats):
            with tempfile.TemporaryDirectory() as d:
                out = Path(d) / "out"
                code, dt, err = _interrupt(["solve", prob, "--method", method, "--out",
                                            str(out)], hook, Path(d))
                lat.append(dt)
                codes += code == 130
                tb += "Traceback" in err
                written += out.exists() or any(p.name.startswith(".out.")
                                               for p in Path(d).iterdir())
        rows.append(f"| {prob} | {method} | {repeats} | {codes} | "
                    f"{statistics.median(lat):.2f} / {max(lat):.2f} | {tb} | {written} |")
        print(rows[-1], flush=True)
    return "\n".join(rows)


def time_limits(limit: float) -> str:
    from test_time_limit import CASES

    import trajopt
    from trajopt.cli.tracking import tracking_problem

    rows = ["| problem | method | limit s | status | steps kept | solve_wall_s | overshoot s |",
            "|---|---|---|---|---|---|---|"]
    for prob, method, _ in CASES:
        p = tracking_problem(prob) if method == "pid" else trajopt.load(prob)
        r = trajopt.solve(p, method, time_limit=limit)
        s = r.summary
        rows.append(f"| {prob} | {method} | {limit:g} | {s['status']} | {s['steps']} | "
                    f"{r.solve_wall_s:.2f} | {r.solve_wall_s - limit:+.2f} |")
        print(rows[-1], flush=True)
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--limit", type=float, default=1.0)
    a = ap.parse_args()
    import os

    load = os.getloadavg()[0]
    body = f"""
Ctrl-C: `trajopt solve FILE --method M --out DIR`, SIGINT 0.2 s after the solver is seen
iterating; latency from the signal to the process's exit. Time limits: `trajopt.solve(...,
time_limit={a.limit:g})`, the overshoot past the limit (the limit is checked at every step,
round and Ipopt iteration and before each program is built; building one program and the
setup before the first step are not interrupted). Load average {load:.1f} on this machine
while measuring (shared with other jobs): the figures are pessimistic.

{interrupts(a.repeats)}

{time_limits(a.limit)}
"""
    write_section("interrupts", "Ctrl-C and time limits (issue 11)", body)


if __name__ == "__main__":
    main()
