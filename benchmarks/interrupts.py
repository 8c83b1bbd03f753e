"""Bounded time and Ctrl-C (issue 11): how long after SIGINT ``trajopt solve`` exits, and
how far past ``time_limit`` a solve ends, for every method; writes the "interrupts"
section of docs/BENCHMARKS.md.

Ctrl-C: ``trajopt solve FILE --out DIR`` in a child process, SIGINT 0.2 s after the
solver is seen iterating (the child's progress hook prints a marker, as in
tests/test_interrupt.py); the latency is from the signal to the child's exit (interpreter
teardown included). Time limits: ``trajopt.solve(problem, method, time_limit=L)``;
the overshoot is ``solve_wall_s - L``.

    python benchmarks/interrupts.py [--repeats 3] [--limit 1.0]
    python benchmarks/interrupts.py --large [--limit 10] [--cap 240]

``--large`` (issue 28) writes the "interrupts_large" section instead: every method on the
generated teams of tests/test_signals_large.py, positions at N = 2000 (the NLP at 40, its
largest team), sphere at 1000, attitudes at 100: ``trajopt solve FILE --method M
--time-limit L --out DIR --json`` (the command's wall, the planner's ``solve_wall_s``,
what came after it: loading, judging, saving), and SIGINT sent in the long part of each
(the test's marker: a few steps in, or 1 s into an NLP's program construction), the
latency from the signal to the exit. A run still going after ``--cap`` seconds is killed
and reported so.
"""

from __future__ import annotations

import argparse
import math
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


#: Issue 28's goals: ``--time-limit T`` ends the command by T + max(LIMIT_SLACK_S,
#: LIMIT_SLACK_SHARE T); a Ctrl-C within SIGINT_GOAL_S, seconds.
LIMIT_SLACK_S = 2.0
LIMIT_SLACK_SHARE = 0.05
SIGINT_GOAL_S = 1.0
#: Team size of the positions cases of ``--large`` (the test's 1000 scaled up).
LARGE_N = 2000


def _large_case(tmp: Path, problem: str) -> str:
    from test_signals_large import PROBLEMS

    text = PROBLEMS[problem]
    if problem == "positions_1000":
        text = text.replace("n = 1000", f"n = {LARGE_N}").replace("_1000", f"_{LARGE_N}")
    path = tmp / f"{problem}.toml"
    path.write_text(text)
    return str(path)


def _run_large(tmp: Path, problem: str, method: str, hook: str, delay: float,
               limit: float | None, cap: float) -> dict:
    """One child run: with ``limit`` a --time-limit run, else SIGINT at the marker."""
    import json
    import os
    import signal
    import subprocess
    import time

    from test_signals_large import CHILD

    out = tmp / f"out-{problem}-{method}-{limit}"
    args = ["solve", _large_case(tmp, problem), "--method", method, "--out", str(out),
            "--json"] + ([] if limit is None else ["--time-limit", f"{limit:g}"])
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-c", CHILD, hook,
                             "1" if hook == "start" else "3", *args], cwd=tmp,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    row: dict = {}
    if limit is None:
        assert proc.stderr is not None
        while True:
            line = proc.stderr.readline()
            if not line or "MARKER" in line:
                break
        time.sleep(delay)
        ts = time.monotonic()
        proc.send_signal(signal.SIGINT)
    try:
        stdout, _ = proc.communicate(timeout=cap)
        row["wall"] = time.monotonic() - t0
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, _ = proc.communicate()
        row["wall"] = None
    row["code"] = proc.returncode
    if limit is None:
        row["latency"] = None if row["wall"] is None else time.monotonic() - ts
    else:
        try:
            row["summary"] = json.loads(stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            row["summary"] = {}
    return row


def large(limit: float, cap: float) -> str:
    import tempfile

    from test_signals_large import CASES

    rows = [f"| team | method | exit | wall s (limit {limit:g} s) | planner s | "
            "after the planner s | steps | SIGINT: exit | latency s |",
            "|---|---|---|---|---|---|---|---|---|"]
    walls: list[float] = []
    latencies: list[float] = []
    for problem, method, hook, delay in CASES:
        with tempfile.TemporaryDirectory() as d:
            lim = _run_large(Path(d), problem, method, hook, delay, limit, cap)
            sig = _run_large(Path(d), problem, method, hook, delay, None, cap)
        s = lim["summary"]
        team = problem.replace("_1000", f"_{LARGE_N}") if problem == "positions_1000" \
            else problem
        wall = f"{lim['wall']:.1f}" if lim["wall"] is not None else f"killed at {cap:g}"
        solve = s.get("solve_wall_s")
        after = (f"{lim['wall'] - solve:.1f}" if lim["wall"] is not None and solve is not None
                 else "-")
        lat = f"{sig['latency']:.2f}" if sig["latency"] is not None else f"> {cap:g}"
        rows.append(f"| {team} | {method} | {lim['code']} ({s.get('status', '-')}) | {wall} | "
                    f"{solve if solve is None else f'{solve:.1f}'} | {after} | "
                    f"{s.get('steps', '-')} | {sig['code']} | {lat} |")
        print(rows[-1], flush=True)
        walls.append(math.inf if lim["wall"] is None else lim["wall"])
        latencies.append(math.inf if sig["latency"] is None else sig["latency"])
    goal = limit + max(LIMIT_SLACK_S, LIMIT_SLACK_SHARE * limit)
    late = sum(w > goal for w in walls)
    slow = sum(t > SIGINT_GOAL_S for t in latencies)
    rows.append(f"\nGoals (issue 28): the whole command ends by the limit + max("
                f"{LIMIT_SLACK_S:g} s, {LIMIT_SLACK_SHARE:.0%}) = {goal:g} s: "
                f"{'met' if not late else 'missed'} (latest {max(walls):.1f} s, {late} of "
                f"{len(walls)} later); Ctrl-C ends it within {SIGINT_GOAL_S:g} s: "
                f"{'met' if not slow else 'missed'} (slowest {max(latencies):.2f} s, {slow} "
                f"of {len(latencies)} slower).")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--limit", type=float, default=None)
    ap.add_argument("--large", action="store_true", help="issue 28's large teams")
    ap.add_argument("--cap", type=float, default=240.0)
    a = ap.parse_args()
    import os

    if a.large:
        limit = 10.0 if a.limit is None else a.limit
        start = os.getloadavg()[0]
        table = large(limit, a.cap)
        body = f"""
Every method on generated teams (tests/test_signals_large.py's problems, positions at
N = {LARGE_N}: `random_swap` 2D, r* = 0.09 m, E = 0.01 m, starts 3 r* apart; the positions
NLP at 40, its largest team; sphere `airspace` at 1000 with 250 steps; attitudes `ring_team`
at 100). Time limit: `trajopt solve FILE --method M --time-limit {limit:g} --out DIR --json`;
"wall" is the whole command (start-up, loading, planner, judge, save), "planner" its
`solve_wall_s`, "after the planner" the rest (start-up and loading, 1-4 s, the judge and
the save). `trajopt solve` counts the limit from its process's start and its planner
stops at 90 % of it (trajopt/core/deadline.py `FINISH_SHARE`: the rest is for judging and
saving the kept states; the judges bound only the pairs that can come near). SIGINT:
sent at the test's marker (3 steps in, or 1 s into an NLP's program construction);
latency from the signal to the exit. A run not ended after {a.cap:g} s is killed.
1-minute load average {start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end,
on 2 shared cores. `python benchmarks/interrupts.py --large --limit {limit:g}`.

{table}
"""
        write_section("interrupts_large", "Ctrl-C and time limits at N = 2000 (issue 28)",
                      body)
        return
    a.limit = 1.0 if a.limit is None else a.limit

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
