"""The relaxation's conic route (issue 27.4): ``relax`` with ``fast_path = false`` poses
every avoidance step as the thesis's tangent SOC program and solves it with a conic
backend; this compares the backends that take SOC cones on the bundled positions problems
and writes the "conic_route" section of docs/BENCHMARKS.md.

Per problem and solver: the verdict, steps, solver calls and their outcomes as the summary
counts them (``solver_calls``, ``solver_failures``), the programs found infeasible (a
tangent program around an anchor whose region holds no admissible direction: an answer,
not a failure) and the solve's wall time (best of ``--repeats``).

CasADi 3.8.2 offers one free conic plugin with second-order cones, SuperSCS
(``casadi.has_conic``: superscs, osqp, qpoases, ipqp, cbc, clp, highs, proxqp, qrqp, daqp,
hpipm, fatrop; only superscs takes SOC; gurobi / cplex / mosek would, but need their
commercial libraries). Clarabel and SCS 3 are the same programs through their own Python
interfaces (the backends ``clarabel`` and ``scs``).

    python benchmarks/conic_route.py [--repeats 3] [--no-write]
"""

from __future__ import annotations

import argparse
import collections
import time

from _report import markdown_table, write_section

import trajopt
import trajopt.formulations.positions_qcac as qcac_form
from trajopt.backends import backends

PROBLEMS = ["head_on_2", "cross_path_3d_3", "cross_path_3d_4", "soccer_play_off",
            "soccer_free_kick_defence", "soccer_corner_kick_defence",
            "uav_three_region_tour"]
#: CasADi's SOC-capable plugins that load here, probed (not assumed)
CASADI_SOC_PLUGINS = ("superscs", "gurobi", "cplex", "mosek")


def casadi_soc_plugins() -> list[str]:
    """The CasADi conic plugins with SOC cones that load on this machine."""
    import casadi

    out = []
    for name in CASADI_SOC_PLUGINS:
        try:
            if casadi.has_conic(name) and casadi.load_conic(name) is None:
                out.append(name)
        except RuntimeError:
            continue
    return out


def run(problem: str, solver: str, repeats: int) -> list[object]:
    """One row: best-of-``repeats`` wall and the counts of the last run."""
    seen: collections.Counter[str] = collections.Counter()
    real = qcac_form.solve_conic

    def spy(prog, name, opts):  # type: ignore[no-untyped-def]
        sol = real(prog, name, opts)
        seen[str(sol.status)] += 1
        return sol

    qcac_form.solve_conic = spy
    best, s = float("inf"), {}
    try:
        for _ in range(repeats):
            seen.clear()
            t = time.perf_counter()
            r = trajopt.solve(problem, "relax", fast_path=False, solver=solver)
            best = min(best, time.perf_counter() - t)
            s = r.summary
    finally:
        qcac_form.solve_conic = real
    return [problem, solver, s["status"], s.get("steps"), s.get("solver_calls"),
            s.get("solver_failures") or 0, sum(seen.values()), seen.get("infeasible", 0),
            best]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args()
    solvers = [b.name for b in backends("conic", ["soc"])]
    rows = []
    for prob in PROBLEMS:
        for solver in solvers:
            rows.append(run(prob, solver, a.repeats))
            print(rows[-1], flush=True)
    table = markdown_table(["problem", "solver", "status", "steps", "solver calls",
                            "solver failures", "tangent programs", "of them infeasible",
                            "wall s"], rows)
    plugins = ", ".join(casadi_soc_plugins()) or "none"
    body = f"""`relax` with `fast_path = false` (every avoidance step a tangent SOC program
through a conic backend), best of {a.repeats}. CasADi conic plugins with SOC cones that
load here: {plugins}. `superscs` is SuperSCS through `casadi.conic`; casadi 3.8 reports its
"Infeasible" as `SOLVER_RET_UNKNOWN`, so each of those is certified by one `scs` call,
counted in `solver calls` (the `tangent programs` column counts the route's programs).
`clarabel` and `scs` are the same programs through their own interfaces.

{table}
"""
    print(body)
    if not a.no_write:
        write_section("conic_route", "The relaxation's conic route: SOC backends", body)


if __name__ == "__main__":
    main()
