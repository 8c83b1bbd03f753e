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
from trajopt.api import Problem
from trajopt.cli import add_time_limit, finish_run, live_hook_of, register_subcommand
from trajopt.cli.outputs import check_outputs, print_outputs


def flag(name: str, value: str | None = None) -> str:
    """An argument of :func:`trajopt.api.track` as this command spells it (``--sim``,
    ``--sim mujoco``), in the errors of :func:`trajopt.api.check_track`."""
    return f"--{name}" if value is None else f"--{name} {value}"


def tracking_problem(path: str) -> Problem:
    """The problem ``trajopt track`` flies for ``path`` (:func:`trajopt.api.check_track`): a
    tracking file as is, a positions file wrapped."""
    return api.check_track(path).problem


def cmd_track(args: argparse.Namespace) -> int:
    """Run ``trajopt track``: the flight checked (:func:`trajopt.api.check_track`), then
    the output paths, then :func:`trajopt.api.track`."""
    flight = api.check_track(args.file, args.method, seed=args.seed, sim=args.sim,
                             airframe=args.airframe, spell=flag)
    check_outputs(args)
    r = api.track(flight, progress=True, on_step=live_hook_of(args, flight.problem),
                  time_limit=args.time_limit)
    if flight.bodies and (args.record or args.stream):
        # the plan beside the flight: entities <m>/, <m>-mujoco/
        from trajopt import record

        record.record_results([r.parts["plan"], r], path=args.record, stream=args.stream)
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
    s.add_argument("--sim", choices=api.TRACK_ENGINES, help="what flies the plan (default: "
                   "the file's [sim] engine, else double_integrator); mujoco needs the [sim] extra")
    s.add_argument("--airframe", choices=api.TRACK_AIRFRAMES,
                   help="the quadrotor of a mujoco flight (default: the file's [sim] airframe)")
    s.add_argument("--method", help="attitudes files only: the planner whose torques are "
                   "flown (default: the family's)")
    s.add_argument("--record", metavar="FILE.rrd", help="write a Rerun recording")
    s.add_argument("--stream", action="store_true",
                   help="stream the recording to a running Rerun viewer")
    add_time_limit(s, "planning and flying")
    s.set_defaults(func=cmd_track)


SUBCOMMAND = register_subcommand("track", add_subcommand, priority=10)
