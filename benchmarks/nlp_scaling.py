"""Benchmark: cost of the positions NLP as the team grows (issue 27, deliverables 1 and 5).

Times the ``nlp`` method (candidate pairs above ``ALL_PAIRS_MAX`` vehicles, warm start
from ``scp``) beside ``scp`` and ``relax`` on the crowd cases of benchmarks/crowds.py
(antipodal and random swaps at 3 r* spacing, r* = 0.09 m, E = 0.01 m, 1 m/s), at
N = 10, 30, 100, 300, and prints the growth exponent k of wall time and of memory against N
(least squares on log wall ~ k log N over the runs that finished; memory = the run's
peak resident set above the forked child's start, MB). Each run is one forked child
process (solver libraries imported before the fork) limited to ``--limit`` seconds of
solve (default 600; a run over it is ``timeout`` and the method is skipped on the larger
N of that case). Every run is judged by trajopt.metrics (continuous segments): status,
entries into the safety radii r* + E, path ratio.

Writes the ``nlp_scaling`` section of docs/BENCHMARKS.md. From the repository root (not
niced: it measures speed): ``python benchmarks/nlp_scaling.py [--n 10 30 100 300]
[--cases antipodal_2d antipodal_3d random_2d random_3d] [--methods nlp scp relax]
[--limit 600] [--no-write]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, write_section  # noqa: E402
from crowds import case_problem, preload  # noqa: E402

from trajopt.core.errors import ProblemError  # noqa: E402
from trajopt.core.progress import Progress  # noqa: E402
from trajopt.metrics import evaluate  # noqa: E402
from trajopt.planners import get, resolve_options  # noqa: E402
from trajopt.planners.positions_nlp import ALL_PAIRS_MAX  # noqa: E402

SIZES = (10, 30, 100, 300)
CASES = ("antipodal_2d", "antipodal_3d", "random_2d", "random_3d")
METHODS = ("nlp", "scp", "relax")
#: Issue 27's goals for the NLP: wall (s) per N, path ratio no worse than scp's.
WALL_GOAL = {100: 60.0, 300: 600.0}
#: Plans that are the NLP's own (``stats["plan"]``); ``warm start`` is scp's plan returned
#: unchanged, so its path ratio says nothing of the NLP
OWN_PLANS = ("nlp", "best feasible iterate")
#: Kilobytes per megabyte (ru_maxrss is in kB on Linux).
KB_PER_MB = 1024.0


def _child(conn: Any, label: str, n: int, method: str) -> None:
    """Solve one case; send ('summary', fields) or ('rejected' | 'error', message)."""
    try:
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        p = case_problem(label, n)
        m = get("positions", method)
        r = m.run(p, resolve_options(p, m, None), Progress(enabled=False))
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        s = dict(evaluate(r))
        s["memory_mb"] = max(rss - rss0, 0) / KB_PER_MB
        for key in ("plan", "warm_start", "warm_start_s", "build_s", "ipopt_s",
                    "iterations", "active_rounds", "pair_rows", "n_variables"):
            s[key] = r.stats.get(key)
        conn.send(("summary", s))
    except ProblemError as e:
        conn.send(("rejected", str(e)))
    except Exception as e:  # noqa: BLE001 - reported as the run's status
        conn.send(("error", f"{type(e).__name__}: {e}"))
    finally:
        conn.close()


def run_one(label: str, n: int, method: str, limit: float) -> dict[str, Any]:
    """One run in a forked child, killed after ``limit`` seconds (plus the metrics')."""
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, label, n, method), daemon=True)
    t0 = time.perf_counter()
    proc.start()
    child.close()
    out: dict[str, Any] = {"status": "timeout", "message": f"no answer in {limit:g} s"}
    try:
        if parent.poll(limit):
            kind, value = parent.recv()
            out = value if kind == "summary" else {"status": kind, "message": value}
    except EOFError:
        out = {"status": "error", "message": "the run's process died"}
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join()
    out["elapsed_s"] = time.perf_counter() - t0
    return out


def exponent(ns: list[int], values: list[float]) -> float | None:
    """Least-squares slope of log value against log N (None with fewer than 2 points)."""
    pts = [(n, v) for n, v in zip(ns, values, strict=True) if v is not None and v > 0]
    if len(pts) < 2:
        return None
    x, y = np.log([q[0] for q in pts]), np.log([q[1] for q in pts])
    return float(np.polyfit(x, y, 1)[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--cases", nargs="+", default=list(CASES[:2]), choices=CASES)
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--limit", type=float, default=600.0)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    loaded = preload()
    t0 = time.perf_counter()
    import os

    load0 = os.getloadavg()[0]
    rows, results = [], {}
    for label in a.cases:
        for method in a.methods:
            skip = None
            for n in sorted(a.n):
                s = ({"status": f"skipped ({skip})"} if skip else
                     run_one(label, n, method, a.limit))
                if s["status"] == "timeout":
                    skip = f"timeout at N = {n}"
                results[(label, n, method)] = s
                wall = s.get("solve_wall_s")
                rows.append([label.replace("_", " "), n, method, s["status"],
                             s.get("min_safety_clearance"), s.get("path_ratio"), wall,
                             s.get("memory_mb"), s.get("plan") or "",
                             s.get("iterations"), s.get("pair_rows")])
                print(*rows[-1], flush=True)
    load1 = os.getloadavg()[0]
    exps = []
    for label in a.cases:
        for method in a.methods:
            done = [n for n in sorted(a.n) if results[(label, n, method)].get(
                "solve_wall_s") is not None and (method != "nlp" or n > ALL_PAIRS_MAX)]
            get_ = [results[(label, n, method)] for n in done]
            exps.append([label.replace("_", " "), method,
                         exponent(done, [s["solve_wall_s"] for s in get_]),
                         exponent(done, [s.get("memory_mb") for s in get_]),
                         ", ".join(map(str, done)) or "-"])
    goals = []
    for label in a.cases:
        for n, bound in WALL_GOAL.items():
            s, scp = results.get((label, n, "nlp")), results.get((label, n, "scp"))
            if s is None:
                continue
            ok = s["status"] == "reached" and (s.get("min_safety_clearance") or -1) >= 0
            own = s.get("plan") in OWN_PLANS  # else the scp plan came back unchanged
            why = f"missed (plan: {s.get('plan')})"
            wall = s.get("solve_wall_s")
            ratio, sr = s.get("path_ratio"), (scp or {}).get("path_ratio")
            goals.append([label.replace("_", " "), n,
                          f"{wall:.3g} <= {bound:g}: " + ("met" if ok and wall <= bound
                                                           else "missed")
                          if wall is not None else f"missed ({s['status']})",
                          "met" if ok else f"missed ({s['status']})",
                          (f"{ratio:.4g} vs {sr:.4g}: " + ("met" if ratio <= sr else
                                                           "missed"))
                          if ok and own and ratio is not None and sr is not None else
                          why if ok else "-"])
    head = ["case", "N", "method", "status", "min safety clearance (m)", "path ratio",
            "wall (s)", "memory (MB)", "plan", "iterations", "pair rows"]
    body = f"""
Issue 27: the positions NLP as the team grows, beside `scp` and `relax`, on the crowd
cases of benchmarks/crowds.py (`radius = 0.09, safety = 0.01, spacing_radii = 3,
speed = 1.0, max_step = 0.045`; antipodal swaps from the exact symmetric start, random
swaps seed 0), every method with its default options (the NLP: candidate pairs above 16
vehicles, warm start `scp`, Ipopt + MUMPS, a 40 s Ipopt budget per program). Judged by
trajopt.metrics on the continuous segments: min safety clearance = the smallest
clearance beyond r* + E (negative = an entry). Memory = the run's peak resident set above
its forked child's start. Plan (nlp): `nlp` (Ipopt converged), `best feasible iterate`
(Ipopt's best iterate within every constraint when its budget ran out), `warm start`
(no feasible iterate: the scp plan is returned). Each run in a forked child limited to
{a.limit:g} s (solver libraries {", ".join(loaded)} imported before); `timeout` skips the
method on larger N. Whole benchmark {time.perf_counter() - t0:.0f} s; 1-minute load
average {load0:.1f} at the start, {load1:.1f} at the end (2 cores: above 2, other work
shared the machine and the walls are pessimistic).

{markdown_table(head, rows)}

Growth exponents k (wall ~ N^k, memory ~ N^k; least squares over the N that finished;
for the NLP only the candidate-pair program, N > {ALL_PAIRS_MAX}: a smaller team's program
holds every pair, a different program). MUMPS ran single-threaded (`OMP_NUM_THREADS=1`
in the environment: on this shared 2-core machine its threads halved nothing and doubled
the system time).

{markdown_table(["case", "method", "wall exponent", "memory exponent", "N fitted"], exps)}

Issue 27's goals for the NLP (wall at N = 100 <= 60 s and N = 300 <= 600 s, no entry
into r* + E, path ratio no worse than scp's on the same case; the path ratio counts only
for the NLP's own plan, not for scp's plan returned as the `warm start`):

{markdown_table(["case", "N", "wall", "safety radii kept", "path ratio vs scp"], goals)}
"""
    print(body)
    if not a.no_write:
        write_section("nlp_scaling", "The positions NLP as the team grows (issue 27)", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
