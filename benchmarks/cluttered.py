"""Benchmark: cluttered space and goal assignment (issue 12).

Writes the ``cluttered`` section of docs/BENCHMARKS.md:

1. the fig. 3.28 room (two 0.2 m walls with 1 m windows in a 10 m cube) for 1 and 4
   vehicles with the sampling front end under every positions method: status, collisions
   and smallest clearance against the exact geometry, total path over the shortest path
   through the windows (an independent convex program, below), wall times (front end and
   whole plan). relax is repeated over front-end seeds 200..209: the files' seed 0 and
   seeds 100..109 are the ones the defaults (the taut pass, relax's queueing) were tuned
   on, so these are held out;
2. the warehouse aisles (8 robots, shelves as boxes, turned pallets) and the dense 2D
   polygon clutter under relax and crowd;
3. the three soccer reconfigurations with and without goal assignment (relax): steps,
   avoidance attempts, total path, assignment cost;
4. the sealed room: outcome, message and time.

The shortest path through the windows, per vehicle, for a ball of the vehicle's physical
radius r* (what the metrics call a collision), is bracketed by two numbers:

- **lower bound** ("shortest", the ratios' denominator): the shortest polyline start ->
  a point on each face of each wall -> goal with every face point inside its window
  shrunk by r* (a convex function minimised over boxes, L-BFGS-B, every choice of
  windows). Any collision-free path crosses each face plane, in order, at a point at
  least r* from the window's edges, i.e. inside the shrunk window, and the polyline
  through those crossings is no longer than the path: so no collision-free path is
  shorter. The polyline itself grazes the window edges (it ignores the rounded edges of
  the walls grown by r*), so it is not quite flyable;
- **upper bound** ("flyable"): a path that is collision-free for radius r*, checked
  exactly on its continuous segments: the front end's path pulled taut at clearance r*
  (trajopt.frontends.corridor, vertices 0.1 m apart, 60 rounds).

The true shortest lies between them (they differ by about 0.4 %). The planners keep
more than r* on purpose -- the safety radius r* + E, and the front end r* + E + margin
-- so even a perfect planner's path is longer than the lower bound.

Run from the repository root: ``python benchmarks/cluttered.py`` (``--quick`` skips nlp,
which takes minutes here).
"""

from __future__ import annotations

import itertools
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, write_section  # noqa: E402

import trajopt  # noqa: E402
from trajopt.io.loader import load  # noqa: E402
from trajopt.models.problem import BoxObstacle  # noqa: E402

SEEDS = range(200, 210)
ROOM_WALLS = {  # the walls of problems/room_windows_*.toml: (lo, hi, windows)
    "wall1": ([3.2, 0, 0], [3.4, 10, 10], [([3.2, 7, 7], [3.4, 8, 8])]),
    "wall2": ([6.6, 0, 0], [6.8, 10, 10], [([6.6, 2, 2], [6.8, 3, 3])]),
}


def shortest_through_walls(start: np.ndarray, goal: np.ndarray, walls: list, rho: float
                           ) -> float:
    """Length of the shortest polyline from ``start`` to ``goal`` through one window of
    every wall (in order), every face point in its window shrunk by ``rho`` (module
    docstring), metres."""
    best = np.inf
    for pick in itertools.product(*[range(len(w[2])) for w in walls]):
        faces, bounds, x0 = [], [], []
        for (lo, hi, wins), j in zip(walls, pick, strict=True):
            lo, hi = np.asarray(lo, float), np.asarray(hi, float)
            nrm = int(np.argmin(hi - lo))
            plane = [k for k in range(lo.size) if k != nrm]
            wlo, whi = np.asarray(wins[j][0], float), np.asarray(wins[j][1], float)
            for face in (lo[nrm], hi[nrm]):
                faces.append((nrm, face, plane))
                for k in plane:
                    bounds.append((wlo[k] + rho, whi[k] - rho))
                    x0.append(0.5 * (wlo[k] + whi[k]))

        def points(z: np.ndarray, faces: list = faces) -> np.ndarray:
            out, i = [np.asarray(start, float)], 0
            for nrm, face, plane in faces:
                q = np.zeros(len(start))
                q[nrm] = face
                for k in plane:
                    q[k] = z[i]
                    i += 1
                out.append(q)
            return np.array(out + [np.asarray(goal, float)])

        res = minimize(lambda z: np.linalg.norm(np.diff(points(z), axis=0), axis=1).sum(),
                       np.array(x0), bounds=bounds, method="L-BFGS-B",
                       options={"ftol": 1e-13, "gtol": 1e-10})
        best = min(best, float(res.fun))
    return best


def room_reference(p) -> float:
    """Sum over the vehicles of the lower bound of the shortest path through the room's
    windows (module docstring), metres."""
    walls = list(ROOM_WALLS.values())
    return sum(shortest_through_walls(a.start, a.goal, walls, a.radius) for a in p.agents)


def room_flyable(p) -> float:
    """Sum over the vehicles of the length of a path collision-free for radius r*
    (exactly checked; the upper bound of the module docstring), metres."""
    from trajopt.frontends import corridor, sampling

    total = 0.0
    for a, q in zip(p.agents, sampling.guide_paths(p).paths, strict=True):
        chk = sampling.Clearance(p.obstacles, a.radius)
        y, _ = corridor.taut(q, p.obstacles, chk, 0.1, rounds=60, rtol=1e-9)
        assert chk.segments_ok(y[:-1], y[1:]).all()
        total += float(np.linalg.norm(np.diff(y, axis=0), axis=1).sum())
    return total


#: CPU seconds of the last :func:`run` (process time: less sensitive to the machine's load
#: than the wall time)
LAST_CPU = [0.0]


def run(p, method: str) -> tuple[dict, dict, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    r = trajopt.solve(p, method)
    LAST_CPU[0] = time.process_time() - c0
    return r.summary, r.stats, time.perf_counter() - t0


def fresh(p, seed: int | None = None):
    """A copy of ``p`` (no cached front-end paths), with the front end's seed."""
    s = p.sampling if seed is None else replace(p.sampling, seed=seed)
    return replace(p, sampling=s)


def room_rows(quick: bool) -> tuple[list, list]:
    rows, seeds = [], []
    import ompl.base  # noqa: F401  (its import, 0.2 s once, is not the planner's time)

    for name in ("room_windows_1", "room_windows_4"):
        p = load(name)
        ref, fly = room_reference(p), room_flyable(fresh(p))
        methods = ["relax", "crowd", "scp"] + ([] if quick else ["nlp"])
        for m in methods:
            s, st, wall = run(fresh(p), m)
            fe = st.get("front_end_plan_s", 0.0) + st.get("front_end_simplify_s", 0.0)
            rows.append([name, m, s["status"], s["collisions"], round(s["min_clearance"], 4),
                         round(s["path_length_total"], 3), round(ref, 3), round(fly, 3),
                         round(s["path_length_total"] / ref, 4), round(fe, 3),
                         round(wall, 3), round(LAST_CPU[0], 3)])
            print(*rows[-1], flush=True)
        res = []
        for seed in SEEDS:
            s, st, wall = run(fresh(p, seed), "relax")
            fe = st.get("front_end_plan_s", 0.0) + st.get("front_end_simplify_s", 0.0)
            res.append((s["status"] == "reached" and s["collisions"] == 0,
                        s["path_length_total"] / ref, st.get("front_end_path_length", 0) / ref,
                        fe, wall, s["collisions"], LAST_CPU[0],
                        "" if s["status"] == "reached" else f"{seed}: {s['status']}, "
                        f"{s['message'][:90]}"))
        res = [r[:6] + (r[7], r[6]) for r in res]  # (..., why, cpu)
        ok = [r for r in res if r[0]]
        seeds.append([name, f"{len(ok)}/{len(res)}", sum(r[5] for r in res),
                      round(statistics.median(r[1] for r in res), 4),
                      round(max(r[1] for r in res), 4),
                      round(statistics.median(r[2] for r in res), 4),
                      round(statistics.median(r[3] for r in res), 3),
                      round(statistics.median(r[4] for r in res), 3),
                      round(max(r[4] for r in res), 3),
                      round(statistics.median(r[7] for r in res), 3),
                      round(max(r[7] for r in res), 3),
                      "; ".join(r[6] for r in res if r[6]) or "-"])
        print(*seeds[-1], flush=True)
    return rows, seeds


def scene_rows() -> list:
    rows = []
    for name in ("warehouse_aisles_8", "polygons_clutter_2d", "polygons_2d"):
        p = load(name)
        boxes = sum(isinstance(o, BoxObstacle) for o in p.obstacles)
        for m in ("relax", "crowd"):
            s, st, wall = run(fresh(p) if p.sampling else p, m)
            rows.append([name, p.n, len(p.obstacles), boxes, m, s["status"], s["collisions"],
                         round(s["min_clearance"], 4), round(s["path_length_total"], 2),
                         s["steps"], round(wall, 3)])
            print(*rows[-1], flush=True)
    return rows


def soccer_rows() -> list:
    rows = []
    for base in ("soccer_play_off", "soccer_free_kick_defence", "soccer_corner_kick_defence"):
        for name in (base, base + "_assigned"):
            p = load(name)
            s, st, wall = run(p, "relax")
            rows.append([name, s["status"], s["collisions"], st["steps"],
                         st["avoidance_attempts"], round(s["path_length_total"], 2),
                         None if s.get("assignment_cost") is None else
                         round(s["assignment_cost"], 2),
                         None if s.get("assignment_cost_file") is None else
                         round(s["assignment_cost_file"], 2),
                         None if p.assignment is None else p.assignment.cost_kind,
                         round(wall, 3)])
            print(*rows[-1], flush=True)
    return rows


def sealed_rows() -> list:
    rows = []
    p = load(HERE.parent / "tests" / "data" / "sealed_room.toml")
    for m in ("relax", "crowd", "nlp"):
        t0 = time.perf_counter()
        r = trajopt.solve(fresh(p), m)
        rows.append([m, r.summary["status"], round(time.perf_counter() - t0, 3), r.message])
        print(*rows[-1], flush=True)
    return rows


def main() -> None:
    quick = "--quick" in sys.argv
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    rooms, seeds = room_rows(quick)
    scenes = scene_rows()
    soccer = soccer_rows()
    sealed = sealed_rows()
    load1 = os.getloadavg()[0]
    body = f"""Issue 12. Everything here is judged by the metrics against the exact geometry
(closed-form segment-box and segment-polytope distances, `trajopt.maths.obstacles`). Timings
were taken on a 2-core machine shared with several other jobs (1-minute load average
{load0:.1f} at the start of the script and {load1:.1f} at its end, against 2 cores): they
are pessimistic, by an unknown factor, and the CPU (process) time of the whole plan is
given beside them as the better guide to a quiet machine; the front end's time includes
OMPL's planning and
our simplification, not the one-off import of OMPL (0.2 s); for scp and nlp it is inside
the whole plan (their warm starts run the front end) and the column shows 0.

**Fig. 3.28 room** (`room_windows_1`, `room_windows_4`: 10 m cube, two 0.2 m walls with a
1 m window each, r* = 0.09 m, E = 0.05 m, front-end seed 0, `time_s` = 3 s per vehicle).
"shortest" is the sum over the vehicles of a lower bound of the shortest collision-free
path through the windows for a ball of radius r*, "flyable" the length of paths that are
collision-free for r* (an upper bound); both are in the script's docstring, and
"path / shortest" divides by the lower bound, so it overstates the excess a little.
"front end" is RRT-Connect + OMPL's simplification + our taut pass (exact convex programs
over separating planes, `trajopt.frontends.corridor`), at clearance r* + E + margin = 0.15 m.
A vehicle whose start and goal lie beside an earlier vehicle's reuses that path when it
checks out (the room's four need one or two RRT-Connect runs). relax queues behind a
vehicle ahead on the same heading while it follows the sub-goals (docs/positions.md).
nlp guards each obstacle piece only on the knot segments that pass near it and adds the
guards a solution needs (docs/nlp.md); the room files set its objective to the path
length (`w_length = 1`, `w_time = 0.001`); its warm start is relax's run, whose time is
inside nlp's whole plan.

""" + markdown_table(
        ["problem", "method", "status", "collisions", "min clearance (m)", "path (m)",
         "shortest (m)", "flyable (m)", "path / shortest", "front end (s)", "whole plan (s)",
         "whole plan CPU (s)"], rooms) + """

relax over the front-end seeds 200-209 (held out: the defaults were tuned on seeds 0 and
100-109): reached without collision,
median and worst flown path over the shortest, the front end's own path over it, median
front-end and whole-plan wall times:

""" + markdown_table(
        ["problem", "reached", "collisions", "path/shortest median", "worst",
         "front-end path/shortest", "front end (s)", "whole plan median (s)",
         "whole plan max (s)", "CPU median (s)", "CPU max (s)", "not reached (seed: why)"],
        seeds) + """

**Scenes**: warehouse aisles (8 robots, four shelf blocks as boxes, two turned pallets as
oriented boxes, front end), the dense 2D clutter (14 obstacles: convex polygons, polytopes
by vertices, turned boxes, front end) and, for comparison, the bundled polygons_2d (5
polygons, no front end).

""" + markdown_table(
        ["problem", "vehicles", "obstacles", "of them boxes", "method", "status",
         "collisions", "min clearance (m)", "path (m)", "steps", "wall (s)"], scenes) + """

**Soccer with goal assignment** (relax; `*_assigned` = the bundled file plus
`[assignment]` over the ten field players; the bundled files' goals were chosen to make
the travel long). Assignment cost: the sum over the field players of the squared
straight-line distances (m^2) of the assignment, and of the file's order. In an earlier
run of this script with the plain distance as the cost, the corner kick's assignment
needed more avoidance attempts than the file's order (328 against 231) for a shorter path
(36.8 m): the squared distance, which avoids long trips, is what these files use.

""" + markdown_table(
        ["problem", "status", "collisions", "steps", "avoidance attempts", "path (m)",
         "assignment cost", "file's cost", "cost", "wall (s)"], soccer) + """

**Sealed room** (`tests/data/sealed_room.toml`: the goal inside a closed box of walls,
`time_s = 0.3`):

""" + markdown_table(["method", "status", "wall (s)", "message"], sealed) + f"""

Whole script: {time.perf_counter() - t0:.0f} s{' (--quick: no nlp)' if quick else ''}.
"""
    write_section("cluttered", "Cluttered space and goal assignment (positions)", body)


if __name__ == "__main__":
    main()
