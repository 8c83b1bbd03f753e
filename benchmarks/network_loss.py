"""Benchmark: message loss against success, clearance and time to reach (issue 11).

Every directed link of the communication graph drops its message with probability
``loss`` at each step (:mod:`trajopt.models.network`; the receiver keeps the last value it got).
For each loss rate the three bundled soccer reconfigurations are flown with the relax
method (centralised, default options) on reporting seeds that no test or tuning used
(1000 + i; the tests use seeds 2-11), and judged by the usual judge (continuous clearance on
the segments between samples). A second table runs the ten-vehicle rendezvous
(``rendezvous_10``, consensus method, no set-point: the team must agree) to show what the
loss costs a protocol that depends on the messages alone.

Writes the ``network_loss`` section of docs/BENCHMARKS.md.
Run from the repository root: ``python benchmarks/network_loss.py [--seeds N]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, write_section  # noqa: E402

from trajopt import api  # noqa: E402
from trajopt.io import loader  # noqa: E402

ROOT = HERE.parent
SOCCER = ["soccer_play_off", "soccer_free_kick_defence", "soccer_corner_kick_defence"]
LOSSES = [0.0, 0.1, 0.3, 0.5, 0.7, 0.9]
SEED0 = 1000


def run(name: str, loss: float, seed: int, method: str):
    """One judged run of bundled problem ``name`` with ``[network] loss``, ``seed``."""
    path = ROOT / "problems" / f"{name}.toml"
    data = tomllib.loads(path.read_text())
    if loss > 0:
        data["network"] = {"loss": loss, "seed": seed}
    p = loader.parse_data(data, path, default_name=name)
    t0 = time.perf_counter()
    r = api.solve(p, method)
    return r, time.perf_counter() - t0


def _mean(v: list[float]) -> float | None:
    return statistics.fmean(v) if v else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20, help="reporting seeds per cell")
    args = ap.parse_args()
    seeds = [SEED0 + i for i in range(args.seeds)]
    run(SOCCER[0], 0.0, 0, "relax")  # warm-up: imports and first-call costs out of the times
    rows, every = [], []
    for name in SOCCER:
        for loss in LOSSES:
            runs = [run(name, loss, s, "relax") for s in (seeds if loss > 0 else seeds[:1])]
            sums = [r.summary for r, _ in runs]
            every += sums
            ok = [s for s in sums if s["status"] == "reached"]
            rows.append([
                name.removeprefix("soccer_"), f"{loss:.0%}", f"{len(ok)}/{len(sums)}",
                sum(s["collisions"] for s in sums),
                round(min(s["min_clearance"] for s in sums) * 1e3, 1),
                _mean([s["makespan_s"] for s in ok if s["makespan_s"] is not None]),
                max((s["makespan_s"] for s in ok if s["makespan_s"] is not None), default=None),
                _mean([float(s["steps"]) for s in sums]),
                round(_mean([w for _, w in runs]), 3),
            ])
            print(*rows[-1], flush=True)
    agree = []
    for loss in LOSSES:
        runs = [run("rendezvous_10", loss, s, "consensus")
                for s in (seeds if loss > 0 else seeds[:1])]
        sums = [r.summary for r, _ in runs]
        ok = [s for s in sums if s["status"] == "reached"]
        agree.append([f"{loss:.0%}", f"{len(ok)}/{len(sums)}",
                      _mean([float(s["steps"]) for s in ok]),
                      max((s["steps"] for s in ok), default=None),
                      _mean([s["goal_error_max"] for s in ok])])
        print(*agree[-1], flush=True)
    body = (
        "Each directed link loses its message with probability `loss` per step, drawn "
        "from `default_rng((seed, k))`; the receiver uses the last value it received "
        f"(`[network] loss`, docs/problem-format.md). Reporting seeds {seeds[0]}-"
        f"{seeds[-1]} ({len(seeds)} per loss rate; one run at 0 %, which is deterministic); "
        "the tests use seeds 2-11, nothing was tuned on these. Relax, centralised, default "
        "options; collisions and clearance from the judge's continuous check on the "
        "segments between samples (radius 85 mm). Time to reach = the judge's makespan "
        "(mean and worst over the reached runs). Wall times are means on a machine shared "
        "by several jobs (pessimistic).\n\n"
        + markdown_table(["problem", "loss", "reached", "collisions", "min clearance (mm)",
                          "time to reach mean (s)", "time to reach worst (s)", "steps mean",
                          "wall mean (s)"], rows)
        + f"\n\nOver all {len(every)} soccer runs: "
        f"{sum(s['status'] == 'reached' for s in every)} reached, "
        f"{sum(s['collisions'] for s in every)} collisions, smallest clearance "
        f"{min(s['min_clearance'] for s in every) * 1e3:.1f} mm. "
        "The soccer protocol (3.4.12) gives every robot its own set-point term "
        "`beta eps (x - x_off)`, which needs no message: the loss only delays the "
        "Laplacian coupling, so the robots still arrive, later in some runs (the worst "
        "column) and sooner in others (stale values couple them less). "
        "A protocol that has only the messages shows the cost: the ten-vehicle rendezvous "
        "(3.2.2, complete graph, consensus method), which under a network converges when "
        "every vehicle is within 1 mm of the team's mean:\n\n"
        + markdown_table(["loss", "agreed", "steps mean", "steps worst",
                          "final spread mean (m)"], agree))
    write_section("network_loss", "Message loss (positions / relax and consensus, issue 11)",
                  body)


if __name__ == "__main__":
    main()
