"""``trajopt sweep SWEEP.toml`` and ``trajopt report SWEEP_DIR`` (docs/sweeps.md).

``sweep`` exits with 0 when every run of the sweep is recorded (whatever their statuses:
they are the sweep's data; the counts are printed), 2 for a bad sweep file, 130 when
interrupted (the runs finished so far are kept, and a rerun skips them).
"""

from __future__ import annotations

import argparse
import sys
import webbrowser
from pathlib import Path

from trajopt.cli import int_arg, register_subcommand, time_limit_arg
from trajopt.core.errors import ProblemError


def open_page(page: Path) -> bool:
    """Open the page ``page`` in a browser; where none opens (no browser here, no
    display), say where it is instead. True when a browser took it."""
    uri = page.resolve().as_uri()
    try:
        opened = webbrowser.open(uri)
    except webbrowser.Error:
        opened = False
    if opened:
        print(f"opened {uri} in a browser", file=sys.stderr)
    else:
        print(f"no browser opens here: open {uri} in one (the file {page.resolve()}; "
              f"from another machine, copy the folder {page.parent} or serve it with "
              f"`python -m http.server -d {page.parent}`)", file=sys.stderr)
    return opened


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run a sweep file into its folder and print the counts by status."""
    from trajopt.sweep import check_sweep_folder, load_sweep, run_sweep, status_counts

    if args.serial and (args.scheduler or args.workers):
        flag = "--scheduler" if args.scheduler else "--workers"
        raise ProblemError(f"{flag} is for a Dask sweep, and --serial runs here without "
                           "Dask", file=args.file, field=flag,
                           fix=f"leave out --serial or {flag}")
    sweep = load_sweep(args.file)
    out = Path(args.out or f"sweep_{sweep.name}")
    check_sweep_folder(sweep, out, "--out")
    where = ("serially" if args.serial else f"on {args.scheduler or sweep.scheduler}"
             if (args.scheduler or sweep.scheduler) else "on a local Dask cluster")
    print(f"sweep {sweep.name}: {len(sweep.runs)} runs {where}, into {out}/",
          file=sys.stderr)
    done = run_sweep(sweep, out, scheduler=args.scheduler, workers=args.workers,
                     serial=args.serial, time_limit_s=args.time_limit,
                     retry_errors=args.retry_errors, progress=True)
    counts = ", ".join(f"{n} {s}" for s, n in sorted(status_counts(done.rows).items()))
    print(f"{len(done.rows)} runs ({done.executed} run now, {done.skipped} already done): "
          f"{counts}")
    print(f"table: {done.table} (and results.csv)")
    if args.report or args.open:
        from trajopt.sweep.report import write_report

        page = write_report(out)
        print(f"report: {page}")
        if args.open:
            open_page(page)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """Write the report page of a sweep folder."""
    from trajopt.sweep.report import write_report

    page = write_report(Path(args.dir))
    print(f"report: {page}")
    if args.open:
        open_page(page)
    return 0


def add_subcommand(sub: argparse._SubParsersAction) -> None:
    """Add ``trajopt sweep`` and ``trajopt report`` (:data:`SUBCOMMAND`)."""
    s = sub.add_parser("sweep", help="run a sweep: problems x methods x options x seeds, "
                       "on Dask")
    s.add_argument("file", help="sweep file (TOML), or a bundled sweep's name (crowds, ...)")
    s.add_argument("--out", help="sweep folder (default: sweep_NAME); rerunning into it "
                   "skips the runs already done")
    s.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="an existing Dask scheduler (default: the file's, else a local "
                   "cluster)")
    s.add_argument("--workers", type=int_arg(1, what="number of workers"),
                   help="workers of the local cluster (default: the number of cores)")
    s.add_argument("--serial", action="store_true", help="run here, one run after another, "
                   "without Dask")
    s.add_argument("--time-limit", type=time_limit_arg, metavar="SECONDS",
                   help="per-run time limit in seconds (default: the file's time_limit_s)")
    s.add_argument("--retry-errors", action="store_true",
                   help="rerun the runs recorded as error")
    s.add_argument("--report", action="store_true", help="write the report page after")
    s.add_argument("--open", action="store_true", help="write the report and open it in a "
                   "browser")
    s.set_defaults(func=cmd_sweep)
    s = sub.add_parser("report", help="write the HTML report of a sweep folder")
    s.add_argument("dir", help="the sweep folder (trajopt sweep --out)")
    s.add_argument("--open", action="store_true", help="open it in a browser")
    s.set_defaults(func=cmd_report)


SUBCOMMAND = register_subcommand("sweep", add_subcommand, priority=30)  # sweep and report
