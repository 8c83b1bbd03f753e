"""Hash whole runs of bundled problems, to check that a refactor leaves results unchanged.

For each (problem, method) the run's ``t``, ``x`` and saved arrays (timings excluded: the
arrays whose names end in ``_ms`` or ``_s``) are hashed, and its summary's numbers
(timings excluded) are kept. Run it on two trees and compare:

``PYTHONPATH=/old/tree python benchmarks/run_hashes.py --out before.json``
``PYTHONPATH=$PWD python benchmarks/run_hashes.py --out after.json --compare before.json``

Writes nothing into docs/ (a checking tool, not a figure). Runs whose planner reads the
wall clock (a ``max_wall_s`` budget under load: scp on the 3D crowd of 100) can differ
between two runs of the same tree.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

import numpy as np

import trajopt

#: Problems and the positions methods run on each (None: the file's default).
PROBLEMS = ["head_on_2", "cross_path_2d_4", "cross_path_3d_4", "polygons_2d",
            "polygons_clutter_2d", "room_windows_1", "warehouse_aisles_8", "rendezvous_10",
            "soccer_play_off"]
METHODS = ["relax", "scp", "crowd"]
EXTRA = [("crowd_antipodal_2d_100", "crowd"), ("crowd_antipodal_2d_100", "relax"),
         ("head_on_2", "nlp"), ("polygons_2d", "nlp"), ("room_windows_4", "nlp"),
         ("track_a62_two_drone", None), ("track_half_pitch_gusts", None),
         ("uav_three_region_tour", None), ("soccer_play_off_assigned", None),
         ("rendezvous_10", "consensus"), ("crowd_antipodal_3d_100", "crowd"),
         # the sphere and attitude families, both methods each
         ("sphere_formation_4", "relax"), ("sphere_formation_4", "nlp"),
         ("sphere_no_fly_zones", "relax"), ("sphere_rendezvous_leader", "relax"),
         ("sphere_rendezvous_t2", "relax"),
         ("att_4_5_1_rendezvous", "relax"), ("att_4_5_1_rendezvous", "nlp"),
         ("att_4_5_2_avoid_same_frame", "relax"), ("att_4_5_3_formation_same_frame", "relax"),
         ("att_4_5_5_consensus_plumes", "relax"), ("att_4_5_5_consensus_plumes", "nlp"),
         ("att_ring_team_6", "relax")]
#: Wall-clock budget of each solve, seconds.
TIME_LIMIT_S = 120.0
TIMING_SUFFIXES = ("_ms", "_s")


def run_hash(problem: str, method: str | None) -> dict:
    """The hash of one run's trajectory and its summary numbers."""
    r = trajopt.solve(problem, method, time_limit=TIME_LIMIT_S)
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(r.t, float).tobytes())
    h.update(np.ascontiguousarray(r.x if r.x is not None else r.q, float).tobytes())
    for k in sorted(k for k in (r.arrays or {}) if not k.endswith(TIMING_SUFFIXES)):
        h.update(k.encode())
        h.update(np.ascontiguousarray(r.arrays[k]).tobytes())
    summary = {k: v for k, v in r.summary.items()
               if isinstance(v, int | float | str | bool | None)
               and "wall" not in k and (k == "makespan_s" or not k.endswith("_s"))}
    return {"traj": h.hexdigest()[:16], "summary": summary}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--compare", type=Path, help="an earlier --out to compare with")
    ap.add_argument("--only", default="", help="run only the cases whose 'problem/method' "
                    "contains this text (e.g. 'sphere_', '/nlp')")
    a = ap.parse_args()
    out = {}
    for p, m in [(p, m) for p in PROBLEMS for m in METHODS] + EXTRA:
        if a.only not in f"{p}/{m}":
            continue
        t0 = time.perf_counter()
        out[f"{p}/{m}"] = run_hash(p, m)
        print(p, m, out[f"{p}/{m}"]["traj"], f"{time.perf_counter() - t0:.1f} s", flush=True)
    a.out.write_text(json.dumps(out, indent=1, sort_keys=True, default=str))
    if a.compare:
        old = json.loads(a.compare.read_text())
        same = 0
        for k, v in out.items():
            if k not in old:
                continue
            diff = {f: (old[k]["summary"].get(f), v["summary"].get(f))
                    for f in set(old[k]["summary"]) | set(v["summary"])
                    if old[k]["summary"].get(f) != v["summary"].get(f)}
            if old[k]["traj"] == v["traj"] and not diff:
                same += 1
            else:
                print("changed:", k, diff)
        print(f"{same} of {len(out)} runs identical")


if __name__ == "__main__":
    main()
