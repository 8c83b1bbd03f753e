"""Appendix A.6.1: one AR.Drone visits four waypoints and returns; the path is retimed by
toppra and flown by a PID per axis on the double integrator.

Run:  python examples/tracking_waypoints.py
"""

from __future__ import annotations

import numpy as np

import trajopt


def main() -> None:
    problem = trajopt.load("track_a61_waypoints")
    print(f"{problem.name}: {problem.title}")
    result = trajopt.solve(problem)  # the tracking family's method: plan -> toppra -> PID
    s = result.summary
    print(f"  status {s['status']}, flight {result.t[-1]:.1f} s")
    print(f"  tracking RMSE {s['tracking_rmse'] * 100:.2f} cm, "
          f"max error {s['tracking_max_error'] * 100:.2f} cm")
    start, end = result.x[0, 0], result.x[-1, 0]
    print(f"  returned within {np.linalg.norm(end - start) * 100:.2f} cm of the start "
          "(thesis: 1.6 cm)")


if __name__ == "__main__":
    main()
