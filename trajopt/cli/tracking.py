"""The ``trajopt track FILE`` subcommand: plan, retime with toppra and fly the PID tracker.

``FILE`` is a tracking problem (``family = "tracking"``), or a positions problem, whose plan
is then flown with the default limits and gains and no disturbances
(:func:`trajopt.families.tracking.from_positions`). ``--sim mujoco`` flies quadrotor rigid
bodies in the MuJoCo physics engine instead of the double integrator (``--airframe``
picks the quadrotor); it also takes an attitudes problem, whose plan (``--method``, default
the family's) has its torques applied to free rigid bodies
(:func:`trajopt.tracking.mujoco_bodies.fly_plan`). Exit codes as for ``trajopt solve``.
"""

from __future__ import annotations

import argparse

from trajopt import api
from trajopt.cli import add_time_limit, finish_run, live_hook_of, register_subcommand
from trajopt.cli.outputs import check_outputs, print_outputs
from trajopt.core.errors import ProblemError
from trajopt.families.tracking import ENGINES, as_tracking
from trajopt.io.loader import load
from trajopt.metrics import evaluate
from trajopt.models.problem import Problem
from trajopt.tracking.airframes import AIRFRAMES

#: Families whose plans ``trajopt track --sim mujoco`` flies as free rigid bodies.
BODY_FAMILIES = ("attitudes",)
#: Options of ``trajopt track`` handed to the ``pid`` method, with the name of each.
_PID_OPTIONS = {"seed": "--seed", "sim": "--sim", "airframe": "--airframe"}


def tracking_problem(path: str) -> Problem:
    """The tracking problem of ``path``: a tracking file as is, a positions file wrapped."""
    return as_tracking(load(path))


def cmd_track(args: argparse.Namespace) -> int:
    """Run ``trajopt track``."""
    loaded = load(args.file)
    if loaded.family in BODY_FAMILIES:
        return _track_bodies(loaded, args)
    if args.method:
        raise ProblemError("--method picks the attitude planner of an attitudes file",
                           file=args.file, field="--method",
                           fix="leave it out: a tracking file names its plan in [plan]")
    p = as_tracking(loaded)
    check_outputs(args)
    given = {k: getattr(args, k) for k in _PID_OPTIONS if getattr(args, k) is not None}
    try:
        r = api.solve(p, "pid", progress=True,
                      on_step=live_hook_of(args, p), time_limit=args.time_limit, **given)
    except ProblemError as e:  # e.g. --seed out of range: name the file given
        flag = _PID_OPTIONS.get((e.field or "").removeprefix("method.pid."))
        if flag:
            e = ProblemError(e.message, file=args.file, field=flag, fix=e.fix)
        raise e.located(p.source or args.file) from None
    return finish_run(r, args)


def _track_bodies(p: Problem, args: argparse.Namespace) -> int:
    """``trajopt track`` of an attitudes file: plan, then fly the torques in MuJoCo."""
    if args.sim != "mujoco":
        raise ProblemError(f"is a '{p.family}' problem: its plan is flown only on free rigid "
                           "bodies in MuJoCo", file=p.source or args.file, field="--sim",
                           fix="add --sim mujoco (pip install -e '.[sim]')")
    for flag in ("seed", "airframe"):
        if getattr(args, flag) is not None:
            raise ProblemError(f"--{flag} applies to quadrotor flights only",
                               file=p.source or args.file, field=f"--{flag}",
                               fix=f"leave --{flag} out for an attitudes file")
    from trajopt.tracking.mujoco_bodies import fly_plan
    from trajopt.tracking.mujoco_sim import require

    require("--sim")
    check_outputs(args)
    plan = api.solve(p, args.method, progress=True, on_step=live_hook_of(args, p),
                     time_limit=args.time_limit)
    r = fly_plan(plan)
    evaluate(r)
    if args.record or args.stream:  # the plan beside the flight: entities <m>/, <m>-mujoco/
        from trajopt import record

        record.record_results([plan, r], path=args.record, stream=args.stream)
        code = finish_run(r, argparse.Namespace(**{**vars(args), "record": None,
                                                   "stream": False, "out": args.out}))
        print_outputs(argparse.Namespace(**{**vars(args), "out": None}))  # the recording
        return code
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
    s.add_argument("--sim", choices=ENGINES, help="what flies the plan (default: the file's "
                   "[sim] engine, else double_integrator); mujoco needs the [sim] extra")
    s.add_argument("--airframe", choices=tuple(AIRFRAMES),
                   help="the quadrotor of a mujoco flight (default: the file's [sim] airframe)")
    s.add_argument("--method", help="attitudes files only: the planner whose torques are "
                   "flown (default: the family's)")
    s.add_argument("--record", metavar="FILE.rrd", help="write a Rerun recording")
    s.add_argument("--stream", action="store_true",
                   help="stream the recording to a running Rerun viewer")
    add_time_limit(s, "planning and flying")
    s.set_defaults(func=cmd_track)


SUBCOMMAND = register_subcommand("track", add_subcommand, priority=10)
