"""Benchmark: crowds (issue 15) -- antipodal swaps and random dense swaps, every avoiding
positions method side by side with ORCA.

Cases are positions problems built by the ``[generate]`` kinds (docs/problem-format.md):
``antipodal`` (circle / Fibonacci shell, closest starts 3 r* apart, from the exact
symmetric start) and ``random_swap`` (starts and goals uniform in a square / cube of side
2 spacing n^(1/d), at least 3 r* apart, seed 0), 2D and 3D, N = 11, 32, 100, 300, with the
standard crowd parameters r* = 0.09 m, E = 0.01 m, 1 m/s, max_step = r*/2 = 0.045 m per
dt = 0.045 s. The methods are every registered positions method that avoids collisions
(all but the bare protocol ``consensus``), found in the planner registry, with their
default options, plus ORCA (RVO2, see benchmarks/_orca.py) when the optional extra
``orca`` is installed. Every run is judged by trajopt.metrics (the same columns for ORCA).

Each run happens in a forked child process with a time limit on the solve (``--limit``,
default 60 s); a run over it is killed and reported ``timeout``, and the method is then
skipped on the larger N of the same case kind. Runs are sequential, so wall times are the
planners' own (``solve_wall_s``, without the metrics).

Writes the ``crowds`` section of docs/BENCHMARKS.md. From the repository root:
``python benchmarks/crowds.py [--quick] [--n 11 32] [--methods relax orca]
[--cases antipodal_2d random_3d] [--limit 60] [--no-write] [--write-cases DIR]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import _orca  # noqa: E402
from _report import markdown_table, write_section  # noqa: E402

import trajopt  # noqa: E402
from trajopt.core.errors import ProblemError  # noqa: E402
from trajopt.core.progress import Progress  # noqa: E402
from trajopt.io.loader import parse_data  # noqa: E402
from trajopt.metrics import evaluate  # noqa: E402
from trajopt.planners import get, resolve_options  # noqa: E402

#: The standard crowd parameters of issue 15 (every case).
STANDARD = {"radius": 0.09, "safety": 0.01, "spacing_radii": 3, "speed": 1.0,
            "max_step": 0.045}
#: Case kinds: label -> [generate] keys besides n.
KINDS = {
    "antipodal_2d": {"kind": "antipodal", "dim": 2},
    "antipodal_3d": {"kind": "antipodal", "dim": 3},
    "random_2d": {"kind": "random_swap", "dim": 2, "seed": 0},
    "random_3d": {"kind": "random_swap", "dim": 3, "seed": 0},
}
SIZES = (11, 32, 100, 300)
QUICK_SIZES = (11, 32)
#: Positions methods that do not avoid collisions (the bare protocol).
NOT_AVOIDING = {"consensus"}
#: Issue 15's figures before this work (relax at E = 0.01 m, nlp, ORCA as then measured).
BASELINE = [
    ["2D, 11", "reached, ratio 3.1", "rejected", "reached, 2.6 s, ratio 1.36",
     "reached, ratio 1.79"],
    ["2D, 32", "reached, ratio 4.2, makespan 15 s", "reached, ratio 5.9, 20 s",
     "not finished in 600 s", "reached, ratio 1.20, 11.9 s"],
    ["2D, 100", "collided (328)", "reached, ratio 8.0, 98 s, 15 s wall", "-",
     "reached, ratio 1.10, 32.6 s, 0.8 s wall"],
    ["3D, 11", "collided (4)", "stalled", "reached, 2.4 s, ratio 1.34, makespan 1.0 s",
     "reached, ratio 1.47, 9.3 s"],
    ["3D, 32", "collided (271)", "stalled", "reached, 48 s, ratio 1.38, 1.7 s",
     "reached, ratio 1.50, 12.3 s"],
    ["3D, 100", "collided (4177)", "reached, ratio 5.0", "-",
     "reached, ratio 1.31, 13.4 s, 3.3 s wall"],
]
BASELINE_HEAD = ["case", "relax, E = 0.01 m", "relax, E = 0.044 m", "nlp", "ORCA"]


#: Issue 26's cases at the safety radius: E = 0.03 m kept (r* + E = 0.12 m, ORCA's own
#: radius r* + 0.03 m), random swaps in a box that discs (balls) of radius 1.5 r* around
#: the starts cover to 35 %, and the antipodal swaps; ``--safety-radius`` runs them.
SAFETY_E = 0.03
FILL, FILL_RADII = 0.35, 1.5
SAFETY_KINDS = {
    "antipodal_2d": {"kind": "antipodal", "dim": 2},
    "antipodal_3d": {"kind": "antipodal", "dim": 3},
    "random35_2d": {"kind": "random_swap", "dim": 2, "fill": FILL},
    "random35_3d": {"kind": "random_swap", "dim": 3, "fill": FILL},
}
#: the cases of the main section (the default of ``--cases``)
BASE_KINDS = list(KINDS)
KINDS.update({k: v for k, v in SAFETY_KINDS.items() if k not in KINDS})
SAFETY_SIZES = (100, 300, 1000)
#: Reporting seed of the random swaps at the safety radius (seed 0 and the tests' seeds
#: 0-19 at N = 40 were the tuning seeds; none of them is reported here).
REPORT_SEED = 100
#: The tuning seeds, as the safety-radius sections state them.
TUNING_SEEDS = ("the tuning seeds were 0 and 0-19 of the tests' N = 40 swaps, and in the "
                "issue-26 session that fixed the deadlock breaker 0-3 at N = 300 and 1 at "
                "N = 1000 (seed 100 at N = 1000 showed the breaker's circling, a bug fixed, "
                "not a parameter tuned)")


def fill_box(n: int, dim: int, fill: float = FILL, radii: float = FILL_RADII) -> float:
    """Side (m) of the square (cube) that discs (balls) of radius ``radii`` r* around
    ``n`` points cover to the share ``fill``: n pi (1.5 r*)^2 = 0.35 side^2 in 2D."""
    import math

    rho = radii * STANDARD["radius"]
    ball = math.pi * rho ** 2 if dim == 2 else 4 / 3 * math.pi * rho ** 3
    return (n * ball / fill) ** (1 / dim)


def case_table(label: str, n: int, **extra: Any) -> dict[str, Any]:
    """The ``[generate]`` table of a case (``fill``: the box of :func:`fill_box`)."""
    t = {**KINDS[label], "n": n, **STANDARD, **extra}
    fill = t.pop("fill", None)
    if fill is not None:
        t["box"] = fill_box(n, t["dim"], fill)
    return t


def case_problem(label: str, n: int, **extra: Any):
    """The case as a PositionsProblem (through the loader, as a file would be)."""
    return parse_data({"family": "positions", "generate": case_table(label, n, **extra)},
                      Path(f"crowd_{label}_{n}.toml"))


def avoiding_methods() -> list[str]:
    """Registered positions methods that claim avoidance, in registry order."""
    return [m for m in trajopt.methods("positions") if m not in NOT_AVOIDING]


def _child(conn, label: str, n: int, method: str, extra: dict | None = None) -> None:
    """Solve one case in a child: send ('solved', wall) then ('summary', fields); the
    summary's ``cpu_s`` is the child's CPU time over the solve (every thread: the solvers'
    worker threads too), which a shared machine inflates less than the wall."""
    try:
        c0 = time.process_time()
        extra = dict(extra or {})
        overrides = extra.pop("options", None)  # the method's options, not [generate] keys
        if method == "orca":
            cfg = _orca.OrcaConfig()
            jitter = {"jitter": cfg.start_jitter} if KINDS[label]["kind"] == "antipodal" else {}
            p = case_problem(label, n, **jitter, **extra)
            r = _orca.simulate(p, cfg)
        else:
            p = case_problem(label, n, **extra)
            m = get("positions", method)
            r = m.run(p, resolve_options(p, m, overrides), Progress(enabled=False))
        cpu = time.process_time() - c0
        conn.send(("solved", r.solve_wall_s))
        s = dict(evaluate(r))
        s["cpu_s"] = cpu
        s["stats_steps"] = int(r.stats.get("steps", len(r.t) - 1))
        plan = r.stats.get("plan")  # scp: its own plan, or its warm start's (and why)
        s["plan"] = "" if plan is None else str(plan).split(":")[0]
        s["qp_outcomes"] = r.stats.get("safety_qp_outcomes")
        s["qp_fallbacks"] = r.stats.get("safety_qp_fallbacks")
        s["qp_solves"] = r.stats.get("safety_qp_solves")
        conn.send(("summary", s))
    except ProblemError as e:  # the method refuses the case (bad option, limits)
        conn.send(("rejected", str(e)))
    except Exception as e:  # noqa: BLE001 - reported as the run's status
        conn.send(("error", f"{type(e).__name__}: {e}"))
    finally:
        conn.close()


#: Solver libraries the methods import on their first solve; the parent imports them once
#: before the runs fork, so that a run's wall is its solve, not a one-time import (osqp's
#: alone takes 0.08 s, a third of ORCA's whole 3D crowd of 100). ORCA's bindings too.
PRELOAD = ("osqp", "clarabel", "casadi", "rvo2", "rvo23d")


def preload() -> list[str]:
    """Import :data:`PRELOAD` (those installed); the names imported."""
    import importlib

    done = []
    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except ImportError:
            continue
        done.append(name)
    return done


def run_one(label: str, n: int, method: str, limit: float, extra: dict | None = None
            ) -> dict[str, Any]:
    """One run with a time limit on the solve (the metrics get 10 limits more);
    ``extra``: [generate] keys over the case's (safety, seed)."""
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, label, n, method, extra), daemon=True)
    t0 = time.perf_counter()
    proc.start()
    child.close()
    out: dict[str, Any] = {"status": "timeout", "message": f"no answer in {limit:g} s"}
    try:
        if parent.poll(limit):
            kind, value = parent.recv()
            if kind == "solved" and parent.poll(10 * limit + 60):
                kind, value = parent.recv()
            if kind == "summary":
                out = value
            elif kind in ("error", "rejected"):
                out = {"status": kind, "message": value}
    except EOFError:
        out = {"status": "error", "message": "the run's process died"}
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join()
    out["elapsed_s"] = time.perf_counter() - t0
    return out


def row(label: str, n: int, method: str, s: dict[str, Any]) -> list[Any]:
    steps = s.get("stats_steps")
    wall = s.get("solve_wall_s")
    ms = 1000 * wall / steps if wall is not None and steps else None
    return [label.replace("_", " "), n, method, s["status"], s.get("collisions"),
            s.get("min_clearance"), s.get("path_ratio"), s.get("makespan_s"), wall,
            s.get("cpu_s"), ms, steps, s.get("plan", "")]


def straight_time(label: str, n: int) -> float:
    """The longest start-goal distance over the speed (1 m/s), s."""
    import numpy as np

    p = case_problem(label, n)
    return float(np.linalg.norm(p.goals - p.starts, axis=1).max()) / STANDARD["speed"]


def goals(results: dict[tuple[str, int, str], dict[str, Any]]) -> str:
    """Issue 15's goals at N = 100 as a table: per case and method, each figure against
    its bound (fast method: ratio, makespan and wall against ORCA's; optimal method:
    ratio, wall <= 60 s, makespan <= 2x the straight-line time)."""
    rows = []
    for label, fast_ratio, opt_ratio in (("antipodal_2d", 1.10, 1.05),
                                         ("antipodal_3d", 1.25, 1.20)):
        orca = results.get((label, 100, "orca")) or {}
        if not any(k[0] == label and k[1] == 100 for k in results):
            continue
        t2 = 2 * straight_time(label, 100)
        for (lab, n, m), s in results.items():
            if lab != label or n != 100 or m == "orca":
                continue
            ok = s["status"] == "reached" and not s.get("collisions")

            def vs(key: str, bound: float | None, ok: bool = ok, s: dict = s) -> str:
                v = s.get(key)
                if not ok or v is None:
                    return f"missed ({s['status'].split(' (')[0]})"
                if bound is None:
                    return f"{v:.3g} (no ORCA figure)"
                return f"{v:.3g} <= {bound:.3g}: " + ("met" if v <= bound else "missed")

            rows.append([label.replace("_", " "), m, vs("path_ratio", fast_ratio),
                         vs("makespan_s", orca.get("makespan_s")),
                         vs("solve_wall_s", orca.get("solve_wall_s")),
                         vs("path_ratio", opt_ratio), vs("solve_wall_s", 60.0),
                         vs("makespan_s", t2)])
    if not rows:
        return "(no N = 100 runs in this run)"
    return markdown_table(["case (N = 100)", "method", "fast: path ratio",
                           "fast: makespan vs ORCA (s)", "fast: wall vs ORCA (s)",
                           "optimal: path ratio", "optimal: wall (s)",
                           "optimal: makespan vs 2x straight line (s)"], rows)


def _exponent(ns: list[int], ms: list[float]) -> float | None:
    """Least-squares slope of log(ms/step) against log N (None with fewer than 2)."""
    import numpy as np

    pts = [(n, m) for n, m in zip(ns, ms, strict=True) if m]
    if len(pts) < 2:
        return None
    a = np.log(np.array(pts, float))
    return float(np.polyfit(a[:, 0], a[:, 1], 1)[0])


#: ``crowd`` in each of its modes, as the safety-radius tables name it.
CROWD_MODES = {"centralized": "crowd", "decentralized": "crowd (decentralized)"}


def safety_radius(sizes: list[int], kinds: list[str], limit: float, write: bool,
                  section: str = "crowds_safety_radius",
                  modes: tuple[str, ...] = ("centralized",)) -> None:
    """Issue 26: ``crowd`` (in each of ``modes``) against ORCA at the same radius,
    r* + E = 0.12 m, in one run. Writes the section ``section`` after every case (marked
    partial until the last), so that a run stopped early leaves the cases it finished."""
    preloaded = preload()
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    rows, wins, res = [], [], {}
    methods = [CROWD_MODES[m] for m in modes] + ["orca"]
    for label in kinds:
        for n in sizes:
            for m in methods:
                seed = {"seed": REPORT_SEED} if KINDS[label]["kind"] == "random_swap" else {}
                if m == "orca" and not _orca.available(KINDS[label]["dim"]):
                    s: dict[str, Any] = {"status": "not installed"}
                elif m == "orca":
                    s = run_one(label, n, m, limit, {"safety": SAFETY_E, **seed})
                else:
                    mode = next(k for k, v in CROWD_MODES.items() if v == m)
                    s = run_one(label, n, "crowd", limit, {"safety": SAFETY_E, **seed,
                                                            "options": {"mode": mode}})
                res[(label, n, m)] = s
                steps, wall = s.get("stats_steps"), s.get("solve_wall_s")
                ms = 1000 * wall / steps if wall is not None and steps else None
                s["ms"] = ms
                safe = s.get("min_safety_clearance")
                kept = None if safe is None else ("kept" if safe >= -1e-9 else
                                                  f"entered by {-safe:.3f} m")
                out = s.get("qp_outcomes")
                calls = "" if m == "orca" or out is None else (
                    f"{s.get('qp_solves')} per-vehicle programs, exact closed forms"
                    if not out else f"{sum(out.values())}: " + ", ".join(
                        f"{v} {k}" for k, v in (out or {}).items())
                    + (f"; {s['qp_fallbacks']} fallbacks" if s.get("qp_fallbacks") else ""))
                rows.append([label.replace("_", " "), n, m, s["status"], kept,
                             s.get("path_ratio"), s.get("makespan_s"), wall, ms, steps,
                             calls])
                print(" | ".join(str(v) for v in rows[-1]), flush=True)
            o = res[(label, n, "orca")]
            for m in methods[:-1]:
                c = res[(label, n, m)]
                if c["status"] == "reached" and "path_ratio" in o:
                    won = [k for k, key in (("path ratio", "path_ratio"),
                                            ("makespan", "makespan_s"),
                                            ("wall", "solve_wall_s"))
                           if c.get(key) is not None and (o.get(key) is None
                                                          or c[key] <= o[key])]
                    wins.append([label.replace("_", " "), n, m, ", ".join(won) or "none",
                                 o["status"]])
                else:
                    wins.append([label.replace("_", " "), n, m, f"{m} {c['status']}",
                                 o["status"]])
            if write:
                _write_safety_radius(section, sizes, kinds, limit, res, rows, wins, t0,
                                     load0, preloaded, final=False, methods=methods)
    _write_safety_radius(section, sizes, kinds, limit, res, rows, wins, t0, load0, preloaded,
                         final=True, write=write, methods=methods)


def _write_safety_radius(section: str, sizes: list[int], kinds: list[str], limit: float,
                         res: dict, rows: list, wins: list, t0: float, load0: float,
                         preloaded: list[str], final: bool, write: bool = True,
                         methods: list[str] | None = None) -> None:
    """The tables of :func:`safety_radius` so far, printed when ``final``, written when
    ``write`` (a partial run says how many cases it has)."""
    extra = {"safety": SAFETY_E}
    methods = methods or ["crowd", "orca"]
    exps = []
    for label in kinds:
        for m in methods:
            ns = [n for n in sizes if res.get((label, n, m), {}).get("ms")]
            e = _exponent(ns, [res[(label, n, m)]["ms"] for n in ns])
            exps.append([label.replace("_", " "), m, "-" if e is None else f"{e:.2f}",
                         ", ".join(str(n) for n in ns)])
    total = time.perf_counter() - t0
    load = f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end"
    head = ["case", "N", "method", "status", "safety radius r* + E", "path ratio",
            "makespan (s)", "wall (s)", "ms/step", "steps", "safety-layer QPs (outcomes)"]
    md = markdown_table(head, rows)
    mw = markdown_table(["case", "N", "method", "no worse than ORCA in", "ORCA's status"],
                        wins)
    me = markdown_table(["case", "method", "per-step wall exponent (ms/step ~ N^k)",
                         "N fitted"], exps)
    if final:
        print(md, mw, me, f"benchmark wall {total:.0f} s; load {load}", sep="\n\n")
    if not write:
        return
    done = f"{len(wins) // max(len(methods) - 1, 1)} of {len(kinds) * len(sizes)} cases"
    partial = "" if final else (f"**Partial: {done} done when this was written; the run "
                                "went on.** ")
    gen = ", ".join(f"{k} = {v!r}" for k, v in {**STANDARD, **extra}.items())
    modes = ", ".join(m for m in methods if m != "orca")
    body = f"""{partial}Issue 26: {modes} (default options; `crowd` alone is the centralized mode)
against ORCA at the same
radius, r* + E = 0.12 m, in one run. Cases: `[generate]` tables with `{gen}`; the
antipodal swaps (`kind = "antipodal"`, ORCA with its start jitter
{_orca.OrcaConfig().start_jitter:g} m) and random swaps (`kind = "random_swap"`, seed
{REPORT_SEED}: the reporting seed; {TUNING_SEEDS}) in a square (cube) whose side makes
discs (balls) of radius
{FILL_RADII:g} r* around the starts cover {FILL:.0%} of it (`box = (N pi (1.5 r*)^2 /
0.35)^(1/2)`, 3D `(N 4/3 pi (1.5 r*)^3 / 0.35)^(1/3)`). E is a kept margin (the default
`safety_meaning`): `crowd` keeps r* + E, ORCA its radius r* + 0.03 m
({_orca.OrcaConfig().describe(0.045, 1.0)}); the column "safety radius" is the judge's
`min_safety_clearance` on the continuous segments. Path ratio, makespan and wall as in
the section above; each run in its own process limited to {limit:g} s (solver libraries
{", ".join(preloaded)} imported before). Every call of the crowd's safety-layer QP is
listed by outcome (`optimal`, `inaccurate`: used, it meets the exact rows; `infeasible`:
with the clearance buffer, solved again without it; `max_iter`: its last iterate made
exact by the repair; fallbacks: the decentralized programs, when OSQP gave no usable
point). Whole benchmark {total:.0f} s; 1-minute load average {load} (on {os.cpu_count()}
cores: other work shared the machine, so wall times are pessimistic for both methods
alike).

{md}

Per case, which of path ratio, makespan and wall `crowd` wins (no worse than ORCA's):

{mw}

Per-step wall against N (least squares on log ms/step against log N):

{me}
"""
    dims = sorted({KINDS[k]["dim"] for k in kinds})
    what = "random swaps, " if all(KINDS[k]["kind"] == "random_swap" for k in kinds) else ""
    write_section(section, f"Crowds at the safety radius: {what}{modes} against ORCA "
                  "(issue 26, " + " and ".join(f"{d}D" for d in dims) + ")", body)


#: The stall-rate sweep: dense random swaps of this many vehicles at 35 % fill, E = 0.03 m.
STALL_N = 40
#: Its reporting seeds (the tests use 11-13, tuning used 0-19).
STALL_SEEDS = range(100, 120)


def stall_rate(limit: float, write: bool) -> None:
    """Reached / stalled over :data:`STALL_SEEDS` of the dense swap of :data:`STALL_N`,
    both modes of ``crowd``, 2D and 3D; writes the ``crowds_stall_rate`` section."""
    import numpy as np

    t0 = time.perf_counter()
    preload()
    rows = []
    for dim in (2, 3):
        for mode in ("centralized", "decentralized"):
            tally: dict[str, int] = {}
            entries, ratios, not_arrived = 0, [], []
            for seed in STALL_SEEDS:
                s = run_one(f"random35_{dim}d", STALL_N, "crowd", limit,
                            {"safety": SAFETY_E, "seed": seed,
                             "options": {"mode": mode}})
                tally[s["status"]] = tally.get(s["status"], 0) + 1
                safe = s.get("min_safety_clearance")
                entries += int(safe is not None and safe < -1e-9)
                if s["status"] == "reached":
                    ratios.append(s["path_ratio"])
                else:
                    not_arrived.append(s.get("message", "")[:60])
            rows.append([f"{dim}D", mode, ", ".join(f"{v} {k}" for k, v in sorted(
                tally.items())), entries, f"{np.median(ratios):.2f}" if ratios else "-"])
            print(rows[-1], not_arrived[:3], flush=True)
    md = markdown_table(["case", "mode", f"runs (seeds {STALL_SEEDS.start}-"
                         f"{STALL_SEEDS.stop - 1})", "runs entering r* + E",
                         "median path ratio (reached)"], rows)
    total = time.perf_counter() - t0
    print(md, f"benchmark wall {total:.0f} s", sep="\n")
    if write:
        write_section("crowds_stall_rate", "Crowds at the safety radius: how often crowd "
                      "stalls (issue 26)", f"""Dense random swaps of {STALL_N} vehicles at the
safety radius (the cases of the section above: E = {SAFETY_E:g} m kept, box at
{FILL:.0%} fill of {FILL_RADII:g} r* discs), reporting seeds {STALL_SEEDS.start} to
{STALL_SEEDS.stop - 1}, `crowd` with its default options in each mode. `stalled` runs end
safe where they stopped (never an entry into r* + E). Whole sweep {total:.0f} s.

{md}
""")


#: Fresh reporting seeds of the decentralized section (issue 26, deliverable 3): the
#: seed-start default (20 seeds at N = 40, the first few at N = 100 and 300; decentralized
#: mode was tuned on seeds 0-19 at N = 40, 0-2 at N = 100 and 0-1 at N = 300).
DECENTRAL_SEED = 200
#: Its team sizes: (N, number of seeds from the seed-start).
DECENTRAL_SIZES = ((40, 20), (100, 2), (300, 1))
#: Its per-step wall at N = 1000: each mode's run of the 2D swap for this long, s.
STEP_WALL_S = 30.0


def _sweep(label: str, n: int, mode: str, seeds: range, limit: float) -> dict[str, Any]:
    """``crowd`` in ``mode`` on the random swap ``label`` of ``n`` over ``seeds``: the
    tally of statuses, the runs entering r* + E, median path ratio and makespan of the
    reached runs, and the mean wall."""
    import numpy as np

    tally: dict[str, int] = {}
    entries, ratios, spans, walls, why = 0, [], [], [], []
    for seed in seeds:
        s = run_one(label, n, "crowd", limit, {"safety": SAFETY_E, "seed": seed,
                                               "options": {"mode": mode}})
        tally[s["status"]] = tally.get(s["status"], 0) + 1
        safe = s.get("min_safety_clearance")
        entries += int(safe is None or safe < -1e-9)
        if s.get("solve_wall_s") is not None:
            walls.append(s["solve_wall_s"])
        if s["status"] == "reached":
            ratios.append(s["path_ratio"])
            spans.append(s["makespan_s"])
        else:
            why.append(f"{seed}: " + s.get("message", "").split(";")[0])
        print(label, n, mode, seed, s["status"], s.get("path_ratio"), safe, flush=True)
    def med(v: list[float]) -> str:
        return f"{np.median(v):.3g}" if v else "-"

    return {"tally": ", ".join(f"{v} {k}" for k, v in sorted(tally.items())),
            "entries": entries, "ratio": med(ratios), "makespan": med(spans),
            "wall": f"{np.mean(walls):.3g}" if walls else "-", "why": "; ".join(why)}


def _step_wall(n: int, mode: str, seconds: float) -> dict[str, Any]:
    """``crowd`` in ``mode`` on the 2D random swap of ``n`` (seed :data:`DECENTRAL_SEED`)
    with a time limit of ``seconds``: steps done and ms per step (planner wall / steps)."""
    p = case_problem("random35_2d", n, safety=SAFETY_E, seed=DECENTRAL_SEED)
    t0 = time.perf_counter()
    r = trajopt.solve(p, "crowd", mode=mode, time_limit=seconds)
    wall = time.perf_counter() - t0
    steps = int(r.stats.get("steps", len(r.t) - 1))
    return {"steps": steps, "ms": 1000 * wall / max(steps, 1), "status": r.summary["status"]}


def decentralized(seed0: int, limit: float, write: bool) -> None:
    """Issue 26, deliverable 3: ``crowd`` decentralized on fresh seeds from ``seed0``
    (random swaps at 35 % fill, r* + E kept, 2D and 3D; both modes at N = 40, the
    decentralized mode at N = 100 and 300) and the per-step wall of both modes at
    N = 1000; writes the ``crowds_decentralized`` section."""
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    preload()
    rows = []
    for n, count in DECENTRAL_SIZES:
        seeds = range(seed0, seed0 + count)
        modes = ("centralized", "decentralized") if n == STALL_N else ("decentralized",)
        for dim in (2, 3):
            for mode in modes:
                r = _sweep(f"random35_{dim}d", n, mode, seeds, limit)
                rows.append([f"{dim}D", n, mode, f"{seeds.start}-{seeds.stop - 1}",
                             r["tally"], r["entries"], r["ratio"], r["makespan"], r["wall"],
                             r["why"]])
                print(rows[-1], flush=True)
    md = markdown_table(["case", "N", "mode", "seeds", "runs", "runs entering r* + E",
                         "median path ratio (reached)", "median makespan (s, reached)",
                         "mean wall (s)", "runs not reached (seed: message)"], rows)
    walls = {m: _step_wall(1000, m, STEP_WALL_S) for m in ("centralized", "decentralized")}
    mw = markdown_table(["mode", "steps in the limit", "ms/step"],
                        [[m, w["steps"], f"{w['ms']:.1f}"] for m, w in walls.items()])
    ratio = walls["decentralized"]["ms"] / walls["centralized"]["ms"]
    total = time.perf_counter() - t0
    load = f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end"
    print(md, mw, f"decentralized / centralized ms per step at N = 1000: {ratio:.2f}",
          f"benchmark wall {total:.0f} s; load {load}", sep="\n\n")
    if not write:
        return
    write_section("crowds_decentralized", "Crowds at the safety radius: decentralized "
                  "crowd on fresh seeds (issue 26)", f"""Issue 26, deliverable 3. Random swaps at
the safety radius (`[generate]` `kind = "random_swap"` with `radius = 0.09, safety =
{SAFETY_E:g}, spacing_radii = 3, speed = 1.0, max_step = 0.045`, box at {FILL:.0%} fill of
{FILL_RADII:g} r* discs; E kept, r* + E = 0.12 m), `crowd` with its default options in the
mode shown, on seeds never used in tuning: {seed0} onwards (decentralized mode was tuned
on seeds 0-19 at N = 40, 0-2 at N = 100 and 0-1 at N = 300). Each vehicle's program uses only
the neighbours within its sensing range (the layer's reach, 2 (r* + E) + 2 max_step =
0.33 m, or the right-hand rule's look-ahead, 0.6 m, whichever is larger; option
`sensing_range`), all vehicles' programs solved in one vectorised call per step
(`trajopt.safety.local.project`). "runs entering r* + E" is the judge's
`min_safety_clearance` on the continuous segments (a run without a verdict counts as
entering). Each run in its own process limited to {limit:g} s.

{md}

Per-step wall at N = 1000 (2D random swap, seed {DECENTRAL_SEED}): each mode run with a
time limit of {STEP_WALL_S:g} s from the start (each mode's own first steps; the wall
of the solve over the steps it did). Decentralized / centralized: {ratio:.2f}.

{mw}

Whole benchmark {total:.0f} s; 1-minute load average {load} (on {os.cpu_count()} cores:
other work shared the machine, so wall times are pessimistic).
""")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="N = 11 and 32 only, limit 20 s")
    ap.add_argument("--n", type=int, nargs="+", help="team sizes (default 11 32 100 300)")
    ap.add_argument("--methods", nargs="+", help="methods (default: every avoiding "
                    "positions method, and orca)")
    ap.add_argument("--cases", nargs="+", choices=list(KINDS), help="case kinds")
    ap.add_argument("--limit", type=float, help="seconds per solve (default 60; quick 20)")
    ap.add_argument("--no-write", action="store_true", help="print, do not write the doc")
    ap.add_argument("--write-cases", type=Path, help="also write every case as a TOML file")
    ap.add_argument("--safety-radius", action="store_true", help="issue 26: crowd and "
                    "ORCA at r* + E = 0.12 m, random swaps at 35 %% fill and antipodal swaps, "
                    "N = 100 300 1000 (writes the crowds_safety_radius section)")
    ap.add_argument("--section", default="crowds_safety_radius", help="with "
                    "--safety-radius: the BENCHMARKS.md section to write")
    ap.add_argument("--modes", nargs="+", choices=list(CROWD_MODES), default=["centralized"],
                    help="with --safety-radius: crowd's modes (default centralized)")
    ap.add_argument("--stall-rate", action="store_true", help="issue 26: reached/stalled "
                    "of crowd on 20 dense swaps of 40, both modes, 2D and 3D (writes the "
                    "crowds_stall_rate section)")
    ap.add_argument("--decentralized", action="store_true", help="issue 26: decentralized "
                    "crowd on fresh seeds at N = 40, 100, 300 and both modes' per-step wall "
                    "at N = 1000 (writes the crowds_decentralized section)")
    ap.add_argument("--seed-start", type=int, default=DECENTRAL_SEED, help="with "
                    "--decentralized or --stall-rate: the first seed (default 200; "
                    "--stall-rate alone: 100)")
    a = ap.parse_args()
    if a.decentralized:
        decentralized(a.seed_start, a.limit or 300.0, not a.no_write)
        return
    if a.stall_rate:
        if "--seed-start" in sys.argv:
            global STALL_SEEDS
            STALL_SEEDS = range(a.seed_start, a.seed_start + len(STALL_SEEDS))
        stall_rate(a.limit or 120.0, not a.no_write)
        return
    if a.safety_radius:
        safety_radius(a.n or list(SAFETY_SIZES), a.cases or list(SAFETY_KINDS),
                      a.limit or 600.0, not a.no_write, a.section, tuple(a.modes))
        return
    sizes = a.n or (QUICK_SIZES if a.quick else SIZES)
    limit = a.limit or (20.0 if a.quick else 60.0)
    methods = a.methods or avoiding_methods() + ["orca"]
    kinds = a.cases or BASE_KINDS
    orca_dims = [d for d in (2, 3) if _orca.available(d)]
    if "orca" in methods and len(orca_dims) < 2:
        print(_orca.INSTALL + " -- running the other methods", file=sys.stderr)
    if a.write_cases:
        a.write_cases.mkdir(parents=True, exist_ok=True)
        for label in kinds:
            for n in sizes:
                gen = "\n".join(f"{k} = {v!r}".replace("'", '"')
                                for k, v in case_table(label, n).items())
                (a.write_cases / f"crowd_{label}_{n}.toml").write_text(
                    f'family = "positions"\n\n[generate]\n{gen}\n')
    preloaded = preload()
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    results: dict[tuple[str, int, str], dict[str, Any]] = {}
    rows = []
    for label in kinds:
        dim = KINDS[label]["dim"]
        timed_out: dict[str, int] = {}
        for n in sizes:
            for m in methods:
                if m == "orca" and dim not in orca_dims:
                    s = {"status": "not installed"}
                elif m in timed_out:
                    s = {"status": f"skipped (timeout at N = {timed_out[m]})"}
                else:
                    s = run_one(label, n, m, limit)
                    if s["status"] == "timeout":
                        timed_out[m] = n
                results[(label, n, m)] = s
                rows.append(row(label, n, m, s))
                r = rows[-1]
                print(f"{label} N={n} {m}: {s['status']}"
                      + (f" coll={r[4]} ratio={r[6] and round(r[6], 3)} makespan="
                         f"{r[7] and round(r[7], 2)} wall={r[8] and round(r[8], 2)} s "
                         f"cpu={r[9] and round(r[9], 2)} s plan={r[12] or '-'}"
                         if "collisions" in s else f" {s.get('message', '')}")
                      + f" [{s.get('elapsed_s', 0):.1f} s]", flush=True)
    head = ["case", "N", "method", "status", "collisions", "min clearance (m)",
            "path ratio", "makespan (s)", "wall (s)", "CPU (s)", "ms/step", "steps", "plan"]
    md = markdown_table(head, rows)
    total = time.perf_counter() - t0
    load = f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end"
    print(md)
    print(goals(results))
    print(f"benchmark wall {total:.0f} s; 1-minute load average {load}")
    if a.no_write:
        return
    opts = []
    for m in methods:
        if m != "orca":
            p = case_problem("antipodal_2d", 11)
            o = resolve_options(p, get("positions", m), None)
            opts.append(f"- `{m}`: " + ", ".join(f"{k} = {v!r}" for k, v in o.items()))
    gen_line = ", ".join(f"{k} = {v!r}" for k, v in STANDARD.items())
    body = f"""Issue 15's crowd cases, each a `[generate]` table (docs/problem-format.md) with
`{gen_line}` and `kind`/`dim`/`n` (random swaps: `seed = 0`, default box 2 spacing
n^(1/d)): e.g. `kind = "antipodal", dim = 2, n = 100` is the bundled
`crowd_antipodal_2d_100`. `python benchmarks/crowds.py --write-cases DIR` writes every case
as a problem file, so any planner can be run on exactly these cases (`trajopt solve
DIR/crowd_antipodal_3d_32.toml --method relax`). Every method with its default options, judged by
trajopt.metrics on the continuous segments with the physical radii r* (collisions =
pair-intervals with negative clearance; path ratio = total path / sum of start-goal
distances; makespan = time after which every vehicle stays within its goal tolerance
0.0045 m). Wall = the planner's own `solve_wall_s`; CPU = the run's process CPU time
over the solve (all its threads; on a shared machine less inflated than the wall);
ms/step = wall / steps (samples of the trajectory on the dt grid). Plan: for `scp`,
whether the plan is the SCP's own (`scp`: clear of r* + E; `scp at r*`: clear of the
physical radii r* only) or its warm start's (the crowd plan, when no iterate was clear of
r* within the budget).
Runs are sequential, each in a child process (forked after the parent imported the
solver libraries {", ".join(preloaded)}, so no run's wall includes an import) limited to
{limit:g} s of solve (`timeout`: killed; the method is then skipped on the larger N of that
case kind). Whole benchmark: {total:.0f} s; 1-minute load average {load} (on {os.cpu_count()}
cores: above that, other work shared the machine and wall times are pessimistic).

Methods (found in the planner registry: every positions method but the bare protocol
`consensus`):
{chr(10).join(opts)}
- `orca`: RVO2 2D (`pyrvo2-danieldugas`) / 3D (`jt-pyrvo23d`), the optional extra `orca`
  (`pip install -e '.[orca]'`), on the same case with
  {_orca.OrcaConfig().describe(0.045, 1.0)}. Tuned (time horizon 0.5/1/2/5 s, neighbours
  10/20/40, margin 0/0.02/0.03/0.04 m) on antipodal N = 32, 50 and random swaps N = 50
  seed 1: with a margin under 0.03 m ORCA collides in the 2D antipodal swap.

{md}

Goals (issue 15, N = 100; each avoiding method against both the fast-method and the
optimal-method goals; `missed (status)` where the run did not reach):

{goals(results)}

Baseline (issue 15, before this work; other parameters: relax at E = 0.01 / 0.044 m, ORCA
as then configured):

{markdown_table(BASELINE_HEAD, BASELINE)}
"""
    write_section("crowds", "Crowds: antipodal and random dense swaps, every avoiding "
                  "method and ORCA (positions)", body)


if __name__ == "__main__":
    main()
