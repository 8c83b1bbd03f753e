"""Fuzzed problem files through ``check``, ``solve`` and ``compare`` under a time and memory
cap (issue 28.6); writes the "fuzz" section of docs/BENCHMARKS.md.

Every mutant of tests/fuzz_problems.py (grammar-aware mutations of the bundled problems)
goes through ``trajopt check``; a mutant that check accepts is solved (``--time-limit``,
``--out``; a fifth of them into an existing folder holding a user's file, a third with
another method of the family), and every tenth accepted one is compared on two methods.
Each run is a child of a clean fork server under ``RLIMIT_AS`` (3 GB beyond the server,
``TRAJOPT_MAX_MEMORY_GB=1``) and a timeout (the time limit + 90 s), judged by
``fuzz_problems.judge_run``: internal errors (exit 3, a traceback), hangs, over-limit runs
(out of memory under the cap), lost files and results judged ``reached`` whose
trajectory holds NaN or inf. Runs that end later than T + max(2 s, 5 %) after their time
limit T (the fork start-up is about 0.1 s) are counted too, as "late".

    python benchmarks/fuzz.py [--runs 2000] [--seed 0] [--time-limit 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from _report import markdown_table, write_section  # noqa: E402
from fuzz_problems import (  # noqa: E402
    RUN_TIME_LIMIT_S,
    VERDICTS,
    CappedRunner,
    Run,
    drive,
)

#: default number of runs (check + solve + compare)
DEFAULT_RUNS = 2000
#: a run is late after T + max(LATE_MIN_S, LATE_SHARE * T)
LATE_MIN_S, LATE_SHARE = 2.0, 0.05
#: findings listed in the section (the counts hold them all)
LISTED = 25


def fuzz(runs: int, seed: int, time_limit: float, workdir: Path) -> tuple[list[Run], float]:
    """``runs`` capped runs from mutants of ``seed`` (``fuzz_problems.drive``); returns
    them and the wall time."""
    t0 = time.perf_counter()
    with CappedRunner(workdir) as runner:
        done = drive(runner, runs, seed, time_limit_s=time_limit, on_run=_progress)
    return done, time.perf_counter() - t0


def _progress(done: list[Run]) -> None:
    r = done[-1]
    if r.verdict != "ok" or len(done) % 50 == 0:
        print(f"[{len(done)}] {r.command} {r.verdict} rc={r.rc} {r.wall_s:.1f}s {r.label}"
              + (f" | {r.detail[:300]}" if r.detail else ""), flush=True)


def late(r: Run) -> bool:
    """Whether a solve or compare ended later than its time limit allows (per method)."""
    if r.time_limit_s is None or r.rc is None:
        return False
    budget = r.n_methods * r.time_limit_s
    return r.wall_s > budget + max(LATE_MIN_S, LATE_SHARE * budget)


def report(done: list[Run], seed: int, time_limit: float, wall: float) -> str:
    """The Markdown of the section."""
    commands = ("check", "solve", "compare")
    rows = []
    for c in commands:
        rs = [r for r in done if r.command == c]
        v = Counter(r.verdict for r in rs)
        codes = Counter(r.rc for r in rs)
        rows.append([c, len(rs), codes.get(0, 0), codes.get(1, 0), codes.get(2, 0)]
                    + [v.get(k, 0) for k in VERDICTS[1:]] + [sum(late(r) for r in rs)])
    total = [sum(row[i] for row in rows) for i in range(1, len(rows[0]))]
    rows.append(["**all**", *total])
    headers = ["command", "runs", "exit 0", "exit 1", "exit 2", "internal errors", "hangs",
               "over-limit", "lost files", "non-finite reached", "late"]
    body = [f"{len(done)} runs (`python benchmarks/fuzz.py --runs {len(done)} --seed {seed} "
            f"--time-limit {time_limit:g}`, {wall / 60:.1f} min): every mutant through "
            "`check`, each accepted one through `solve`, every tenth accepted one through "
            "`compare` on two methods; each run under a 3 GB address-space cap and a "
            f"timeout of its time limit + 90 s. 'late': a solve or compare that ended more "
            f"than max({LATE_MIN_S:g} s, {LATE_SHARE:.0%}) after its {time_limit:g} s "
            "limit (start-up and judging included; reported, not a failure here).", "",
            markdown_table(headers, rows)]
    bad = [r for r in done if r.verdict != "ok"]
    if bad:
        body += ["", "Findings (replay one with `python tests/fuzz_problems.py N SEED`, N its "
                 "number):", ""]
        body += [f"- {r.command} {r.verdict}: `{r.label[:160]}`: {r.detail[:200]}"
                 for r in bad[:LISTED]]
    slow = sorted((r for r in done if late(r)), key=lambda r: -r.wall_s)[:5]
    if slow:
        body += ["", "Latest ends (time limit + overshoot):", ""]
        body += [f"- {r.command} {r.wall_s:.1f} s: `{r.label[:160]}`" for r in slow]
    return "\n".join(body)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=DEFAULT_RUNS)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=RUN_TIME_LIMIT_S)
    ap.add_argument("--no-write", action="store_true", help="print, do not write the doc")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="trajopt-fuzz-") as d:
        done, wall = fuzz(a.runs, a.seed, a.time_limit, Path(d))
    md = report(done, a.seed, a.time_limit, wall)
    print(md)
    if not a.no_write:
        write_section("fuzz", "Fuzzed inputs under a time and memory cap (issue 28)", md)


if __name__ == "__main__":
    main()
