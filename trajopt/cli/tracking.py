"""The ``trajopt track FILE`` subcommand: plan, retime with toppra and fly the PID tracker.

``FILE`` is a tracking problem (``family = "tracking"``), or a positions problem, whose plan
is then flown with the default limits and gains and no disturbances
(:func:`trajopt.families.tracking.from_positions`). Exit codes as for ``trajopt solve``.
"""

from __future__ import annotations

import argparse

from trajopt import api
from trajopt.cli import add_time_limit, finish_run, live_hook_of
from trajopt.cli.outputs import check_outputs
from trajopt.core.errors import ProblemError
from trajopt.families.tracking import as_tracking
from trajopt.io.loader import load
from trajopt.models.problem import Problem


def tracking_problem(path: str) -> Problem:
    """The tracking problem of ``path``: a tracking file as is, a positions file wrapped."""
    return as_tracking(load(path))


def cmd_track(args: argparse.Namespace) -> int:
    """Run ``trajopt track``."""
    p = tracking_problem(args.file)
    check_outputs(args)
    try:
        r = api.solve(p, "pid", progress=True,
                      on_step=live_hook_of(args, p), time_limit=args.time_limit,
                      **({"seed": args.seed} if args.seed is not None else {}))
    except ProblemError as e:  # e.g. --seed out of range: name the file given
        if e.field == "method.pid.seed":
            e = ProblemError(e.message, file=args.file, field="--seed", fix=e.fix)
        raise e.located(p.source or args.file) from None
    return finish_run(r, args)


def add_subcommand(subparsers: argparse._SubParsersAction) -> None:
    """Add ``track`` to the ``trajopt`` command's subparsers."""
    s = subparsers.add_parser("track", help="plan, retime (toppra) and fly a PID tracker",
                              description=__doc__.split("\n")[0])
    s.add_argument("file", help="tracking or positions problem file, or a bundled name")
    s.add_argument("--out", help="folder to save the result in (summary.json, "
                   "trajectory.npz with x_ref, u, ...)")
    s.add_argument("--json", action="store_true", help="print JSON on stdout only")
    s.add_argument("--seed", type=int, help="override the file's [sim] seed")
    s.add_argument("--record", metavar="FILE.rrd", help="write a Rerun recording")
    s.add_argument("--stream", action="store_true",
                   help="stream the recording to a running Rerun viewer")
    add_time_limit(s, "planning and flying")
    s.set_defaults(func=cmd_track)
