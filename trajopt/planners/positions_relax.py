"""Method ``relax`` of the positions family: consensus with Q-CAC avoidance (Algorithm 1).

Every step (thesis Algorithm 1 and section 3.4.5):

1. the protocol of the file (3.2.2, 3.2.3, 3.4.1, 3.4.2 or the log-scaled 3.4.12/3.4.13)
   gives each vehicle a desired step, bounded so that ``0 < |u| <= r*/2`` (Steps 8-9);
2. conflicts are detected where ``D^ij <= r_i + r_j + margin`` now or in the look-ahead
   (the protocol propagated ``look_ahead`` steps without avoidance, x_c of Algorithm 1)
   and classified (simple / head-on / cross-path, :mod:`trajopt.maths.conflicts`); static
   obstacles within a vehicle's safety radius give a cone on the vector to their nearest
   point;
3. each vehicle whose desired direction violates a cone gets the nearest admissible unit
   direction (:func:`trajopt.formulations.positions_qcac.choose_direction`: closed forms, else the
   SOC/LMI program through the conic backend) and keeps its step length (Step 7);
4. the team moves (Step 10).

The cones act on the current obstacle vectors, which is what makes the step safe: with
``phi >= pi/2`` both vehicles of a detected pair move without approaching each other, so
their distance cannot shrink on the continuous segment; an undetected pair closes by at
most ``s_i + s_j <= E_i + E_j`` (when E >= r*/2, the thesis's condition). A vehicle with no
admissible direction holds still for the step (counted as ``blocked``).

Modes: ``centralized`` computes all vehicles from one stored state and moves them together;
``decentralized`` lets each vehicle in turn sense the others within ``sensing_range`` (their
current positions and last motion), decide, and move at once.

Tours (``PositionsProblem.legs``) are flown leg by leg: when every vehicle is within
``goal_tolerance`` of its leg goal, the next leg's goals become x_d / x_off and the
protocol's step index (the k of the log-scaled gain) restarts.

Networks: with a ``[network]`` table (:mod:`trajopt.models.network`) the protocol (1. above)
uses each step's graph and the values each vehicle last received (the look-ahead too, with
the same held values); avoidance senses the others directly and is not affected by it. A
rendezvous or formation then converges when the team agrees within ``goal_tolerance``.

Protocol scaling: the log-scaled protocols already carry dt in their gain, so their ``u``
is the step itself (Step 10: x(t + dt) = x(t) + u(t)); the plain protocols are velocities
and the step is ``dt u``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from trajopt.core.errors import ProblemError
from trajopt.core.progress import Progress
from trajopt.families.positions import PositionsProblem, consensus_targets
from trajopt.formulations.positions_qcac import choose_direction
from trajopt.maths import conflicts as cf
from trajopt.maths import consensus as cs
from trajopt.models import network as nw
from trajopt.models.geometry import box_gaps, nearest_point, obstacle_bounds
from trajopt.models.result import Guarantee, Outcome, Result
from trajopt.planners import Method, check_range, check_solver, register
from trajopt.planners._boundary import _STILL, BoundaryFollowing, _unit_or_none
from trajopt.planners._targets import check_goals as _check_goals
from trajopt.planners._targets import fitted_safety_radii as _fitted_safety_radii
from trajopt.planners._targets import front_end, no_path, unreached
from trajopt.planners.positions_consensus import (
    AGREEMENT,
    TEAM_SATURATED,
    consensus_velocity,
)
from trajopt.safety.positions import SafetyFilter

#: Queueing behind the front end's paths (option ``queue``, :meth:`_Planner.queue`): two
#: vehicles whose desired directions are within QUEUE_DEG and that are closer than their
#: safety radii plus QUEUE_STEPS steps each queue; a leader whose last step was shorter
#: than QUEUE_MOVING of its desired step is held itself, and nobody queues behind it
#: (tuned on the fig. 3.28 room and the warehouse, front-end seeds 0 and 100-109).
QUEUE_DEG = 60.0
QUEUE_STEPS = 2.0
QUEUE_MOVING = 0.1
DEFAULTS: dict[str, Any] = {
    "solver": "superscs",
    "form": "soc",
    "mode": "centralized",
    "sensing_range": 0.0,
    "look_ahead": 2,
    "phi_deg": 90.0,
    "mu": 1.5,
    "margin": 0.0,
    "psi_deg": 15.0,
    "head_on_deg": 10.0,
    "fast_path": True,
    "swap": True,
    "stall_steps": 200,
    "trap_deg": 90.0,
    "safety_layer": True,
    "queue": True,             # [sampling]: queue behind a vehicle ahead on the same heading
}
def _check_options(o: dict[str, Any]) -> None:
    def bad(key: str, msg: str, fix: str) -> ProblemError:
        return ProblemError(msg, field=f"method.relax.{key}", fix=fix)

    if o["mode"] not in ("centralized", "decentralized"):
        raise bad("mode", f"'{o['mode']}' is not a mode", "centralized or decentralized")
    if o["form"] not in ("soc", "lmi"):
        raise bad("form", f"'{o['form']}' is not a form", "soc or lmi")
    if not 90.0 <= o["phi_deg"] < 180.0:
        raise bad("phi_deg", f"is {o['phi_deg']:g}; the no-approach guarantee needs "
                  "phi >= 90 deg (thesis: phi >= pi/2)", "use 90 <= phi_deg < 180")
    if not o["mu"] > 1.0:
        raise bad("mu", f"is {o['mu']:g}; mu I + G is positive definite only for mu > 1",
                  "use mu > 1, e.g. 1.5")
    if o["look_ahead"] < 0:
        raise bad("look_ahead", "must be >= 0", "e.g. look_ahead = 2")
    if o["margin"] < 0 or o["sensing_range"] < 0:
        raise bad("margin", "margin and sensing_range must be >= 0", "use >= 0")


def _desired_steps(p: PositionsProblem, velocity: cs.Velocity, x: np.ndarray, k: int,
                   limits: np.ndarray | None = None) -> np.ndarray:
    """Bounded desired steps (n, d), metres (Steps 8-9); ``limits`` is ``p.step_limits``
    (passed in to avoid rebuilding it every step)."""
    limits = p.step_limits if limits is None else limits
    step = p.dt * velocity(x, k)  # the log-scaled laws' u is a step: velocity() divides it
    if p.protocol in TEAM_SATURATED:
        return cs.saturate_team(step, limits)
    return cs.saturate(step, limits)


def _units(steps: np.ndarray, limits: np.ndarray) -> list[np.ndarray | None]:
    """:func:`_unit_or_none` of every row of ``steps`` (n, d), at once."""
    n = np.linalg.norm(steps, axis=1)
    moving = n > _STILL * np.maximum(limits, 1e-300)
    u = steps / np.where(moving, n, 1.0)[:, None]
    return [u[i] if moving[i] else None for i in range(len(steps))]


class _Planner(BoundaryFollowing):
    """State shared by the steps of one run."""

    def __init__(self, p: PositionsProblem, o: dict[str, Any],
                 net: nw.Network | None = None) -> None:
        self.p, self.o, self.net = p, o, net
        self.phi = np.deg2rad(o["phi_deg"])
        self.r = p.safety_radii if o.get("fitted_radii") is None else o["fitted_radii"]
        self.limits = p.step_limits
        self.init_following(p.n, p.dim)
        self.set_leg(p.leg(0))
        self.x = p.starts
        self.last = np.zeros((p.n, p.dim))  # every vehicle's last step, metres
        self.stats: dict[str, Any] = {
            "avoidance_attempts": 0, "conic_solves": 0, "closed_form": 0, "blocked": 0,
            "simple": 0, "head_on": 0, "cross_path": 0, "obstacle_cones": 0,
            "boundary_following": 0}

    def steer_to(self, goals: np.ndarray) -> None:
        """Steer to the sub-goals ``goals`` (n, d) of the sampling front end from now on
        (:class:`trajopt.frontends.sampling.SubGoals`): each vehicle follows its sub-goal as the
        thesis's single vehicle follows its virtual leader (section 3.5.5), by the goal
        term ``eps (x_d - x)`` of (3.4.2) with x_d its sub-goal. The graph's coupling
        term is left out: the vehicles' paths differ, so there is no formation for it to
        hold, and a sub-goal moving on would pull every neighbour back. Boundary
        following carries on."""
        from dataclasses import replace

        from trajopt.models.problem import GraphSpec, frozen_array

        agents = tuple(replace(a, goal=frozen_array(g), offset=None)
                       for a, g in zip(self.p.agents, goals, strict=True))
        leg = replace(self.p, agents=agents, legs=(), protocol="leaderless",
                      log_scaled=False, graph=GraphSpec(adjacency=np.zeros((self.p.n,) * 2)))
        self.velocity = consensus_velocity(leg)
        self.target = consensus_targets(leg)

    def set_leg(self, leg: PositionsProblem) -> None:
        """Steer to the goals of ``leg`` (a :meth:`PositionsProblem.leg`) from now on;
        boundary following starts afresh."""
        self.velocity = consensus_velocity(leg, self.net)
        self.target = consensus_targets(leg)
        self.sense[:] = 0
        self.hit[:] = np.inf

    # -- detection ----------------------------------------------------------------------
    def predicted(self, x: np.ndarray, k: int) -> list[np.ndarray]:
        """x_c: the protocol propagated ``look_ahead`` steps without avoidance."""
        out, xc = [], x
        for m in range(self.o["look_ahead"]):
            xc = xc + _desired_steps(self.p, self.velocity, xc, k + m, self.limits)
            out.append(xc)
        return out

    def pairs(self, x: np.ndarray, future: list[np.ndarray], r: np.ndarray | None = None,
              speeds: np.ndarray | None = None) -> list[tuple[int, int]]:
        """Pairs within r_i + r_j + margin now or in ``future``; point vehicles (zero
        radii and margin) have no extent and never conflict.

        With ``speeds`` (desired step lengths, metres), a pair in which one vehicle is
        slower than ``cf.SLOW_RATIO`` times the other (a static partner) is detected on
        the current positions only. The look-ahead is for two vehicles closing on each
        other; against a static one it only widens the cone's reach, by look_ahead
        steps, until a gap narrower than about 2 (r_i + r_j + look_ahead s) between two
        parked vehicles cannot be entered. Safety does not need it: an undetected pair
        closes by at most s_i + s_j <= r* in a step and is detected at the next one.
        """
        r = self.r if r is None else r
        m = self.o["margin"]
        found = {(i, j) for i, j, _ in cf.detect(x, r, m) if r[i] + r[j] + m > 0}
        ahead: set[tuple[int, int]] = set()
        for xc in future:
            ahead |= {(i, j) for i, j, _ in cf.detect(xc, r, m) if r[i] + r[j] + m > 0}
        if speeds is not None:
            ahead = {(i, j) for i, j in ahead - found
                     if not cf.slow_pair(speeds[i], speeds[j])}
        return sorted(found | ahead)

    def queue(self, x: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """The desired steps (n, d) after queueing, while the vehicles follow the front
        end's sub-goals (centralized mode, option ``queue``).

        The sub-goal paths of vehicles that share a window or an aisle converge onto one
        line, and Q-CAC, which keeps a step's length and turns it, sends the vehicles that
        meet there sideways: long detours (6-7 % over the shortest path in the 4-vehicle
        room). Here, of two vehicles heading the same way (desired directions within
        QUEUE_DEG) closer than r_i + r_j + QUEUE_STEPS (s_i + s_j), the one behind along
        their mean heading scales its step by (D - r_i - r_j) / (QUEUE_STEPS (s_i + s_j))
        (down to 0 at the conflict distance): it waits instead of swerving. Not behind a
        leader that is held itself (its last step shorter than QUEUE_MOVING of its desired
        one): a queue behind a blocked vehicle could never move. Avoidance is unchanged --
        Q-CAC and the safety layer still decide every step -- so this shortens paths and
        cannot make a collision."""
        out = steps.copy()
        s = np.linalg.norm(steps, axis=1)
        u = steps / np.maximum(s, 1e-300)[:, None]
        reach = QUEUE_STEPS * self.limits
        n = self.p.n
        for i in range(n):
            for j in range(i + 1, n):
                if s[i] <= 0 or s[j] <= 0 or u[i] @ u[j] < np.cos(np.deg2rad(QUEUE_DEG)):
                    continue
                keep = self.r[i] + self.r[j] + reach[i] + reach[j]
                dvec = x[j] - x[i]
                D = float(np.linalg.norm(dvec))
                if D >= keep:
                    continue
                mean = u[i] + u[j]
                back = i if dvec @ mean > 0 else j
                front = j if back == i else i
                if np.linalg.norm(self.last[front]) < QUEUE_MOVING * s[front]:
                    continue  # a leader that is itself held: no queue behind it
                # the follower's closing speed along the line to the leader is cut so
                # that the gap does not shrink below where it is
                f = max(0.0, (D - self.r[i] - self.r[j]) / (reach[i] + reach[j]))
                out[back] = out[back] * min(1.0, f)
        return out

    def _far_obstacles(self, xi: np.ndarray, thr: float) -> np.ndarray:
        """Per obstacle: whether its axis-aligned bounding box (``ob.bounds()``) is farther
        than ``thr`` (plus a 1e-9 m slack) from ``xi`` -- one vectorised test instead of a
        call per obstacle. The box holds the obstacle, so an obstacle it clears is farther
        than ``thr`` too (it would get no cone); the others are measured by
        :func:`nearest_point`."""
        if not hasattr(self, "_bounds"):
            self._bounds = obstacle_bounds(self.p.obstacles, self.p.dim)
        lo, hi = self._bounds
        return box_gaps(xi, xi, lo, hi) > thr + 1e-9

    def obstacle_cones(self, av: cf.Avoidance, xi: np.ndarray, i: int, reach: float) -> None:
        clear = getattr(self, "line_clear", None)  # sampling front end: trajopt.frontends.sampling
        if clear is not None and clear[i]:
            reach = 0.0  # its line to its sub-goal keeps r* + E: no look-ahead widening
        thr = self.r[i] + self.o["margin"] + reach
        far = self._far_obstacles(xi, thr)
        for ob, skip in zip(self.p.obstacles, far, strict=True):
            if skip:
                continue
            q, dist = nearest_point(xi, ob)
            if dist <= thr and dist > 0:
                av.add((q - xi) / dist, self.phi, "obstacle")
                self.stats["obstacle_cones"] += 1

    # -- decision -----------------------------------------------------------------------
    def choose(self, av: cf.Avoidance, sense: int):
        return choose_direction(av.v, av.ws, av.phis, fast_path=self.o["fast_path"],
                                solver=self.o["solver"], mu=self.o["mu"],
                                form=self.o["form"], sense=sense)

    def direct(self, av: cf.Avoidance, step: np.ndarray, i: int) -> np.ndarray:
        """The step of vehicle ``i`` after avoidance (same length, admissible direction).

        In 2D, a vehicle held by two or more cones of other vehicles or obstacles (a swap
        half-space does not hold: it only says which side to pass on) whose nearest
        admissible direction turns more than ``trap_deg`` from its desired one is trapped
        in a concave pocket of safety regions; it then applies the counter-clockwise rule
        -- the first admissible direction turning counter-clockwise -- and keeps it
        (boundary following) until its desired direction is admissible again at a point
        closer to its target than where it began (the leave rule of Bug2, which prevents
        returning into the pocket).

        The others move, so the point where following began may have been closer than any
        point of the boundary that remains. A vehicle whose heading has turned a full
        circle while following has been round the boundary once: it then leaves within a
        step of the closest point it met on the way (the leave rule of Bug1), which ends
        the endless circling the Bug2 rule alone would give.
        """
        out = self._steer(av, step, i)
        if self.sense[i]:
            self._circuit(i, out)
        return out

    def _steer(self, av: cf.Avoidance, step: np.ndarray, i: int) -> np.ndarray:
        length = float(np.linalg.norm(step))
        gap = float(np.linalg.norm(self.x[i] - self.target[i]))
        planar = self.p.dim == 2
        if self.sense[i]:
            self.keep_or_leave(av, i, gap)
        if av.v is None or not av.ws:
            return step if not self.sense[i] or av.v is None else length * av.v
        choice = self.choose(av, int(self.sense[i]) if planar else 0)
        if choice.how == "free":
            return length * choice.v
        holding = sum(kind != "swap" for kind in av.kinds)
        if planar and self.sense[i] == 0 and holding >= 2 and choice.v is not None and \
                float(choice.v @ av.v) < np.cos(np.deg2rad(self.o["trap_deg"])):
            self._start_following(i, gap)
            choice = self.choose(av, 1)
        self.stats["avoidance_attempts"] += 1
        self.stats["conic_solves"] += choice.conic_solves
        if choice.how.startswith("closed_form"):
            self.stats["closed_form"] += 1
        if choice.v is None:
            self.stats["blocked"] += 1
            return np.zeros_like(step)
        return length * choice.v

    def resolve(self, x: np.ndarray, v: list, pairs: list[tuple[int, int]],
                speeds: np.ndarray) -> list[cf.Avoidance]:
        psi = np.deg2rad(self.o["psi_deg"])
        head = np.deg2rad(self.o["head_on_deg"])
        avs, counts = cf.resolve(x, v, pairs, self.phi, psi=psi, head_on_angle=head,
                                 swap=self.o["swap"], speeds=speeds)
        for kk, c in counts.items():
            self.stats[kk] += c
        return avs

    def centralized(self, x: np.ndarray, k: int, x_prev: np.ndarray | None = None
                    ) -> np.ndarray:
        self.x = x
        self.last = np.zeros_like(x) if x_prev is None else x - x_prev
        steps = _desired_steps(self.p, self.velocity, x, k, self.limits)
        if self.o.get("queue", True) and getattr(self, "line_clear", None) is not None \
                and self.p.n > 1:
            steps = self.queue(x, steps)
            future = [x + m * steps for m in range(1, self.o["look_ahead"] + 1)]
        else:
            future = self.predicted(x, k)
        speeds = np.linalg.norm(steps, axis=1)
        pairs = self.pairs(x, future, speeds=speeds)
        v = _units(steps, self.limits)
        avs = self.resolve(x, v, pairs, speeds)
        out = steps.copy()
        # a vehicle in no pair, not following a boundary and without obstacles keeps its
        # desired step (what direct() would return); only the others are decided
        busy = set(np.flatnonzero(self.sense)) | {i for pr in pairs for i in pr}
        for i in range(self.p.n) if self.p.obstacles else sorted(busy):
            av = avs[i]
            if av.v is not None:
                self.obstacle_cones(av, x[i], i, self.o["look_ahead"] * self.limits[i])
            out[i] = self.direct(av, steps[i], i)
        return x + out

    def decentralized(self, x: np.ndarray, x_prev: np.ndarray, k: int) -> np.ndarray:
        # from the communicated x(k)
        steps = _desired_steps(self.p, self.velocity, x, k, self.limits)
        last = x - x_prev
        cur = x.copy()
        self.x = cur
        self.last = last
        rng = self.o["sensing_range"] or 2 * (self.r.max() + self.limits.max()) * (
            1 + self.o["look_ahead"])
        last_v = _units(last, self.limits)
        last_s = np.linalg.norm(last, axis=1)
        margin = self.o["margin"]
        for i in range(self.p.n):
            close = np.linalg.norm(cur - cur[i], axis=1) <= rng
            close[i] = False
            near = np.flatnonzero(close)
            if not near.size and not self.sense[i] and not self.p.obstacles:
                cur[i] = cur[i] + steps[i]  # nothing to avoid: what direct() would return
                continue
            # its conflicts (0 = itself, 1.. = the sensed), now and in the look-ahead with
            # everyone's motion extrapolated (the others' last steps)
            thr = self.r[i] + self.r[near] + margin
            hit = np.linalg.norm(cur[i] - cur[near], axis=1) <= thr
            ahead = np.zeros_like(hit)
            for m in range(1, self.o["look_ahead"] + 1):
                ahead |= np.linalg.norm((cur[i] + m * steps[i]) - (cur[near] + m * last[near]),
                                        axis=1) <= thr
            si = float(np.linalg.norm(steps[i]))
            ahead &= ~cf.slow_pair(si, last_s[near])  # see pairs()
            mine = [(0, 1 + int(a)) for a in np.flatnonzero((hit | ahead) & (thr > 0))]
            if not mine and not self.sense[i] and not self.p.obstacles:
                cur[i] = cur[i] + steps[i]
                continue
            xs = cur[np.concatenate([[i], near])]
            vs = [_unit_or_none(steps[i], self.limits[i])] + [last_v[j] for j in near]
            speeds = np.concatenate([[si], last_s[near]])
            av = self.resolve(xs, vs, mine, speeds)[0]
            if av.v is not None:
                self.obstacle_cones(av, cur[i], i, self.o["look_ahead"] * self.limits[i])
            cur[i] = cur[i] + self.direct(av, steps[i], i)
        return cur


def run(p: PositionsProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Consensus with Q-CAC avoidance (thesis chapter 3, Algorithm 1). ``options`` are
    resolved, so :func:`validate` has checked them and the goals."""
    t0 = time.perf_counter()
    sub, front = front_end(p)
    if front is not None and not front.ok:
        return no_path(p, "relax", front, t0)
    targets = [consensus_targets(p.leg(m)) for m in range(p.n_legs)]
    layer = options["safety_layer"]
    target = targets[-1]
    fitted = _fitted_safety_radii(p, targets, options["margin"]) if layer else None
    net = nw.make(p.network, p.graph.adjacency, p.starts)
    agree = net is not None and p.protocol in AGREEMENT
    pl = _Planner(p, {**options, "fitted_radii": fitted}, net)
    # the layer keeps the kept radii (r* + E for a margin, r* for a detection width)
    guard = SafetyFilter(p.kept_radii, p.step_limits, p.obstacles, mode=options["mode"]) \
        if layer else None
    xs = [p.starts.astype(float)]
    step_ms: list[float] = []
    still = 0
    outcome = Outcome.STALLED
    message = ""
    leg, k0 = 0, 0  # current leg and the step at which it began
    leg_done = np.full(p.n_legs, -1)  # sample index at which each leg was done
    progress.start(p.max_steps, f"{p.name} relax", target=target if p.n_legs == 1 else None)
    progress.report(0, 0.0, x=xs[0])  # live states for --stream (trajopt.core.progress)
    for k in range(p.max_steps):
        ts = time.perf_counter()
        x = xs[-1]
        if sub is not None:
            goals, changed = sub.update(x)
            pl.line_clear = sub.clear
            if changed.any() or k == 0:
                pl.steer_to(goals)
        if net is not None:
            net.step(k, x)  # this step's graph and messages, before the protocol
        if options["mode"] == "centralized":
            x_new = pl.centralized(x, k - k0, xs[-2] if len(xs) > 1 else None)
        else:
            x_new = pl.decentralized(x, xs[-2] if len(xs) > 1 else x, k - k0)
        if guard is not None:
            x_new = x + guard.filter(x, x_new - x)
        step_ms.append(1e3 * (time.perf_counter() - ts))
        xs.append(x_new)
        progress.update()
        progress.report(k + 1, (k + 1) * p.dt, x=x_new)
        if agree:
            target, spread = nw.agreement(x_new, p.offsets)
            arrived = spread <= p.goal_tolerance
        else:
            arrived = np.linalg.norm(x_new - targets[leg], axis=1).max() <= p.goal_tolerance
        if arrived:
            leg_done[leg] = k + 1
            if leg == p.n_legs - 1:
                outcome = Outcome.CONVERGED
                break
            leg, k0 = leg + 1, k + 1
            pl.set_leg(p.leg(leg))
        moved = np.linalg.norm(x_new - x, axis=1) > _STILL * pl.limits
        still = 0 if moved.any() or k == 0 else still + 1
        if still >= options["stall_steps"]:
            message = f"deadlock: no vehicle moved for {still} steps"
            break
    progress.close()
    X = np.array(xs)
    steps = X.shape[0] - 1
    if outcome != Outcome.CONVERGED and not message:
        message = unreached(X[-1], target if agree else targets[leg], p.goal_tolerance,
                            steps)
    if outcome != Outcome.CONVERGED and agree:
        why = net.diagnosis(names=[a.name for a in p.agents])
        message += f"; {why}" if why else ""
    if outcome != Outcome.CONVERGED and p.n_legs > 1:
        message += f"; stopped in leg {leg + 1} of {p.n_legs}"
    stats = dict(pl.stats)
    if net is not None:
        stats["network"] = dict(net.stats)
    if guard is not None:
        stats.update(safety_qp_solves=guard.stats["qp_solves"],
                     safety_scaled=guard.stats["scaled_groups"],
                     safety_stopped=guard.stats["stopped_groups"],
                     safety_width_fitted=int((fitted < p.safety_radii).sum()))
    if front is not None:
        stats.update(front.stats(), subgoals_advanced=sub.advanced,
                     subgoals_backtracked=sub.backtracked)
    stats.update(steps=steps, solver=options["solver"], mode=options["mode"],
                 legs=p.n_legs, legs_done=int((leg_done >= 0).sum()),
                 step_ms_mean=float(np.mean(step_ms)) if step_ms else 0.0,
                 step_ms_max=float(np.max(step_ms)) if step_ms else 0.0)
    return Result(problem=p, method="relax", outcome=outcome, t=np.arange(X.shape[0]) * p.dt,
                  x=X, targets=target, radii=p.radii, safety_radii=p.safety_radii,
                  solve_wall_s=time.perf_counter() - t0, stats=stats,
                  arrays={"step_ms": np.array(step_ms), "leg_done": leg_done},
                  message=message)


def validate(p: PositionsProblem, options: dict[str, Any]) -> None:
    """Reject what relax cannot run with, before any work (``trajopt check`` and every
    solve call it): bad option values, a solver that is not there, targets too close."""
    _check_options(options)
    for key, lo, hi, example in (("look_ahead", 0, 50, 2), ("psi_deg", 0.0, 90.0, 15.0),
                                 ("head_on_deg", 0.0, 90.0, 10.0), ("trap_deg", 0.0, 180.0, 90.0),
                                 ("stall_steps", 1, 10**7, 200)):
        check_range("relax", options, key, lo=lo, hi=hi, example=example)
    check_solver("relax", options, cones=["soc"] if options["form"] == "soc" else ["psd"])
    for m in range(p.n_legs):
        _check_goals(p, consensus_targets(p.leg(m)), options["margin"],
                     "goal" if m == p.n_legs - 1 else f"waypoints[{m}]",
                     options["safety_layer"])


#: The method (found by :data:`trajopt.planners.METHODS`).
METHOD = register(Method(
    "positions", "relax", run, defaults=DEFAULTS, priority=10,
    description="consensus with Q-CAC avoidance (thesis Algorithm 1): per-step cone "
    "programs, closed forms as fast path",
    validate=validate, network=True, guarantee=Guarantee.KEPT_RADII))
