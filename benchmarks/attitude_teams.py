"""Random attitude teams (issue 17): success rates of relax and nlp on generated ring teams.

Teams come from the ``ring_team`` generator (``[generate] kind = "ring_team"``, see
docs/attitudes.md): n spacecraft on a ring, random seeded start attitudes, rendezvous on
the complete graph, every camera kept ``keep_out`` from every other rear plume, the
inertia and limits of att_4_5_5 (6 deg/s, 0.1 N m). Reporting seeds start at
:data:`SEED0` (3000), disjoint from the tuning seeds (0-149), the tests' seeds (< 100)
and the seeds of the earlier reports, 1000-1049 and 2000-2049 (whose failures were
looked at: seed 2000's NLP failure led to the C1 entry root).

``--nlp-failures`` also runs the NLP on every team relax did not reach (it "confirms
the rest feasible or not"); every run reports wall and CPU time (the machine is shared).

For each (n, keep-out) and method: how many runs reached / stalled / infeasible / error
/ collided (a cone entered), the wall time (median and max), steps, fallback steps of
relax, and the judged cone margins (the metrics' own geometry on the slerp motion).
Writes the "attitude-teams" section of docs/BENCHMARKS.md.

Run from the repository root::

    python benchmarks/attitude_teams.py [--seeds 50] [--nlp-seeds 50] [--jobs 2]
        [--configs 6:45,10:30,20:30] [--nlp-configs ...] [--nlp-failures]
        [--nlp-time-limit 600]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, write_section  # noqa: E402

SEED0 = 3000  #: first reporting seed (tuning: 0-149; reported, then studied: 1000.., 2000..)
#: First seeds of fresh reports (``--seed0``): 3000 (issue 17), 4000 (issue 27: the NLP built
#: once per team, never looked at while tuning it).
REPORT_SEEDS = (3000, 4000)
STATUSES = ("reached", "stalled", "infeasible", "error", "collided")


def one(job: tuple) -> dict:
    """Solve one generated team with one method; the numbers the table needs. ``job`` is
    (n, keep-out deg, seed, method[, time limit s])."""
    import trajopt
    from trajopt.io.loader import parse_data

    n, keep, seed, method = job[:4]
    limit = job[4] if len(job) > 4 else None
    p = parse_data({"family": "attitudes", "name": f"ring_{n}_{keep:g}_{seed}",
                    "generate": {"kind": "ring_team", "n": n, "keep_out": keep,
                                 "seed": seed}})
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        r = trajopt.solve(p, method, time_limit=limit)
        s = r.summary
        out = {"status": s["status"], "steps": s["steps"],
               "margin": s["min_cone_margin_deg"], "message": s["message"],
               "braking": r.stats.get("braking_steps", 0),
               "rescues": r.stats.get("commit_rescues", 0),
               "fallback": sum(v for k, v in r.stats.get("fallback_steps", {}).items()
                               if k != "full"),
               "builds": r.stats.get("builds")}
    except Exception as e:  # a crash is reported, not hidden
        out = {"status": "error", "steps": 0, "margin": None, "message": repr(e),
               "braking": 0, "fallback": 0, "rescues": 0}
    out.update(n=n, keep=keep, seed=seed, method=method, wall=time.perf_counter() - t0,
               cpu=time.process_time() - c0)
    return out


def table(rows: list[dict]) -> str:
    """The markdown table of all (n, keep, method) groups."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["n"], r["keep"], r["method"]), []).append(r)
    body = []
    for (n, keep, method), rs in sorted(groups.items()):
        count = {s: sum(r["status"] == s for r in rs) for s in STATUSES}
        walls = [r["wall"] for r in rs]
        cpus = [r.get("cpu", float("nan")) for r in rs]
        margins = [r["margin"] for r in rs if r["margin"] is not None]
        entered = sum(1 for m in margins if m < -1e-4)
        builds = [r["builds"] for r in rs if r.get("builds") is not None]
        body.append([f"{n}", f"{keep:g}", method, f"{len(rs)}",
                     f"{count['reached']} ({100 * count['reached'] / len(rs):.0f} %)",
                     f"{count['stalled']}", f"{count['infeasible']}", f"{count['error']}",
                     f"{count['collided']}", f"{entered}",
                     f"{statistics.median(walls):.2f} / {max(walls):.2f}",
                     f"{statistics.median(cpus):.2f} / {max(cpus):.2f}",
                     f"{statistics.median([r['steps'] for r in rs]):.0f}",
                     f"{min(margins):.2f}" if margins else "-",
                     f"{sum(r['fallback'] for r in rs)} / {sum(r['braking'] for r in rs)}"
                     f" / {sum(r['rescues'] for r in rs)}",
                     (f"{sum(b == 1 for b in builds)} / {statistics.median(builds):.0f} / "
                      f"{max(builds)}") if builds else "-"])
    return markdown_table(
        ["n", "keep-out (deg)", "method", "teams", "reached", "stalled", "infeasible",
         "error", "collided", "cone entered", "wall s (median / max)",
         "CPU s (median / max)", "steps (median)",
         "min cone margin (deg)", "fallback / braking steps / rescues",
         "nlp built once / builds median / max"], body)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50, help="relax teams per configuration")
    ap.add_argument("--nlp-seeds", type=int, default=50, help="nlp teams per configuration")
    ap.add_argument("--configs", default="6:45,10:30,20:30",
                    help="n:keep_out_deg[:seeds],...")
    ap.add_argument("--nlp-configs", default=None, help="default: the same as --configs")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cache", default=None,
                    help="JSON-lines file: every finished run is appended; runs already "
                         "in it are not run again (resume a long benchmark)")
    ap.add_argument("--nlp-failures", action="store_true",
                    help="also run the nlp on every team relax did not reach")
    ap.add_argument("--seed0", type=int, default=SEED0,
                    help="first seed (tuning: below 150; the report uses the default)")
    ap.add_argument("--no-write", action="store_true",
                    help="print the table only (tuning runs must not write the report)")
    ap.add_argument("--note", default="",
                    help="a paragraph added under the table (e.g. how a cached run was made)")
    ap.add_argument("--section", default="attitude-teams",
                    help="the BENCHMARKS.md section to write (e.g. a separate quiet-machine "
                         "timing run)")
    ap.add_argument("--title", default="Attitudes: random ring teams (issue 17)",
                    help="its heading")
    ap.add_argument("--nlp-time-limit", type=float, default=600.0,
                    help="wall seconds per nlp run (then it is stalled)")
    args = ap.parse_args(argv)
    def parse(text: str, default: int) -> list[tuple[int, float, int]]:
        out = []
        for c in text.split(","):
            parts = c.split(":")
            out.append((int(parts[0]), float(parts[1]),
                        int(parts[2]) if len(parts) > 2 else default))
        return out

    configs = parse(args.configs, args.seeds)
    nlp_configs = parse(args.nlp_configs or args.configs, args.nlp_seeds)
    seed0 = args.seed0
    jobs = [(n, k, seed0 + s, "relax") for n, k, m in configs for s in range(m)]
    jobs += [(n, k, seed0 + s, "nlp", args.nlp_time_limit)
             for n, k, m in nlp_configs for s in range(m)]
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    cached: dict[tuple, dict] = {}
    if args.cache and Path(args.cache).exists():
        for line in Path(args.cache).read_text().splitlines():
            r = json.loads(line)
            cached[(r["n"], r["keep"], r["seed"], r["method"])] = r

    def run_all(todo: list[tuple]) -> list[dict]:
        fresh = [j for j in todo if tuple(j[:4]) not in cached]
        for r in pool.map(one, fresh):
            cached[(r["n"], r["keep"], r["seed"], r["method"])] = r
            if args.cache:
                with open(args.cache, "a") as f:
                    f.write(json.dumps(r) + "\n")
        return [cached[tuple(j[:4])] for j in todo]

    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        rows = run_all(jobs)
        if args.nlp_failures:
            done = {(r["n"], r["keep"], r["seed"]) for r in rows if r["method"] == "nlp"}
            more = [(r["n"], r["keep"], r["seed"], "nlp", args.nlp_time_limit) for r in rows
                    if r["method"] == "relax" and r["status"] != "reached"
                    and (r["n"], r["keep"], r["seed"]) not in done]
            rows += run_all(more)
    total = time.perf_counter() - t0
    cross = ""
    if args.nlp_failures:
        nlp = {(r["n"], r["keep"], r["seed"]): r for r in rows if r["method"] == "nlp"}
        lines_x = [f"- n={r['n']}, {r['keep']:g} deg, seed {r['seed']}: relax {r['status']}, "
                   f"nlp {nlp[key]['status']}"
                   + (f" (margin {nlp[key]['margin']:.2f} deg)"
                      if nlp[key]["margin"] is not None else "")
                   for r in rows if r["method"] == "relax" and r["status"] != "reached"
                   for key in [(r["n"], r["keep"], r["seed"])] if key in nlp]
        cross = ("\n\nThe nlp on every team relax did not reach (a `reached` nlp with a "
                 "non-negative judged margin shows the team feasible):\n\n"
                 + ("\n".join(lines_x) if lines_x else "- (relax reached every team)"))
    failures = [r for r in rows if r["status"] != "reached"]
    lines = "\n".join(f"- n={r['n']}, {r['keep']:g} deg, seed {r['seed']}, {r['method']}: "
                      f"{r['status']} -- {r['message'][:160]}" for r in failures[:40])
    body = (
        "Generated ring teams (`[generate] kind = \"ring_team\"`, admissible starts and "
        "rendezvous attitude, 5 deg clearance), rendezvous on the complete graph, camera "
        "+x vs every other rear plume, 6 deg/s and 0.1 N m. Reporting seeds "
        f"{seed0}.. (the planners were tuned on seeds 0-149, the tests use seeds below "
        "100, and seeds 1000-1049 and 2000-2049 were reported, and their failures studied, "
        + ("and seeds 3000-3049 reported " if seed0 > SEED0 else "")
        + "before: the "
        "reporting seeds were never looked at while tuning); "
        f"`python benchmarks/attitude_teams.py --configs {args.configs}"
        + (f" --seed0 {seed0}" if seed0 != SEED0 else "")
        + (f" --nlp-configs {args.nlp_configs}" if args.nlp_configs else "")
        + (" --nlp-failures" if args.nlp_failures else "")
        + f" --nlp-time-limit {args.nlp_time_limit:g} --jobs {args.jobs}"
        + (" --cache FILE" if args.cache else "")
        + f"` ({args.jobs} process{'es' if args.jobs != 1 else ''}, {total:.0f} s in all"
        + ("" if not args.cache else " for the runs not already in the cache")
        + "; 1-minute load average "
        f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, on "
        f"{os.cpu_count()} cores). Wall times grow with the machine's load (the load "
        "averages just given; more processes than cores share them); the CPU time is the "
        "run's own process time (an nlp run is "
        f"stopped after {args.nlp_time_limit:g} s of wall and is then `stalled`). "
        "\"cone entered\" counts runs whose "
        "judged margin on the slerp motion is below -1e-4 deg; \"fallback / braking "
        "steps / rescues\" are relax's steps planned by a lower rung of the fallback chain "
        "/ by braking / steps whose committed motion would have entered a cone and whose "
        "spacecraft braked instead (summed over the teams). The nlp carries the knot "
        "margin (docs/attitudes.md); \"nlp built once / builds\" counts the runs whose "
        "Ipopt solver was built once, and the builds per run (median / max).\n\n"
        + table(rows)
        + (f"\n\n{args.note}" if args.note else "")
        + ("\n\nRuns that did not reach:\n\n" + lines if lines else "") + cross)
    if seed0 not in REPORT_SEEDS and not args.no_write:
        raise SystemExit(f"--seed0 {seed0} is not a reporting seed {REPORT_SEEDS}: "
                         "add --no-write")
    if not args.no_write:
        write_section(args.section, args.title, body)
    print(body)


if __name__ == "__main__":
    main()
