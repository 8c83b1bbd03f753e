"""Eight airliners cross a sector around Frankfurt keeping 5 nmi horizontal separation
(thesis chapter 5.5): planned on the unit sphere, judged on the real Earth.

Run:  python examples/sphere_air_traffic.py
"""

from __future__ import annotations

import trajopt
from trajopt.maths.sphere_geometry import EARTH_RADIUS_M


def main() -> None:
    problem = trajopt.load("atc_frankfurt_sector")
    print(f"{problem.name}: {problem.title}")
    result = trajopt.solve(problem, "relax")
    s = result.summary
    print(f"  status {s['status']}, {s['steps']} steps, {s['solve_wall_s']:.2f} s")
    required_km = problem.separation.max() * EARTH_RADIUS_M / 1000  # angle (rad) -> km
    print(f"  closest approach {s['min_separation_km']:.2f} km "
          f"(required {required_km:.2f} km = 5 nmi)")
    latlon = result.arrays.get("latlon_deg")
    if latlon is not None:
        for i, agent in enumerate(problem.agents):
            (la0, lo0), (la1, lo1) = latlon[0, i], latlon[-1, i]
            print(f"  {agent.name:<10} ({la0:7.3f}, {lo0:7.3f}) -> ({la1:7.3f}, {lo1:7.3f}) deg")


if __name__ == "__main__":
    main()
