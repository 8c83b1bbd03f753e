"""Benchmark: plans flown on the double integrator and in MuJoCo, side by side (issue 30.4).

Three tables:

1. Every bundled tracking and positions problem, planned once as ``trajopt track`` plans
   it (a positions file's own default method; a tracking file's waypoints or planner),
   retimed once, then flown twice from the same reference: by the PID on the double
   integrator (A.2) and by AR.Drone 2.0 rigid bodies in MuJoCo (the same PID as outer
   loop, the geometric attitude loop, motor lag, rotor limits, contacts on). Flown
   clearance (against r*, on the continuous segments of the flown samples), tracking
   error, the engine's contacts, the rotor saturation share and the real-time factor.
2. The crowd benchmark's cases at E = 0.03 m (issue 25: antipodal and random swaps,
   2D/3D, N = 20 and 100, r* = 0.09 m, planned by ``crowd``), flown the same two ways by
   Crazyflie 2.1 rigid bodies (the airframe of that size); the N = 100 rows give the
   real-time factor for 100 drones.
3. The thesis attitude experiments 4.5.1-4.5.6, planned by relax and by the NLP, their
   torques applied to free rigid bodies: planned against flown cone margins, the drift of
   the flown attitudes from the plan, consensus errors.

Plans run in-process with a time limit (``--limit``, default 120 s; a plan that runs out
is flown as far as it got, its status says so). Writes the ``flight`` section of
docs/BENCHMARKS.md. From the repository root: ``python benchmarks/flight.py [--quick]
[--limit 120] [--no-write]`` (``--quick``: a few problems, N = 20 only).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, write_section  # noqa: E402
from flown import CASE, KINDS, case_problem  # noqa: E402

import trajopt  # noqa: E402
from trajopt.core.errors import TrajoptError  # noqa: E402
from trajopt.families.tracking import as_tracking, from_positions  # noqa: E402
from trajopt.io.bundled import bundled_problems  # noqa: E402
from trajopt.metrics import evaluate  # noqa: E402
from trajopt.models.result import Outcome  # noqa: E402
from trajopt.planners import run as run_method  # noqa: E402
from trajopt.planners.tracking_pid import fly, planner_method, waypoint_plan  # noqa: E402
from trajopt.tracking.mujoco_bodies import fly_plan  # noqa: E402

SIZES = (20, 100)
QUICK_PROBLEMS = ("track_a61_waypoints", "track_a62_two_drone", "head_on_2",
                  "cross_path_3d_3")
ATTITUDE_METHODS = ("relax", "nlp")
#: The airframe of each table (the bundled files are AR.Drone-sized, the crowds
#: Crazyflie-sized: r* = 0.09 m).
BUNDLED_AIRFRAME = "ardrone2"
CROWD_AIRFRAME = "crazyflie21"
#: The crowd planner of the cases (the one that plans all of them, issue 25).
CROWD_METHOD = "crowd"
ENGINES = ("double_integrator", "mujoco")


def _plan(tp: Any, limit: float) -> tuple[Any, Any, str, str]:
    """(x_plan, targets, plan method, plan status) of a tracking problem."""
    if tp.plan_source != "planner":
        return waypoint_plan(tp), None, "waypoints", "given"
    method = planner_method(tp)
    plan = run_method(tp.planner, method, time_limit=limit)
    return plan.x, plan.targets, method, evaluate(plan)["status"]


def _flights(tp: Any, x_plan: Any, targets: Any, airframe: str) -> dict[str, dict]:
    out = {}
    for engine in ENGINES:
        r = fly(tp, x_plan, targets=targets, engine=engine, airframe_name=airframe,
                outcome=Outcome.CONVERGED)
        out[engine] = evaluate(r)
    return out


def _row(label: str, n: int, method: str, status: str, f: dict[str, dict]) -> list[Any]:
    di, mj = f["double_integrator"], f["mujoco"]
    return [label, n, method, status, di["status"], mj["status"], di["min_clearance"],
            mj["min_clearance"], di["tracking_max_error"], mj["tracking_max_error"],
            mj["sim_contacts"], mj["sim_rotor_saturation_fraction"],
            mj["sim_real_time_factor"]]


HEAD = ["case", "N", "plan", "plan status", "status (DI)", "status (MuJoCo)",
        "flown clearance vs r*, DI (m)", "flown clearance vs r*, MuJoCo (m)",
        "tracking error max, DI (m)", "tracking error max, MuJoCo (m)", "engine contacts",
        "rotor saturation share", "real-time factor"]


def bundled_rows(names: list[str], limit: float) -> list[list[Any]]:
    rows = []
    for name in names:
        t0 = time.perf_counter()
        tp = as_tracking(trajopt.load(name))
        try:
            x_plan, targets, method, status = _plan(tp, limit)
            rows.append(_row(name, tp.n, method, status,
                             _flights(tp, x_plan, targets, BUNDLED_AIRFRAME)))
        except TrajoptError as e:  # reported in the table, the benchmark goes on
            rows.append([name, tp.n, "-", f"error: {e}"[:REASON_CHARS]] + ["-"] * 9)
        print(f"{name}: {time.perf_counter() - t0:.1f} s", flush=True)
    return rows


def crowd_rows(sizes: tuple[int, ...], limit: float) -> list[list[Any]]:
    rows = []
    for label in KINDS:
        for n in sizes:
            t0 = time.perf_counter()
            p = case_problem(label, n)
            plan = run_method(p, CROWD_METHOD, time_limit=limit)
            status = evaluate(plan)["status"]
            tp = from_positions(p)
            rows.append(_row(label.replace("_", " "), n, CROWD_METHOD, status,
                             _flights(tp, plan.x, plan.targets, CROWD_AIRFRAME)))
            print(f"{label} {n}: {time.perf_counter() - t0:.1f} s", flush=True)
    return rows


ATT_HEAD = ["experiment", "plan", "plan status", "flown status", "planned cone margin (deg)",
            "flown cone margin (deg)", "drift from plan, max (deg)",
            "drift from plan, final (deg)", "consensus error planned (deg)",
            "consensus error flown (deg)", "real-time factor", "flown verdict's reason"]
#: Characters of a verdict's message kept in the table.
REASON_CHARS = 90


def attitude_rows(limit: float) -> list[list[Any]]:
    rows = []
    for name in sorted(n for n in bundled_problems() if n.startswith("att_4_5_")):
        p = trajopt.load(name)
        for method in ATTITUDE_METHODS:
            t0 = time.perf_counter()
            plan = trajopt.solve(p, method, time_limit=limit)
            flown = evaluate(fly_plan(plan))
            s = plan.summary
            rows.append([name, method, s["status"], flown["status"], s["min_cone_margin_deg"],
                         flown["min_cone_margin_deg"], flown.get("sim_drift_max_deg"),
                         flown.get("sim_drift_final_deg"), s["consensus_error_deg"],
                         flown["consensus_error_deg"], flown["sim_real_time_factor"],
                         (flown["message"] or "")[:REASON_CHARS].replace("|", "/")])
            print(f"{name} {method}: {time.perf_counter() - t0:.1f} s", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--limit", type=float, default=120.0)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    names = list(QUICK_PROBLEMS) if args.quick else sorted(
        n for n in bundled_problems()
        if trajopt.load(n).family in ("tracking", "positions"))
    bundled = bundled_rows(names, args.limit)
    crowds = crowd_rows(SIZES[:1] if args.quick else SIZES, args.limit)
    att = attitude_rows(args.limit)
    wall = time.perf_counter() - t0
    contacts = [r[0] + f" ({r[1]})" for r in bundled + crowds if r[10]]
    hundred = [r[12] for r in crowds if r[1] == max(SIZES)]
    text = f"""Issue 30: every plan is retimed once and flown twice from the same reference: by
the PID on the double integrator (DI, `trajopt track`) and by quadrotor rigid bodies in
MuJoCo (`trajopt track --sim mujoco`: the same PID as outer loop, a geometric attitude
loop after Lee et al. 2010, first-order motor lag, rotor thrust limits, drone-drone and
drone-obstacle contacts on; docs/mujoco.md). No noise, drop-outs or gusts (the files'
own `[noise]`/`[gusts]` apply to the tracking files). Flown clearance: against r* on the
continuous segments of the flown samples (MuJoCo: the engine's body positions; a 2D plan
is flown at 0.5 m and judged in the plane). Real-time factor: simulated seconds per
wall-clock second of the engine loop (goal for 100 drones: above 1).

**Bundled tracking and positions problems** (AR.Drone 2.0 rigid bodies; each file's own
plan method, limited to {args.limit:g} s):

{markdown_table(HEAD, bundled)}

**The crowd benchmark's cases at E = {CASE['safety']:g} m** (issue 25: r* = {CASE['radius']:g}
m, starts {CASE['spacing_radii']} r* apart, planned by `{CROWD_METHOD}`; Crazyflie 2.1
rigid bodies):

{markdown_table(HEAD, crowds)}

**Thesis attitude experiments 4.5.1-4.5.6**: the plan's torques (relax and NLP) applied to
free rigid bodies with the problem's inertia, gravity off, RK4 (`trajopt track FILE --sim
mujoco --method M`); margins and consensus errors of the flown attitudes by the same judge
as the plan's:

{markdown_table(ATT_HEAD, att)}

Runs with an engine contact: {', '.join(contacts) if contacts else 'none'}. Real-time
factor of the {max(SIZES)}-drone flights: {', '.join(f'{v:.3g}' for v in hundred) or '-'}.
Whole benchmark: {wall:.0f} s.
"""
    print(text)
    if not args.no_write:
        write_section("flight", "Plans flown in MuJoCo against the double integrator (issue 30)",
                      text)


if __name__ == "__main__":
    main()
