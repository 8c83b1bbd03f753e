"""Method ``consensus`` of the positions family: the protocol alone, no avoidance.

Propagates the file's protocol (3.2.2, 3.2.3, 3.4.1, 3.4.2, or the log-scaled 3.4.12 /
3.4.13) with every step saturated at the agent's step bound (r*/2 by default). It is the
baseline the avoiding methods are measured against; collisions it meets are reported, not
avoided. A tour (waypoints) is flown leg by leg, as by ``relax``: when every agent is within
``goal_tolerance`` of its leg goal the next leg begins, with the protocol's step index
restarted; ``max_steps`` is the budget of the whole tour.

With a ``[network]`` table (:mod:`trajopt.models.network`) every step uses the graph of that step
and the values each agent last received; a rendezvous or formation then has no consensus
value known in advance, and the run has converged when the team agrees
(:func:`trajopt.models.network.agreement`) within ``goal_tolerance``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from trajopt.core.progress import Progress
from trajopt.families.positions import PositionsProblem, consensus_targets
from trajopt.maths import consensus as cs
from trajopt.models import network as nw
from trajopt.models.result import Outcome, Result
from trajopt.planners import Method, register

#: Protocols whose consensus value must survive saturation (see consensus.saturate_team).
TEAM_SATURATED = ("rendezvous", "formation")
#: Protocols without a set-point: under a network, the team only has to agree.
AGREEMENT = TEAM_SATURATED


def consensus_velocity(p: PositionsProblem, net: nw.Network | None = None) -> cs.Velocity:
    """The protocol of ``p`` as a function ``u(x, k)`` (metres per second); with ``net``
    the Laplacian terms use the network's graph and held values of its current step."""
    L = p.graph.laplacian if net is None else net
    x_off = p.offsets
    x_d = p.goals
    eps = p.gain
    b = p.bias
    # lambda_2 is an eigenvalue problem of the n x n Laplacian (tens of seconds, not
    # interruptible, at n = 2000): only the log-scaled laws use it
    lam2 = p.graph.lambda2 if p.log_scaled else 0.0
    if p.protocol == "rendezvous":
        return lambda x, k: cs.rendezvous(L, x, b)
    if p.protocol == "formation":
        return lambda x, k: cs.formation(L, x, x_off, b)
    # The log-scaled laws (3.4.12)/(3.4.13) already carry dt in their gain: their u is the
    # step itself (thesis section 3.4.5, step 10), so it is divided by dt here to give the
    # velocity that simulate() integrates. The relax method uses the same reading.
    if p.protocol == "leader_follower":
        if p.log_scaled:
            return lambda x, k: cs.leader_follower_log(L, x, x_off, k, p.dt, p.eta, p.beta,
                                                       eps, lam2) / p.dt
        return lambda x, k: cs.leader_follower(L, x, x_off, eps, b)
    if p.protocol == "leaderless":
        if p.log_scaled:
            return lambda x, k: cs.leaderless_log(L, x, x_off, x_d, k, p.dt, p.eta, p.beta,
                                                  eps, lam2) / p.dt
        return lambda x, k: cs.leaderless(L, x, x_off, x_d, eps, b)
    raise ValueError(f"unknown protocol {p.protocol}")


def run(p: PositionsProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Consensus protocol alone (no avoidance)."""
    t0 = time.perf_counter()
    target = consensus_targets(p)
    net = nw.make(p.network, p.graph.adjacency, p.starts)
    agree = net is not None and p.protocol in AGREEMENT
    progress.start(p.max_steps, f"{p.name} consensus",
                   target=target if p.n_legs == 1 else None)
    progress.report(0, 0.0, x=p.starts)
    xs = np.array([p.starts], float)
    leg_done = np.full(p.n_legs, -1)
    converged = False
    for m in range(p.n_legs):
        leg = p.leg(m)
        k0 = xs.shape[0] - 1  # samples so far, before this leg

        def on_step(k: int, x: np.ndarray, k0: int = k0) -> None:  # x is sample k0 + k + 1
            progress.update()
            progress.report(k0 + k + 1, (k0 + k + 1) * p.dt, x=x)

        u = consensus_velocity(leg, net)

        def networked(x: np.ndarray, k: int, k0: int = k0, u: cs.Velocity = u) -> np.ndarray:
            net.step(k0 + k, x)  # the messages of this step, then the protocol
            return u(x, k)

        part, converged = cs.simulate(
            u if net is None else networked, xs[-1], dt=p.dt, step_limits=p.step_limits,
            max_steps=p.max_steps - k0, target=None if agree else consensus_targets(leg),
            tol=p.goal_tolerance, on_step=on_step,
            team_saturation=p.protocol in TEAM_SATURATED,
            until=(lambda x, off=leg.offsets: nw.agreement(x, off)[1] <= p.goal_tolerance)
            if agree else None,
        )
        xs = np.concatenate([xs, part[1:]])
        if agree:  # settled is not enough: the team must have agreed
            target, spread = nw.agreement(xs[-1], leg.offsets)
            converged = spread <= p.goal_tolerance
        if not converged:
            break
        leg_done[m] = xs.shape[0] - 1
    progress.close()
    wall = time.perf_counter() - t0
    steps = xs.shape[0] - 1
    why = net.diagnosis(names=[a.name for a in p.agents]) if agree and not converged else ""
    return Result(
        problem=p, method="consensus",
        outcome=Outcome.CONVERGED if converged else Outcome.STALLED,
        t=np.arange(xs.shape[0]) * p.dt, x=xs, targets=target, radii=p.radii,
        safety_radii=p.safety_radii, solve_wall_s=wall,
        stats={"steps": steps, "legs": p.n_legs, "legs_done": int((leg_done >= 0).sum()),
               **({} if net is None else {"network": dict(net.stats)})},
        arrays={"leg_done": leg_done},
        message="" if converged else f"not within {p.goal_tolerance:g} m of the targets "
        f"after {steps} steps" + (f" (leg {int((leg_done >= 0).sum()) + 1} of {p.n_legs})"
                                  if p.n_legs > 1 else "") + (f"; {why}" if why else ""),
    )


#: The method (found by :data:`trajopt.planners.METHODS`).
METHOD = register(Method(
    "positions", "consensus", run, defaults={}, priority=50, avoids=False,
    description="consensus protocol alone, steps saturated at r*/2, no avoidance",
    network=True))
