"""The generated blocks of docs/*.md: each renders figures from docs/BENCHMARKS.md.

``DOC_BLOCKS`` maps a block name to ``(doc path, render)``; the doc holds the block as
``<!-- BEGIN figures NAME -->...<!-- END figures NAME -->`` (inline in a sentence or a
whole table), and ``python benchmarks/headline.py`` rewrites it. ``render(text)`` reads
the sections of the BENCHMARKS.md text it is given (never the files), so the tests can
change a cell and see the block change.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

from _cells import g, num, pick, section, span, table_with

DOC_BLOCKS: dict[str, tuple[str, Callable[[str], str]]] = {}
#: the BENCHMARKS.md sections each block reads (the tests cut each and expect an error)
DOC_SECTIONS: dict[str, tuple[str, ...]] = {}


def block(name: str, path: str, sections: tuple[str, ...]
          ) -> Callable[[Callable[[str], str]], Callable[[str], str]]:
    """Register ``render`` as the block ``name`` of the doc ``path``, rendered from the
    BENCHMARKS.md ``sections``."""

    def deco(fn: Callable[[str], str]) -> Callable[[str], str]:
        if name in DOC_BLOCKS:
            raise ValueError(f"block '{name}' registered twice")
        DOC_BLOCKS[name] = (path, fn)
        DOC_SECTIONS[name] = sections
        return fn

    return deco


def _in_prose(body: str, pattern: str, what: str) -> str:
    """The first group of ``pattern`` in a section's prose (a figure its benchmark writes
    in a sentence); KeyError when the sentence changed."""
    m = re.search(pattern, body)
    if not m:
        raise KeyError(f"no {what} in the section ({pattern!r})")
    return m.group(1)


# -- docs/results.md ---------------------------------------------------------------------

@block("interrupts", "docs/results.md", ("interrupts",))
def _interrupts(text: str) -> str:
    s = section(text, "interrupts")
    t = table_with(s, "latency median / max, s", "exit 130")
    med = [num(r["latency median / max, s"].split("/")[0]) for r in t]
    worst = max(num(r["latency median / max, s"].split("/")[1]) for r in t)
    runs = sum(int(num(r["runs"])) for r in t)
    exits = sum(int(num(r["exit 130"])) for r in t)
    load = _in_prose(s, r"Load average ([\d.]+)", "load average")
    return (f"{span(med)} s median from the signal to the exit, {g(worst, 2)} s at worst, "
            f"{exits} of {runs} runs exited 130, measured on 2 shared cores at load {load}")


# -- docs/attitudes.md ---------------------------------------------------------------------

def _team_rows(body: str) -> list[dict[str, str]]:
    return table_with(body, "keep-out (deg)", "method", "reached", "cone entered",
                      "CPU s (median / max)")


@block("attitude-teams", "docs/attitudes.md", ("attitude-teams-quiet", "attitude-teams"))
def _attitude_teams(text: str) -> str:
    quiet = pick(_team_rows(section(text, "attitude-teams-quiet")), n="20", method="relax")[0]
    s = section(text, "attitude-teams")
    t = _team_rows(s)
    sizes = [(r["n"], r["keep-out (deg)"]) for r in t if r["method"] == "relax"]

    def got(method: str) -> list[dict[str, str]]:
        return [pick(t, n=n, method=method, **{"keep-out_(deg)": k})[0] for n, k in sizes]

    def reached(r: dict[str, str]) -> str:
        return f"{int(num(r['reached']))}/{r['teams']}"

    relax, nlp = got("relax"), got("nlp")
    at = [f"{reached(r)} at {n} × {k}°" for r, (n, k) in zip(relax, sizes, strict=True)]
    wall_med, wall_max = (num(v) for v in quiet["wall s (median / max)"].split("/"))
    cpu = [g(num(r["CPU s (median / max)"].split("/")[0]), 2) for r in nlp]
    margin = _in_prose(s, r"relax stalled, nlp reached \(margin ([\d.]+) deg\)",
                       "nlp margin on relax's stalled team")
    return (f"on a quiet machine relax plans a {quiet['n']}-spacecraft ring team at "
            f"{quiet['keep-out (deg)']}° in a median {g(wall_med, 2)} s of wall (the slowest "
            f"{g(wall_max, 3)} s; docs/BENCHMARKS.md, \"relax on teams of 20, quiet "
            f"machine\"). Reporting teams (docs/BENCHMARKS.md, \"random ring teams\"): relax "
            f"reaches {', '.join(at)} "
            f"with {sum(int(num(r['cone entered'])) for r in relax)} cone entered; the NLP "
            f"{', '.join(reached(r) for r in nlp)} (median CPU {', '.join(cpu)} s), "
            f"{sum(int(num(r['cone entered'])) for r in nlp)} of its runs entering a cone; "
            f"on the one team relax stalls on, the NLP reaches (margin {g(float(margin), 2)}°)")


# -- docs/scp.md and docs/positions.md: the crowds ----------------------------------------

def _crowd_table(text: str) -> list[dict[str, str]]:
    return table_with(section(text, "crowds"), "case", "N", "method", "path ratio",
                      "makespan (s)", "CPU (s)", "plan")


def _goal_table(text: str) -> list[dict[str, str]]:
    return table_with(section(text, "crowds"), "case (N = 100)", "method",
                      "optimal: path ratio")


def _dated(body: str) -> str:
    """The section's machine and date line, without its underscores."""
    return _in_prose(body, r"_Machine: (.+?)_", "machine line").rstrip(".")


@block("scp-measured", "docs/scp.md", ("crowds",))
def _scp_measured(text: str) -> str:
    s = section(text, "crowds")
    rows = [r for r in _crowd_table(text) if r["method"] == "scp"]
    if not rows:
        raise KeyError("no scp rows in the crowds section")
    load = _in_prose(s, r"(1-minute load average [\d.]+ at the start, [\d.]+ at the end)",
                     "load average")
    lines = [f"\n{_dated(s)}; {load}.\n",
             "| case | N | status | path ratio | makespan (s) | wall (s) | CPU (s) | "
             "collisions | plan |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['N']} | {r['status']} | {r['path ratio']} | "
                     f"{r['makespan (s)']} | {r['wall (s)']} | {r['CPU (s)']} | "
                     f"{r['collisions']} | {r['plan']} |")
    goals = [r for r in _goal_table(text) if r["method"] == "scp"]
    lines.append("\nGoals at N = 100 (issue 15's optimal-method goals: path ratio, wall, "
                 "makespan against twice the straight-line time):\n")
    for r in goals:
        lines.append(f"- {r['case (N = 100)']}: path ratio {r['optimal: path ratio']}; wall "
                     f"{r['optimal: wall (s)']}; makespan "
                     f"{r['optimal: makespan vs 2x straight line (s)']}")
    return "\n".join(lines) + "\n"


@block("positions-scp", "docs/positions.md", ("crowds",))
def _positions_scp(text: str) -> str:
    t = _crowd_table(text)
    rows = [pick(t, case=c, N="100", method="scp")[0] for c in ("antipodal 2d", "antipodal 3d")]
    goals = [pick(_goal_table(text), **{"case_(N_=_100)": c}, method="scp")[0]
             for c in ("antipodal 2d", "antipodal 3d")]
    made = " / ".join(r["optimal: makespan vs 2x straight line (s)"].rsplit(":", 1)[1].strip()
                      for r in goals)
    s = section(text, "crowds")
    load = _in_prose(s, r"(1-minute load average [\d.]+ at the start, [\d.]+ at the end)",
                     "load average")
    return (f"path ratio {g(num(rows[0]['path ratio']), 3)} (2D) and "
            f"{g(num(rows[1]['path ratio']), 3)} (3D), makespan "
            f"{g(num(rows[0]['makespan (s)']), 3)} s and {g(num(rows[1]['makespan (s)']), 3)} s "
            f"(within 2 straight-line times: {made}), in {g(num(rows[0]['wall (s)']), 3)} and "
            f"{g(num(rows[1]['wall (s)']), 3)} s of wall ({g(num(rows[0]['CPU (s)']), 3)} and "
            f"{g(num(rows[1]['CPU (s)']), 3)} s of CPU), statuses {rows[0]['status']} / "
            f"{rows[1]['status']}, plans {rows[0]['plan']} / {rows[1]['plan']} ({_dated(s)}; "
            f"{load})")


@block("crowd-vs-orca", "docs/positions.md", ("crowds_safety_radius_2d", "crowds_safety_radius_3d"))
def _crowd_vs_orca(text: str) -> str:
    lines = ["", "| case | N | crowd | crowd wall (s) | crowd path ratio | ORCA | ORCA wall (s) "
             "| ORCA path ratio | ORCA's safety radius r* + E |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in ("crowds_safety_radius_2d", "crowds_safety_radius_3d"):
        t = table_with(section(text, name), "case", "N", "method", "safety radius r* + E",
                       "wall (s)")
        for r in t:
            if r["method"] != "crowd":
                continue
            o = pick(t, case=r["case"], N=r["N"], method="orca")[0]
            lines.append(f"| {r['case']} | {r['N']} | {r['status']} | {r['wall (s)']} | "
                         f"{r['path ratio']} | {o['status']} | {o['wall (s)']} | "
                         f"{o['path ratio']} | {o['safety radius r* + E']} |")
    return "\n".join(lines) + "\n"


# -- docs/positions.md: relax at scale ----------------------------------------------------

@block("relax-scale", "docs/positions.md", ("relax_stress", "scale"))
def _relax_scale(text: str) -> str:
    st = section(text, "relax_stress")
    target = _in_prose(st, r"Target sets: (\d+ of \d+ reached \([\d.]+ %\), \d+ collided)",
                       "target-set count")
    t = table_with(section(text, "scale"), "dim", "n", "mode", "reached %", "ms/step (mean)")

    def count(mode: str) -> str:
        rows = [r for r in t if r["mode"] == mode]
        runs = sum(int(num(r["runs"])) for r in rows)
        ok = sum(round(num(r["reached %"]) * int(num(r["runs"])) / 100) for r in rows)
        col = sum(int(num(r["collided"])) for r in rows)
        top = max(int(num(r["n"])) for r in rows)
        return f"{ok} of {runs} {mode} runs reached, {col} collided (teams up to {top})"

    step = {m: pick(t, dim="2D", n="100", mode=m)[0]["ms/step (mean)"]
            for m in ("centralized", "decentralized")}
    return (f"target sets: {target}; scale benchmark: {count('centralized')}, "
            f"{count('decentralized')}. A 2D 100-vehicle step takes {step['centralized']} ms "
            f"centralized and {step['decentralized']} ms decentralized (mean)")


@block("relax-dense", "docs/positions.md", ("relax_stress",))
def _relax_dense(text: str) -> str:
    t = table_with(section(text, "relax_stress"), "set", "runs", "reached",
                   "not reached (seeds)")
    r = next((x for x in t if x["set"].startswith("dense")), None)
    if r is None:
        raise KeyError("no dense set in the relax_stress section")
    return (f"{r['reached']} of {r['runs']} seeds are reached, {r['collided']} collided; "
            f"the others (seeds {r['not reached (seeds)']}) end stalled")


# -- docs/nlp.md: the NLP's long horizons --------------------------------------------------

def _compare_rows(text: str) -> list[dict[str, str]]:
    return table_with(section(text, "compare"), "problem", "method", "NLP objective",
                      "NLP mode")


def _objective_gap(text: str, problem: str) -> tuple[float, str, str]:
    t = _compare_rows(text)
    relax, nlp = (pick(t, problem=problem, method=m)[0] for m in ("relax", "nlp"))
    a, b = num(relax["NLP objective"]), num(nlp["NLP objective"])
    return 100.0 * (b - a) / a, relax["NLP objective"], nlp["NLP objective"]


@block("nlp-uav-tour", "docs/nlp.md", ("compare",))
def _nlp_uav_tour(text: str) -> str:
    r = pick(_compare_rows(text), problem="uav_three_region_tour", method="nlp")[0]
    gap, a, b = _objective_gap(text, "uav_three_region_tour")
    return (f"one program per leg ({r['NLP mode']}), status {r['status']}, "
            f"{r['collisions']} collisions, {r['steps']} steps, {g(num(r['wall s']), 3)} s of "
            f"wall on the 2-core benchmark machine, the relax warm start included; its "
            f"objective {b} is {g(abs(gap), 2)} % {'below' if gap < 0 else 'above'} relax's "
            f"trajectory's ({a})")


SOCCER = ("soccer_corner_kick_defence", "soccer_free_kick_defence", "soccer_play_off")


@block("nlp-soccer", "docs/nlp.md", ("compare",))
def _nlp_soccer(text: str) -> str:
    t = _compare_rows(text)
    rows = [pick(t, problem=p, method="nlp")[0] for p in SOCCER]
    walls = " / ".join(g(num(r["wall s"]), 2) for r in rows)
    modes = " / ".join(r["NLP mode"] for r in rows)
    objs = " / ".join(r["NLP objective"] for r in rows)
    return (f"{modes} for corner kick / free kick / play-off: {walls} s in the benchmark, "
            f"NLP objective {objs}")


# -- docs/sphere.md ------------------------------------------------------------------------

@block("sphere-nlp-formations", "docs/sphere.md", ("sphere-formation",))
def _sphere_nlp_formations(text: str) -> str:
    t = table_with(section(text, "sphere-formation"), "problem", "nlp status", "nlp wall s")
    rows = [pick(t, problem=p)[0] for p in ("sphere_formation_t2", "sphere_formation_t4")]
    return (f"{span([num(r['nlp wall s']) for r in rows], 3, ' s')} under Ipopt "
            f"({' / '.join(r['nlp status'] for r in rows)})")


@block("sphere-scp-200", "docs/sphere.md", ("airspace",))
def _sphere_scp_200(text: str) -> str:
    t = table_with(section(text, "airspace"), "airspace", "method", "notes")
    rows = [r for r in t if r["airspace"].startswith("200 (seed") and r["method"] == "scp"]
    if not rows:
        raise KeyError("no scp rows for 200 aircraft in the airspace section")
    its = [_in_prose(r["notes"], r"(\d+/\d+) iterations accepted", "iterations") for r in rows]
    var = [num(_in_prose(r["notes"], r"(\d+) variables", "variables")) for r in rows]
    return (f"at 200 aircraft ({int(min(var)):,}–{int(max(var)):,} variables) the time "
            f"budget allows a few "
            f"iterations ({', '.join(its)} accepted)")


# -- docs/tracking.md ----------------------------------------------------------------------

TRACKING_WHAT = {
    "track_a61_waypoints": "A.6.1 exact points: x(0) → A → B → C → D → x(0), 3 mm noise, "
                           "2 % lost frames",
    "track_a62_two_drone": "A.6.2 exact starts: follower joins its leader, drone 3 hovering "
                           "on the line between them (an obstacle)",
    "track_half_pitch_gusts": "three drones cross the 3025 × 4050 mm half pitch 1.2 m apart, "
                              "gusts and downwash",
}
#: the thesis's A.6.1 start x(0) and printed final return point x(f), metres (appendix
#: A.6.1): its return error, |x(f) - x(0)|, is the thesis's figure beside ours
THESIS_A61_START_M = (-0.44362, 0.00027)
THESIS_A61_RETURN_M = (-0.4355, -0.01563)
CM_PER_M, MM_PER_M = 100.0, 1000.0


@block("tracking-bundled", "docs/tracking.md", ("tracking",))
def _tracking_bundled(text: str) -> str:
    t = table_with(section(text, "tracking"), "problem", "rmse m", "end err m",
                   "budget left m", "after flight m")
    lines = ["", "| file | what | result (seeded) |", "|---|---|---|"]
    for name, what in TRACKING_WHAT.items():
        r = pick(t, problem=name)[0]
        end, rmse = num(r["end err m"]), num(r["rmse m"])
        if name == "track_a61_waypoints":
            thesis = math.dist(THESIS_A61_START_M, THESIS_A61_RETURN_M) * CM_PER_M
            res = (f"{r['status']}: returns within {g(end * MM_PER_M, 2)} mm (thesis: "
                   f"{g(thesis, 3)} cm, from its printed x(0) and x(f)), RMS tracking error "
                   f"{g(rmse * MM_PER_M, 2)} mm, "
                   f"{g(num(r['flight s']), 3)} s flight")
        elif name == "track_a62_two_drone":
            left, after = num(r["budget left m"]), num(r["after flight m"])
            res = (f"{r['status']}: {r['plan']} plan, flown; end error {g(end * CM_PER_M, 2)} cm; "
                   f"reference within {g(num(r['ref dev m']) * CM_PER_M, 2)} cm of the plan "
                   f"(budget E/4 = 2.5 cm), {g(left * CM_PER_M, 2)} cm left for tracking, of "
                   f"which the flight used {g((left - after) * CM_PER_M, 2)} cm")
        else:
            left, after = num(r["budget left m"]), num(r["after flight m"])
            res = (f"`{r['status']}`: the PID does not reject the steady downwash; the drones "
                   f"fly up to {g(left - after, 2)} m off their references, past the "
                   f"{g(left, 2)} m budget their E leaves (no contact), and the outer drones "
                   f"end up to {g(end, 2)} m off their goals (the thesis's A.7 finding)")
        lines.append(f"| `{name}` | {what} | {res} |")
    return "\n".join(lines) + "\n"


def _columns(body: str, first: str) -> tuple[list[str], list[list[str]]]:
    """A section's table whose header starts with ``first``, as (header, rows of cells):
    for a table that repeats a column name (the tracking scaling table), which the
    name-keyed rows of :func:`_cells.tables` would merge."""
    lines = [x for x in body.splitlines() if x.startswith("|")]
    for k, x in enumerate(lines):
        cells = [c.strip() for c in x.strip().strip("|").split("|")]
        if cells[0] == first:
            rows = []
            for y in lines[k + 2:]:
                row = [c.strip() for c in y.strip().strip("|").split("|")]
                if len(row) != len(cells):
                    break
                rows.append(row)
            return cells, rows
    raise KeyError(f"no table starting with column {first!r}")


@block("tracking-timings", "docs/tracking.md", ("tracking",))
def _tracking_timings(text: str) -> str:
    s = section(text, "tracking")
    t = table_with(s, "problem", "total s")
    head, rows = _columns(s, "drones")
    big = next((r for r in rows if r[0] == "100"), None)
    if big is None:
        raise KeyError("no scaling row for 100 drones in the tracking section")

    def col(name: str, occurrence: int = 0) -> float:
        at = [k for k, h in enumerate(head) if h == name]
        if len(at) <= occurrence:
            raise KeyError(f"no column {name!r} (#{occurrence + 1}) in the scaling table")
        return num(big[at[occurrence]])

    return (f"the three files run in {span([num(r['total s']) for r in t], 2, ' s')} each "
            f"after the toppra import; a joint retiming of {big[0]} drones of a wavy "
            f"200-sample plan in {g(col('retime s'), 2)} s, {g(col('retime s', 1), 2)} s "
            f"held to a 7.5 mm budget (E = 3 cm), which brings its certified deviation from "
            f"{g(col('dev mm'), 2)} mm to {g(col('budget: dev mm'), 2)} mm (flight time "
            f"{g(col('duration s'), 3)} s, budgeted {g(col('duration s', 1), 3)} s)")


# -- docs/positions.md and docs/nlp.md: cluttered space and goal assignment ---------------

@block("assignment", "docs/positions.md", ("cluttered",))
def _assignment(text: str) -> str:
    t = table_with(section(text, "cluttered"), "avoidance attempts", "assignment cost")
    parts = []
    for r in t:
        if r["problem"].endswith("_assigned"):
            continue
        a = pick(t, problem=f"{r['problem']}_assigned")[0]
        parts.append(f"{r['problem'].removeprefix('soccer_')} {r['path (m)']} → "
                     f"{a['path (m)']} m, {r['avoidance attempts']} → "
                     f"{a['avoidance attempts']} attempts")
    if not parts:
        raise KeyError("no assignment rows in the cluttered section")
    return "total path and avoidance attempts, file's order → assigned: " + "; ".join(parts)


@block("nlp-room", "docs/nlp.md", ("cluttered",))
def _nlp_room(text: str) -> str:
    t = table_with(section(text, "cluttered"), "problem", "method", "whole plan (s)",
                   "path / shortest")
    r = pick(t, problem="room_windows_4", method="nlp")[0]
    return (f"the 4-vehicle room is {r['status']} in {g(num(r['whole plan (s)']), 2)} s of "
            f"whole plan, its relax warm start included, path {r['path / shortest']} × the "
            "lower bound of the shortest path")
