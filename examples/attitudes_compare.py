"""Thesis 4.5.5: three spacecraft reach attitude consensus while keeping their cameras out
of each other's thruster plumes; solved by the Q-CAC relaxation and by the Ipopt NLP.

Run:  python examples/attitudes_compare.py [--record att.rrd]
"""

from __future__ import annotations

import argparse

import numpy as np

import trajopt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="att_4_5_5_consensus_plumes")
    ap.add_argument("--record", help="write a Rerun recording of both methods")
    args = ap.parse_args()

    problem = trajopt.load(args.problem)
    print(f"{problem.name}: {problem.title}")
    results = trajopt.compare(problem)
    for r in results:
        s = r.summary
        q_end = r.q[-1]  # (n, 4) unit quaternions, scalar-last [x, y, z, w]
        print(f"  {r.method:<6} {s['status']:<8} cone margin {s['min_cone_margin_deg']:.2f} deg"
              f"  consensus error {s['consensus_error_deg']:.3f} deg  {s['solve_wall_s']:.2f} s")
        print(f"         final q of spacecraft 1: {np.round(q_end[0], 4)}")
    if args.record:
        from trajopt.record import record_results

        record_results(results, path=args.record, stream=False)
        print(f"wrote {args.record}")


if __name__ == "__main__":
    main()
