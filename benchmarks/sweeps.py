"""Benchmark: a bundled sweep serially, on a local Dask cluster of two workers and on a
scheduler started separately (``dask scheduler`` + ``dask worker --nworkers 2``): runs per
minute, and whether the three give the same table (issue 13).

The sweep is ``sweeps/crowds.toml``, whole (``--max-n 300``: about half an hour serially on
2 cores) or cut to its teams of at most ``--max-n`` vehicles. Each pass starts from an empty
sweep folder, or resumes in ``--keep DIR/<pass>``; the local cluster's start-up is inside its
wall time (what ``trajopt sweep`` costs a user), the separate scheduler's is not (it runs
already).

Writes the ``sweeps`` section of docs/BENCHMARKS.md.
Run from the repository root: ``python benchmarks/sweeps.py [--max-n 11]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import markdown_table, write_section  # noqa: E402

from trajopt.sweep import is_rejected, load_sweep, read_table, run_sweep, same_table, status_counts


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _scheduler(log: Path) -> tuple[str, list[subprocess.Popen]]:
    """``dask scheduler`` and ``dask worker --nworkers 2`` on 127.0.0.1, with the sweep's
    scheduler settings (trajopt.sweep.SCHEDULER_CONFIG) in the environment."""
    from distributed import Client

    dask = str(Path(sys.executable).with_name("dask"))
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="1",
               DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION="1.0")
    out = open(log, "w")  # noqa: SIM115
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=env, stdout=out,
                              stderr=subprocess.STDOUT),
             subprocess.Popen([dask, "worker", addr, "--nworkers", "2", "--nthreads", "1",
                               "--host", "127.0.0.1", "--no-dashboard"], env=env,
                              stdout=out, stderr=subprocess.STDOUT)]
    with Client(addr, timeout=120) as c:
        c.wait_for_workers(2, timeout=120)
    return addr, procs


def _commit() -> str:
    """The repository's commit (short hash), or "unknown" outside a git checkout."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True, cwd=Path(__file__).parent
                              ).stdout.strip() or "unknown"
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max-n", type=int, default=11,
                    help="largest team of the sweep kept (300: all)")
    ap.add_argument("--sweep", default="crowds", help="bundled sweep or sweep file")
    ap.add_argument("--keep", type=Path, default=None,
                    help="write the three passes' sweep folders here and keep them (a pass "
                         "interrupted and restarted resumes: its wall time then covers only "
                         "the runs of the last start); default: a temporary folder")
    args = ap.parse_args()
    full = load_sweep(args.sweep)
    runs = [r for r in full.runs if (r.overrides.get("generate.n") or 0) <= args.max_n]
    sweep = dataclasses.replace(full, runs=runs)
    load1 = os.getloadavg()[0]
    tmp = args.keep or Path(tempfile.mkdtemp(prefix="trajopt-bench-sweeps-"))
    tmp.mkdir(parents=True, exist_ok=True)
    passes = {}   # name: (wall s, sweep folder, runs executed by this start)
    try:
        t0 = time.perf_counter()
        done = run_sweep(sweep, tmp / "serial", serial=True)
        passes["serial (this process)"] = (time.perf_counter() - t0, tmp / "serial",
                                           done.executed)
        t0 = time.perf_counter()
        done = run_sweep(sweep, tmp / "local", workers=2)
        passes["LocalCluster, 2 workers"] = (time.perf_counter() - t0, tmp / "local",
                                             done.executed)
        addr, procs = _scheduler(tmp / "dask.log")
        try:
            t0 = time.perf_counter()
            done = run_sweep(sweep, tmp / "external", scheduler=addr)
            passes["dask scheduler + 2 workers"] = (time.perf_counter() - t0,
                                                    tmp / "external", done.executed)
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
        load2 = os.getloadavg()[0]
        ref = read_table(tmp / "serial")
        rows = []
        for name, (wall, folder, ran) in passes.items():
            table = read_table(folder)
            diffs = same_table(ref, table)
            rows.append([name, len(table), ran, f"{wall:.1f}",
                         f"{60 * ran / wall:.2f}" if ran else "-",
                         "yes" if not diffs else f"no ({len(diffs)} differences)"])
            if diffs:
                print(name, diffs[:5], file=sys.stderr)
        counts = ", ".join(f"{n} {s}" for s, n in sorted(status_counts(ref).items()))
        seeds = len({r.seed for r in runs if r.seed is not None})
        rejected = sum(is_rejected(r) for r in ref)
        cut = (f"cut to its teams of N <= {args.max_n} ({len(runs)} of its {len(full.runs)} runs"
               if len(runs) < len(full.runs) else f"whole ({len(runs)} runs")
        resumed = [name for name, (_, _, ran) in passes.items() if ran < len(runs)]
        fresh = ("Each pass started from an empty sweep folder" if not resumed else
                 "Passes resumed into kept folders (`--keep`): " + ", ".join(resumed)
                 + "; their wall time covers only the runs executed by the last start")
        by_method = {m: status_counts(r for r in ref if r["method"] == m)
                     for m in {r["method"] for r in ref}}
        statuses = sorted({s for m in by_method.values() for s in m})
        method_rows = [[m, *(by_method[m].get(s, 0) for s in statuses)]
                       for m in sorted(by_method)]
        body = (
            f"`python benchmarks/sweeps.py --max-n {args.max_n}`: `sweeps/{args.sweep}.toml` "
            f"{cut}: antipodal and random swaps, 2D and 3D, every positions method, "
            f"{seeds} seed{'s' if seeds != 1 else ''}, run at commit "
            f"{_commit()}; statuses {counts}; {rejected} of the errors are runs a method "
            f"declined without solving, `rejected: ...`). {fresh}; the local cluster's "
            "start-up (two worker "
            "processes importing trajopt) is inside its wall time, the separately started "
            "scheduler's is not. \"Same table\": every column but `solve_wall_s` equal "
            "(floats to 1e-9 relative) to the serial pass's.\n\n"
            + markdown_table(["execution", "runs in the table", "runs executed by the timed "
                              "start", "wall s", "runs / minute", "same table as serial"],
                             rows)
            + "\n\nStatuses per method (serial pass):\n\n"
            + markdown_table(["method", *statuses], method_rows)
            + (f"\n\nThe machine was shared with other work: load average {load1:.1f} at the "
               f"start and {load2:.1f} at the end on its 2 cores, so these timings are "
               "pessimistic, and the cluster's two workers compete with that load."
               if max(load1, load2) > 2.0 else
               f"\n\nLoad average {load1:.1f} at the start and {load2:.1f} at the end on "
               "its 2 cores (a quiet machine: the passes themselves are the load)."))
        whole = len(runs) == len(full.runs)
        write_section("sweeps" if whole else f"sweeps_max_n_{args.max_n}",
                      "Sweeps on Dask: serial against 2 workers (issue 13)"
                      + ("" if whole else f", N <= {args.max_n}"), body)
        print(body)
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
