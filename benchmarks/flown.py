"""Benchmark: plans at the safety radius, retimed and flown (issue 25, deliverable 5).

For the crowd cases of issue 25 -- antipodal and random swaps, 2D and 3D, N = 20 and 100,
r* = 0.09 m, E = 0.03 m kept as a margin (``safety_meaning = "margin"``, the default),
starts 3 r* apart, 1 m/s, dt = 0.045 s -- every avoiding positions method plans the case,
and ORCA (RVO2 / RVO2-3D, optional extra ``orca``) runs it with radius r* + E, the radius
the planners keep. Each plan is judged by trajopt.metrics (clearance against r* + E on the
continuous segments), then retimed with toppra inside its deviation budget (E/4) and flown
by the default PID tracker on the double integrator under measurement noise and lost
frames, with three noise seeds (:func:`trajopt.planners.tracking_pid.fly`: the plan is
made once and flown three times). The flight is judged by the same metrics: flown
clearance against r* (contact) and the tracking error against the budget left by the
reference.

Each plan runs in a forked child with a time limit (``--limit``, default 120 s); a plan
over it is reported ``timeout``. Writes the ``flown`` section of docs/BENCHMARKS.md. From
the repository root: ``python benchmarks/flown.py [--n 20 100] [--methods crowd orca]
[--cases antipodal_2d random_3d] [--seeds 0 1 2] [--limit 120] [--no-write]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import _orca  # noqa: E402
from _report import markdown_table, write_section  # noqa: E402

import trajopt  # noqa: E402
from trajopt.core.errors import ProblemError  # noqa: E402
from trajopt.core.progress import Progress  # noqa: E402
from trajopt.families.tracking import from_positions  # noqa: E402
from trajopt.io.loader import parse_data  # noqa: E402
from trajopt.metrics import evaluate  # noqa: E402
from trajopt.planners import get, resolve_options  # noqa: E402
from trajopt.planners.tracking_pid import fly  # noqa: E402
from trajopt.tracking.tracker import Disturbances  # noqa: E402

#: Issue 25's crowd parameters: r* (m), E (m), spacing (in r*), speed (m/s), max_step (m).
CASE = {"radius": 0.09, "safety": 0.03, "spacing_radii": 3, "speed": 1.0, "max_step": 0.045}
KINDS = {
    "antipodal_2d": {"kind": "antipodal", "dim": 2},
    "antipodal_3d": {"kind": "antipodal", "dim": 3},
    "random_2d": {"kind": "random_swap", "dim": 2, "seed": 0},
    "random_3d": {"kind": "random_swap", "dim": 3, "seed": 0},
}
SIZES = (20, 100)
#: The flight's disturbances: position-measurement noise (m, per axis) and the share of
#: lost measurements (held instead), drawn from each seed.
NOISE_STD = 0.003
DROPOUT = 0.02
SEEDS = (0, 1, 2)
NOT_AVOIDING = {"consensus"}


def case_problem(label: str, n: int, **extra: Any):
    """The case as a PositionsProblem, through the loader as a file would be."""
    table = {**KINDS[label], "n": n, **CASE, **extra}
    return parse_data({"family": "positions", "generate": table},
                      Path(f"flown_{label}_{n}.toml"))


def orca_config() -> _orca.OrcaConfig:
    """ORCA at the radius the planners keep: r* + E."""
    return replace(_orca.OrcaConfig(), radius_margin=CASE["safety"])


def _plan(label: str, n: int, method: str):
    if method == "orca":
        cfg = orca_config()
        jitter = {"jitter": cfg.start_jitter} if KINDS[label]["kind"] == "antipodal" else {}
        return case_problem(label, n, **jitter), _orca.simulate(case_problem(label, n,
                                                                              **jitter), cfg)
    p = case_problem(label, n)
    m = get("positions", method)
    return p, m.run(p, resolve_options(p, m, None), Progress(enabled=False))


def _child(conn, label: str, n: int, method: str, seeds: tuple[int, ...]) -> None:
    """Plan once, judge, fly under every seed, judge each flight; send the figures."""
    try:
        p, r = _plan(label, n, method)
        s = dict(evaluate(r))
        out: dict[str, Any] = {"plan": s, "flights": []}
        if s["status"] in ("reached", "unsafe", "stalled"):
            tp = from_positions(p, disturbances=Disturbances(noise_std=NOISE_STD,
                                                             dropout=DROPOUT))
            for seed in seeds:
                f = fly(tp, r.x, targets=r.targets, seed=seed)
                out["flights"].append(dict(evaluate(f)))
        conn.send(("done", out))
    except ProblemError as e:
        conn.send(("rejected", str(e).splitlines()[0]))
    except Exception as e:  # noqa: BLE001 - reported as the run's status
        conn.send(("error", f"{type(e).__name__}: {e}"))
    finally:
        conn.close()


def run_one(label: str, n: int, method: str, seeds: tuple[int, ...], limit: float
            ) -> dict[str, Any]:
    """One case and method in a forked child, at most ``limit`` s for the whole job."""
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, label, n, method, seeds), daemon=True)
    proc.start()
    child.close()
    out: dict[str, Any] = {"status": "timeout", "message": f"no answer in {limit:g} s"}
    try:
        if parent.poll(limit):
            kind, value = parent.recv()
            out = value if kind == "done" else {"status": kind, "message": value}
    except EOFError:
        out = {"status": "error", "message": "the run's process died"}
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join()
    return out


def _min(rows: list[dict[str, Any]], key: str) -> float | None:
    vals = [r.get(key) for r in rows if r.get(key) is not None]
    return min(vals) if vals else None


def _max(rows: list[dict[str, Any]], key: str) -> float | None:
    vals = [r.get(key) for r in rows if r.get(key) is not None]
    return max(vals) if vals else None


def row(label: str, n: int, method: str, out: dict[str, Any]) -> list[Any]:
    """One table row: the plan against r* + E, the flights against r* and the budget."""
    name = label.replace("_", " ")
    if "plan" not in out:
        return [name, n, method, out["status"]] + [None] * 9
    s, fl = out["plan"], out["flights"]
    collided = sum(1 for f in fl if (f.get("collisions") or 0) > 0)
    return [name, n, method, s["status"], s.get("min_safety_clearance"),
            s.get("min_clearance"), s.get("path_ratio"), s.get("solve_wall_s"),
            _min(fl, "reference_min_safety_clearance"), _min(fl, "min_clearance"),
            f"{collided}/{len(fl)}" if fl else None, _max(fl, "tracking_max_error"),
            _min(fl, "tracking_budget")]


HEAD = ["case", "N", "method", "plan status", "plan clearance vs r* + E (m)",
        "plan clearance vs r* (m)", "path ratio", "plan wall (s)",
        "reference clearance vs r* + E (m, worst seed)", "flown clearance vs r* (m, worst seed)",
        "flights with contact", "tracking error max (m)", "budget left for tracking (m)"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--cases", nargs="+", default=list(KINDS), choices=list(KINDS))
    ap.add_argument("--methods", nargs="+", default=None)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    ap.add_argument("--limit", type=float, default=120.0)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    methods = a.methods or ([m for m in trajopt.methods("positions") if m not in NOT_AVOIDING]
                            + ["orca"])
    t0 = time.perf_counter()
    rows = []
    for label in a.cases:
        for n in a.n:
            for method in methods:
                if method == "orca" and not _orca.available(KINDS[label]["dim"]):
                    rows.append([label.replace("_", " "), n, "orca", _orca.INSTALL]
                                + [None] * 9)
                    continue
                out = run_one(label, n, method, tuple(a.seeds), a.limit)
                rows.append(row(label, n, method, out))
                print(" | ".join("-" if v is None else str(v) for v in rows[-1]),
                      file=sys.stderr, flush=True)
    wall = time.perf_counter() - t0
    planned = [r for r in rows if r[4] is not None and r[2] != "orca"]
    entered = [r for r in planned if r[4] < -1e-6]
    contacts = [r for r in rows if r[10] and not r[10].startswith("0/")]
    body = (
        f"Issue 25's cases: `[generate]` kinds antipodal and random_swap (seed 0), 2D/3D, "
        f"N = {', '.join(map(str, a.n))}, `radius = {CASE['radius']}, safety = "
        f"{CASE['safety']}` (E kept as a margin: the planners keep r* + E = "
        f"{CASE['radius'] + CASE['safety']:g} m), `spacing_radii = {CASE['spacing_radii']}, "
        f"speed = {CASE['speed']}, max_step = {CASE['max_step']}`. Every avoiding method "
        "with its default options; ORCA at radius r* + E (" + orca_config().describe(
            0.045, CASE["speed"]) + "). Each plan is judged against r* + E on the continuous "
        "segments, then retimed with toppra inside its deviation budget (E/4, "
        "`[retime] deviation_share`) and flown by the default PID tracker "
        f"(`trajopt track`'s defaults) with measurement noise {NOISE_STD * 1000:g} mm per "
        f"axis and {DROPOUT:.0%} lost frames, seeds {', '.join(map(str, a.seeds))}; the "
        "flights are judged for contact (clearance against r* on the continuous segments). "
        "Budget left for tracking = E minus the reference's certified deviation from the "
        f"plan. Plans limited to {a.limit:g} s each.\n\n"
        + markdown_table(HEAD, rows)
        + f"\n\nPlans that entered r* + E: {len(entered)} of {len(planned)} judged plans"
        + (" (" + "; ".join(f"{r[0]} {r[1]} {r[2]}: {r[4]:.4g} m" for r in entered) + ")"
           if entered else "")
        + f". Cases with a flown contact in any seed: {len(contacts)}"
        + (" (" + "; ".join(f"{r[0]} {r[1]} {r[2]}" for r in contacts) + ")" if contacts
           else "")
        + f". Whole benchmark: {wall:.0f} s.")
    print(body)
    if not a.no_write:
        write_section("flown", "Safety radius kept, retimed and flown (issue 25)", body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
