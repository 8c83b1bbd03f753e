"""Benchmark: the judge of a big team measures the pairs that come near, not all pairs
(issue 25.3, issue 28.4).

Teams of N vehicles (r* = 0.09 m, kept radius r* + E = 0.12 m) start on a square grid 3 r*
apart and fly straight at constant speed to a random point within ``--reach`` spacings
(seed 0; their paths cross, so pairs meet and collide: a judge must find them), sampled
at K = ``--samples`` times. For each N: the pair-intervals the judge measured in closed
form (``trajopt.models.geometry.pair_approach`` calls, counted) against all
N (N - 1) / 2 x (K - 1), the judge's wall time (``clearance_fields``, the verdict's
clearance fields) and, up to ``--brute-max`` vehicles, the all-pairs closed form's
(``all_pair_clearances`` one interval at a time, what the judge did before) with a check
that both give the same ``min_clearance``, ``collisions`` and ``min_safety_clearance``.

Writes the ``judge_scale`` section of docs/BENCHMARKS.md. From the repository root:
``python benchmarks/judge_scale.py [--sizes 100 1000 2000 5000] [--no-write]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _report import markdown_table, write_section  # noqa: E402

from trajopt.metrics.positions import clearance_fields  # noqa: E402
from trajopt.models import geometry  # noqa: E402

#: Physical radius r* and safety width E, metres; grid spacing in radii.
RADIUS, SAFETY, SPACING_RADII = 0.09, 0.03, 3


def team(n: int, samples: int, reach: float, seed: int = 0) -> np.ndarray:
    """Trajectory (K, n, 2), metres: grid starts, straight flights to random targets."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    spacing = SPACING_RADII * RADIUS
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    start = grid * spacing
    goal = start + rng.uniform(-reach, reach, (n, 2)) * spacing
    s = np.linspace(0.0, 1.0, samples)[:, None, None]
    return (1 - s) * start[None] + s * goal[None]


def brute(x: np.ndarray, radii: np.ndarray, kept: np.ndarray) -> dict:
    """The clearance fields by every pair and interval (one interval at a time)."""
    mins, safe, bad = np.inf, np.inf, 0
    for k in range(x.shape[0] - 1):
        c, pairs = geometry.all_pair_clearances(x[k:k + 2], radii)
        i, j = pairs[:, 0], pairs[:, 1]
        cs = c + ((radii[i] + radii[j]) - (kept[i] + kept[j]))
        mins, safe = min(mins, float(c.min())), min(safe, float(cs.min()))
        bad += int((c < 0).sum())
    return {"min_clearance": mins, "collisions": bad, "min_safety_clearance": safe}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 2000, 5000])
    ap.add_argument("--samples", type=int, default=101)
    ap.add_argument("--reach", type=float, default=3.0, help="target spread, spacings")
    ap.add_argument("--brute-max", type=int, default=2000)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args()
    rows = []
    real = geometry.pair_approach
    for n in a.sizes:
        x = team(n, a.samples, a.reach)
        radii, kept = np.full(n, RADIUS), np.full(n, RADIUS + SAFETY)
        counted = [0]

        def spy(x_, k, i, j, counted=counted):
            counted[0] += int(k.size)
            return real(x_, k, i, j)

        geometry.pair_approach = spy
        t0 = time.perf_counter()
        f = clearance_fields(x, radii, kept, ())
        judge_s = time.perf_counter() - t0
        geometry.pair_approach = real
        total = n * (n - 1) // 2 * (a.samples - 1)
        brute_s, same = None, None
        if n <= a.brute_max:
            t0 = time.perf_counter()
            b = brute(x, radii, kept)
            brute_s = time.perf_counter() - t0
            same = all(b[k] == f[k] for k in b)
        rows.append([n, a.samples, f"{counted[0]:,}", f"{total:,}",
                     f"{100 * counted[0] / total:.2f} %", f"{judge_s:.2f}",
                     "-" if brute_s is None else f"{brute_s:.2f}",
                     "-" if same is None else ("yes" if same else "**no**"),
                     f["collisions"], f"{f['min_clearance']:.4f}"])
        print(*rows[-1], flush=True)
    body = (
        f"Straight crossing flights from a grid 3 r* apart (r* = {RADIUS} m, kept "
        f"r* + E = {RADIUS + SAFETY} m) to random points within {a.reach:g} spacings "
        f"(seed 0), K = {a.samples} samples; `clearance_fields` (the verdict's pair "
        "clearance: the swept-segment k-d tree search, exact minimum) against every pair "
        "and interval in closed form. \"same\": identical min_clearance, collisions and "
        "min_safety_clearance.\n\n"
        + markdown_table(["N", "K", "pair-intervals measured", "all pair-intervals",
                          "share", "judge s", "all pairs s", "same", "collisions",
                          "min_clearance m"], rows))
    if not a.no_write:
        write_section("judge_scale", "The judge at scale: candidate pairs, not all pairs "
                      "(issues 25, 28)", body)


if __name__ == "__main__":
    main()
