"""Cost of Rerun recordings: write time, file size and read-back time, and the overhead of
streaming every step live (a LiveRecorder writing to a file sink, so no viewer is needed).

Run from the repository root: ``python benchmarks/recording.py``; it rewrites its own
section of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import markdown_table, write_section  # noqa: E402

import trajopt  # noqa: E402
from trajopt import record  # noqa: E402
from trajopt.metrics import evaluate  # noqa: E402
from trajopt.models.result import Outcome, Result  # noqa: E402
from trajopt.record.live import LiveRecorder  # noqa: E402
from trajopt.record.read import read_recording  # noqa: E402

#: Synthetic big team: vehicles, samples.
BIG_N, BIG_K = 100, 3000


def big_team() -> Result:
    """A seeded random walk of BIG_N vehicles over BIG_K samples on a positions problem
    (the rendezvous_10 file's, with the team replaced) - sizes, not a plan."""
    import dataclasses

    p = trajopt.load("rendezvous_10")
    rng = np.random.default_rng(7)
    x = np.cumsum(rng.normal(scale=0.01, size=(BIG_K, BIG_N, 2)), axis=0) + rng.uniform(
        -20, 20, size=(1, BIG_N, 2))
    agent = p.agents[0]
    agents = tuple(dataclasses.replace(agent, name=f"v{i}", start=x[0, i], radius=0.05)
                   for i in range(BIG_N))
    q = dataclasses.replace(p, agents=agents)
    r = Result(problem=q, method="walk", outcome=Outcome.CONVERGED, t=np.arange(BIG_K) * 0.1,
               x=x, radii=np.full(BIG_N, 0.05), safety_radii=np.full(BIG_N, 0.1))
    evaluate(r)
    return r


def measure(label: str, results: list[Result], folder: Path) -> list[object]:
    path = folder / f"{label}.rrd"
    t0 = time.perf_counter()
    record.record_results(results, path=str(path))
    write = time.perf_counter() - t0
    t0 = time.perf_counter()
    data = read_recording(path)
    read = time.perf_counter() - t0
    K, n = results[0].states.shape[:2]
    return [label, len(results), n, K, len(data), round(write, 3),
            round(path.stat().st_size / 1e6, 2), round(read, 3)]


def live_overhead(folder: Path) -> list[object]:
    p = trajopt.load("rendezvous_10")
    t0 = time.perf_counter()
    plain = trajopt.solve(p, "consensus")
    bare = time.perf_counter() - t0
    rec = record.new_recording()
    rec.save(folder / "live.rrd")
    hook = LiveRecorder(p, rec)
    t0 = time.perf_counter()
    trajopt.solve(p, "consensus", on_step=hook)
    rec.flush()
    live = time.perf_counter() - t0
    rec.disconnect()
    K = len(plain.t)
    return ["rendezvous_10 consensus", K, round(bare, 4), round(live, 4),
            round(1e3 * (live - bare) / K, 3)]


def main() -> None:
    rows = []
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        soccer = trajopt.solve("soccer_play_off")
        rows.append(measure("soccer_play_off", [soccer], folder))
        cross = trajopt.compare("cross_path_2d_4", ["relax", "nlp"])
        rows.append(measure("cross_path_2d_4 (compare)", cross, folder))
        rows.append(measure(f"random walk {BIG_N} x {BIG_K}", [big_team()], folder))
        live = live_overhead(folder)
    body = markdown_table(
        ["recording", "methods", "vehicles", "samples", "entities", "write s", "file MB",
         "read back s"], rows)
    body += "\n\n" + markdown_table(
        ["live streaming (file sink)", "steps", "solve s", "solve + live s", "ms per step"],
        [live])
    body += ("\n\nWrite time includes the clearance series (all pairs, continuous "
             "segments). Trails are capped at 200 instants x <= 256 vertices per vehicle "
             "(2 M vertices per recording), which bounds the big team's file.")
    write_section("recording", "Rerun recordings (write, size, read back, live)", body)
    print(body)


if __name__ == "__main__":
    main()
