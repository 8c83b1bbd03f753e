"""Solve a bundled positions problem with the public API and plot the paths.

Run:  python examples/positions_consensus.py [problem] [--plot paths.png]
"""

from __future__ import annotations

import argparse

import trajopt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", nargs="?", default="formation_wedge_lf")
    ap.add_argument("--plot", help="write a PNG of the paths (needs matplotlib)")
    args = ap.parse_args()

    problem = trajopt.load(args.problem)
    print(f"{problem.name}: {problem.title}")
    result = trajopt.solve(problem, "consensus")
    for key in ("status", "steps", "min_clearance", "goal_error_max", "path_length_total"):
        print(f"  {key:<18} {result.summary[key]}")

    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 5))
        for i, agent in enumerate(problem.agents):
            ax.plot(result.x[:, i, 0], result.x[:, i, 1], label=agent.name)
            ax.plot(*result.x[0, i, :2], "o", color="k", ms=3)
        ax.plot(result.targets[:, 0], result.targets[:, 1], "k*", label="targets")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(fontsize=7)
        fig.savefig(args.plot, dpi=120, bbox_inches="tight")
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
