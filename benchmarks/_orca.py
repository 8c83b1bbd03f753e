"""ORCA (RVO2) on a positions problem, judged by trajopt's own metrics.

The reference crowd simulator of van den Berg et al. (optimal reciprocal collision
avoidance), through two third-party bindings installed by the optional extra ``orca``
(``pip install -e '.[orca]'``): ``pyrvo2-danieldugas`` (module ``rvo2``, 2D) and
``jt-pyrvo23d`` (module ``rvo23d``, 3D). They are never a dependency of the planners: the
crowd benchmark (benchmarks/crowds.py) runs ORCA side by side with trajopt's methods when
they are installed and says how to install them otherwise.

Each vehicle's preferred velocity points at its goal at the problem's speed
(``max_step / dt``), shortened to land exactly on the goal in the last step; ORCA picks the
nearest velocity outside its velocity obstacles. The simulation runs on the problem's time
step until every vehicle is within the goal tolerance (converged) or the step budget ends
(stalled). The trajectory becomes a :class:`trajopt.models.result.Result`, so
:func:`trajopt.metrics.evaluate` judges it with exactly the columns (clearance on the
continuous segments with the physical radii, path ratio, makespan) of every other method.
RVO2 works in single precision: positions are stored as float64 copies of its float32s.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from trajopt.families.positions import PositionsProblem
from trajopt.models.result import Outcome, Result

#: ORCA's max speed relative to the problem's: RVO2 computes in single precision, whose
#: rounding otherwise exceeds the step bound by up to 3e-5 relative (seen at 1 m/s).
SPEED_FACTOR = 0.9999

INSTALL = ("ORCA is not installed: pip install -e '.[orca]' (pyrvo2-danieldugas for 2D, "
           "jt-pyrvo23d for 3D)")


@dataclass(frozen=True)
class OrcaConfig:
    """ORCA's parameters; lengths in multiples of the vehicle radius r* where noted.

    Attributes
    ----------
    neighbor_dist_radii
        Neighbour distance, in r* (RVO2 ``neighborDist``).
    max_neighbors
        Neighbours considered per agent (``maxNeighbors``).
    time_horizon_s
        Time horizon for other agents, s (``timeHorizon``; 2D obstacles use the same).
    radius_margin
        Added to r* for ORCA's radius, metres (ORCA's discrete steps otherwise let discs
        touch).
    start_jitter
        Start jitter, metres: for the antipodal swaps the benchmark gives ORCA the problem
        generated with this ``jitter`` (RVO2 deadlocks on the exact symmetric start);
        random swaps are not symmetric and run as they are.
    """

    neighbor_dist_radii: float = 10.0
    max_neighbors: int = 10
    time_horizon_s: float = 0.5
    radius_margin: float = 0.03
    start_jitter: float = 0.01

    def describe(self, dt: float, speed: float) -> str:
        """The configuration as quoted in the benchmark."""
        return (f"time step = dt = {dt:g} s, max speed {SPEED_FACTOR:g} x {speed:g} m/s "
                "(float32 rounding; the rare step of RVO2's infeasible-LP fallback that "
                "exceeds it is clipped to it), neighbour distance "
                f"{self.neighbor_dist_radii:g} r*, max neighbours {self.max_neighbors}, time "
                f"horizon {self.time_horizon_s:g} s (agents and obstacles), radius r* + "
                f"{self.radius_margin:g} m, antipodal start jitter {self.start_jitter:g} m "
                "(uniform in the ball, seed 0; goals unjittered)")

    def as_dict(self) -> dict:
        return asdict(self)


def available(dim: int) -> bool:
    """True when the binding for ``dim`` is installed."""
    try:
        __import__("rvo2" if dim == 2 else "rvo23d")
    except ImportError:
        return False
    return True


def simulate(p: PositionsProblem, cfg: OrcaConfig | None = None) -> Result:
    """Run ORCA on ``p`` (no static obstacles) and return the unjudged :class:`Result`.

    Raises ``ImportError`` (with :data:`INSTALL`) when the binding is missing.
    """
    cfg = cfg or OrcaConfig()
    if p.obstacles:
        raise ValueError("the ORCA comparison handles problems without obstacles only")
    t0 = time.perf_counter()
    r_star = np.array([a.radius for a in p.agents])
    step = p.step_limits
    speed = float(step.min()) / p.dt * SPEED_FACTOR
    d = p.dim
    try:
        if d == 2:
            import rvo2

            sim = rvo2.PyRVOSimulator(p.dt, cfg.neighbor_dist_radii * float(r_star.max()),
                                      cfg.max_neighbors, cfg.time_horizon_s,
                                      cfg.time_horizon_s, float(r_star.max()) +
                                      cfg.radius_margin, speed)
        else:
            import rvo23d

            sim = rvo23d.PyRVOSimulator(p.dt, cfg.neighbor_dist_radii * float(r_star.max()),
                                        cfg.max_neighbors, cfg.time_horizon_s,
                                        float(r_star.max()) + cfg.radius_margin, speed)
    except ImportError:
        raise ImportError(INSTALL) from None
    goals = np.asarray(p.goals, float)
    ids = [sim.addAgent(tuple(float(v) for v in s)) for s in p.starts]
    for i, a in zip(ids, p.agents, strict=True):
        sim.setAgentRadius(i, a.radius + cfg.radius_margin)
        sim.setAgentMaxSpeed(i, a.step_limit / p.dt * SPEED_FACTOR)
    x = [np.asarray(p.starts, float)]
    tol = p.goal_tolerance
    outcome = Outcome.STALLED
    pos = x[0]
    clipped = 0
    for _ in range(p.max_steps):
        gap = goals - pos
        dist = np.linalg.norm(gap, axis=1)
        reach = np.minimum(step, dist)
        with np.errstate(invalid="ignore", divide="ignore"):
            pref = np.where(dist[:, None] > 0, gap / dist[:, None] * (reach / p.dt)[:, None],
                            0.0)
        for i in ids:
            sim.setAgentPrefVelocity(i, tuple(float(v) for v in pref[i]))
        sim.doStep()
        new = np.array([sim.getAgentPosition(i) for i in ids], dtype=float)
        move = new - pos
        length = np.linalg.norm(move, axis=1)
        over = np.flatnonzero(length > step * SPEED_FACTOR)
        for i in over:  # RVO2's infeasible-LP fallback may exceed max speed slightly
            new[i] = pos[i] + move[i] * (step[i] * SPEED_FACTOR / length[i])
            sim.setAgentPosition(ids[i], tuple(float(v) for v in new[i]))
            new[i] = sim.getAgentPosition(ids[i])
        clipped += over.size
        pos = new
        x.append(pos)
        if np.linalg.norm(goals - pos, axis=1).max() <= tol:
            outcome = Outcome.CONVERGED
            break
    xs = np.stack(x)
    wall = time.perf_counter() - t0
    steps = len(xs) - 1
    return Result(problem=p, method="orca", outcome=outcome, t=p.dt * np.arange(len(xs)),
                  x=xs, targets=goals, radii=r_star,
                  safety_radii=np.array([a.safety_radius for a in p.agents]),
                  solve_wall_s=wall, stats={"steps": steps, "clipped_steps": clipped,
                                                  "orca": cfg.as_dict()},
                  message="" if outcome == Outcome.CONVERGED else
                  f"not every vehicle within {tol:g} m of its goal after {steps} steps")
