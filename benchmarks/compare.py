"""Relaxation against NLP on every bundled positions problem (``trajopt compare``).

Writes the ``compare`` section of docs/BENCHMARKS.md: one row per problem and method
(status, wall time, steps, clearance, path length, goal error, the path-length gap to
relax, and every trajectory scored in the NLP's objective), plus a problem-by-problem
reading of the NLP's objective against the relaxation's trajectory scored in the same
objective. Run from the repository root: ``python benchmarks/compare.py [names...]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import markdown_table, write_section  # noqa: E402

import trajopt  # noqa: E402
from trajopt.cli import comparison_rows  # noqa: E402
from trajopt.io.bundled import bundled_problems, describe  # noqa: E402
from trajopt.sweep import is_rejected  # noqa: E402

HEADERS = ["problem", "method", "status", "wall s", "steps", "min clear (m)", "collisions",
           "max viol", "path len (m)", "goal err (m)", "path gap %", "NLP objective",
           "NLP mode"]


def _mode(nlp: trajopt.Result) -> str:
    """The NLP's mode and knot stride(s), e.g. ``full, stride 9/7/6`` (one per leg)."""
    strides = [s for s in nlp.stats.get("strides", []) if s is not None]
    mode = nlp.stats.get("mode", "-")
    return f"{mode}, stride {'/'.join(map(str, strides))}" if strides else mode


def _reading(name: str, rows: dict[str, dict], nlp: trajopt.Result) -> str:
    """One sentence: the NLP's objective against relax's trajectory in that objective."""
    r, n = rows.get("relax"), rows["nlp"]
    if r is None:
        return f"- **{name}**: no relax method here."
    if r.get("nlp_objective") is None or n.get("nlp_objective") is None:  # one declined
        return (f"- **{name}**: not compared in the NLP objective (relax {r['status']}, "
                f"nlp {n['status']}: {n['message']}).")
    jr, jn = r["nlp_objective"], n["nlp_objective"]
    gap = 100.0 * (jn - jr) / jr
    mode = nlp.stats.get("mode", "?")
    warm = nlp.stats.get("warm_start", "?")
    start = (f"warm-started from {warm}" if mode == "full" else
             f"the first window warm-started from {warm}")
    strides = sorted({s for s in nlp.stats.get("strides", []) if s is not None})
    knots = ("a knot every step" if strides == [1] else
             f"a knot every {'/'.join(map(str, strides))} steps")
    head = (f"- **{name}**: NLP {jn:.4g} vs relax's trajectory {jr:.4g} in the NLP objective "
            f"({gap:+.1f} %), {mode} horizon with {knots}, {start}; ")
    if n["status"] != "reached":
        return head + f"the NLP did not reach the goals ({n['status']}: {n['message']})."
    if jn <= jr * (1 + 1e-9):
        wins = []
        if n["path_length_total"] < r["path_length_total"]:
            wins.append(f"{-n['path_gap_pct']:.1f} % shorter paths")
        if n["steps"] < r["steps"]:
            wins.append(f"{r['steps'] - n['steps']} fewer steps")
        elif n["steps"] > r["steps"]:
            wins.append(f"{n['steps'] - r['steps']} more steps (the quadratic time term "
                        "slows the final approach)")
        return head + "the NLP is better, with " + (", ".join(wins) or "the same paths") \
            + f"; relax is {n['solve_wall_s'] / max(r['solve_wall_s'], 1e-9):.0f}x faster."
    why = ("a receding horizon optimises each window, not the whole run, so it can end "
           "worse than a whole trajectory" if mode == "receding" else
           "Ipopt found another local optimum from the relax start (the program is "
           "nonconvex) or that start violates the NLP's inflated knot radii")
    return head + f"the NLP ends worse: {why}."


def main(names: list[str]) -> None:
    probs = [n for n, p in bundled_problems().items() if describe(p)[0] == "positions"]
    names = names or probs
    table, notes = [], []
    for name in names:
        results = trajopt.compare(name, ["relax", "nlp"] if "relax" in trajopt.methods(
            "positions") else None)
        rows = {s["method"]: s for s in comparison_rows([r.summary for r in results])}
        nlp = next(r for r in results if r.method == "nlp")
        for m, s in rows.items():
            if is_rejected(s):  # the method declined the problem: no figures to show
                table.append([name, m, "declined"] + [None] * (len(HEADERS) - 3))
                continue
            table.append([name, m, s["status"], s["solve_wall_s"], s["steps"],
                          s["min_clearance"], s["collisions"], s["max_violation"],
                          s["path_length_total"], s["goal_error_max"], s["path_gap_pct"],
                          s.get("nlp_objective"),
                          _mode(nlp) if m == "nlp" else "-"])
        notes.append(_reading(name, rows, nlp))
        print(f"{name}: " + ", ".join(f"{m} {s['status']} {s['solve_wall_s']:.2f}s "
                                      f"J={s.get('nlp_objective') or 0:.4g}"
                                      for m, s in rows.items()), flush=True)
    body = (
        "`trajopt compare` with the default options of both methods (one run each). "
        "`NLP objective` scores every trajectory in the NLP's own cost (docs/nlp.md: "
        "path length, effort and time terms plus the cost to go), so the rows of a problem "
        "compare in one objective; `path gap %` is relative to relax. Both methods are "
        "judged by the same metrics code (clearances on the continuous segments). The NLP "
        "wall time includes its warm start (the relax run).\n\n"
        + markdown_table(HEADERS, table)
        + "\n\n### Reading, problem by problem\n\n" + "\n".join(notes)
        + "\n\nIn short: relax is one to two orders of magnitude faster and always "
        "returns a trajectory step by step; the NLP, warm-started from it, shortens the "
        "paths and lowers the objective (it optimises the whole horizon with exact "
        "separations instead of one greedy step at a time), and sometimes takes a few more "
        "steps at the end, where its quadratic time term makes the final approach gradual. "
        "On long horizons (the soccer problems, the UAV tour) the NLP places a knot every "
        "few steps (`NLP mode` gives the stride of each leg), so that one full-horizon "
        "program stays within its size budget, and resamples the answer onto the dt grid."
    )
    write_section("compare", "Relaxation against NLP (trajopt compare)", body)


if __name__ == "__main__":
    main(sys.argv[1:])
