"""Method ``crowd`` of the positions family: goal-directed steps through the safety layer,
for dense teams (crowd swaps) where the thesis's consensus + Q-CAC takes long detours.

Every step:

1. each vehicle's desired step points straight at its target, at full speed
   (``max_step``), shortened to land exactly on the target;
2. a vehicle with another vehicle ahead within ``look_ahead`` steps that it closes on turns
   its desired step by ``turn_deg`` to the right (a consistent right-hand rule: two
   vehicles meeting head-on pass left shoulder to left shoulder, and a crowd converging on
   one point circulates counter-clockwise instead of jamming); in 3D "right" is
   ``g x z`` for the goal direction ``g`` (about the x axis for a vertical ``g``);
3. a vehicle that has not come closer to its target for ``stuck_steps`` steps turns by
   ``unstick_deg`` instead until it makes progress again (the deadlock breaker): to the
   right in centralized mode (a jam turns together), away from its neighbours in
   decentralized mode (``unstick_side``); a vehicle counts as stuck only with another
   vehicle or an obstacle within the layer's reach and more than two steps from its
   target, and its progress restarts when it arrives;
4. the safety layer (:class:`trajopt.safety.positions.SafetyFilter`, in the mode of the
   option ``mode``) gives the nearest steps that keep every pair and obstacle apart on
   the whole segment at the **kept radii** (``problem.kept_radii``: r* + E where the
   file's E is a kept margin, the default; r* where it is the thesis's detection width).
   In centralized mode a sidestep costs ``1 + lateral_weight`` times a slow-down of the
   same size in the layer's QP in 2D (default 0 since the random swaps at r* + E: waiting
   made them longer and slower) and ``1 + lateral_weight_3d`` in 3D (default 0);
   ``speed_spread`` spreads the cruise speeds over the team;
5. centralized: the QP weighs each vehicle's term by its distance to go in
   ``yield_steps`` cruise steps (between :data:`MIN_WEIGHT` and 1), so that a vehicle at
   or near its target is pushed aside by one still travelling rather than pushing back
   (dense random swaps at r* + E froze with near-goal vehicles pressing straight at a
   traveller between them and their targets);
6. decentralized: a vehicle of smaller weight (item 5) in the way of a neighbour (ahead
   of it, before its target, nearer its line than their kept distance) makes way: its
   desired step is a full step across the neighbour's heading (with only its half of
   every pair's room, a vehicle resting on its target is a wall to a traveller);
7. decentralized: the layer slides (``slide``: a vehicle pinned by its contacts takes the
   step of most progress within its half-planes instead of the nearest, often zero, one),
   the breaker waits ``stuck_steps_decentralized`` steps, and every rule uses only the
   neighbours within ``sensing_range`` (0: automatic; at least the layer's reach, else
   rejected).

Every QP's outcome is counted (``safety_qp_outcomes``) and, when any was not plainly
solved, said in the run's message with how it was used (``safety_qp_fallbacks``: the
decentralized programs, when OSQP gave no usable point).

Tours (``PositionsProblem.legs``) are flown leg by leg, as by ``relax``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from trajopt.core.errors import ProblemError
from trajopt.core.progress import Progress
from trajopt.families.positions import PositionsProblem, consensus_targets
from trajopt.models.result import Guarantee, Outcome, Result
from trajopt.planners import Method, check_range, register
from trajopt.planners._targets import _close_pairs, check_goals, unreached
from trajopt.safety.positions import SafetyFilter, reach_of

DEFAULTS: dict[str, Any] = {
    "mode": "centralized",
    "turn_deg": 12.0,
    "look_ahead": 4.0,
    "stuck_steps": 20,
    "unstick_deg": 60.0,
    "stall_steps": 400,
    "lateral_weight": 0.0,
    "lateral_weight_3d": 0.0,
    "speed_spread": 0.0,
    "yield_steps": 4.0,
    "unstick_side": "auto",
    "slide": 0.5,
    "stuck_steps_decentralized": 50,
    "back_away": True,
    "sensing_range": 0.0,
}

#: The smallest weight :meth:`_Crowd.weights` gives (a vehicle at its target): small
#: enough that a vehicle still travelling pushes it aside, large enough to keep the QP's
#: objective well conditioned (weights 0.05 to 1, eigenvalues 0.05 to 3 with the 2D
#: lateral weight).
MIN_WEIGHT = 0.05


#: The deadlock breaker does not turn a vehicle within this many cruise steps of its
#: target (:meth:`_Crowd._desired`).
NO_UNSTICK_STEPS = 2.0


#: Decentralized: a vehicle stuck for this many times ``stuck_steps_decentralized`` steps
#: backs away from its neighbours (:meth:`_Crowd._back_away`) ...
BACK_AWAY_FROM = 2
#: ... until this many times, when its counter starts afresh.
BACK_AWAY_UNTIL = 4


#: The safety layer's OSQP settings in 3D, over its defaults
#: (:data:`trajopt.safety.positions.QP_SETTINGS`). (In 2D they took 41 to 45 % fewer
#: iterations on the random swaps of 300 at r* + E, but froze the random swap of 1000:
#: within a tolerance of 1e-3 absolute plus 1e-3 relative an answer can miss an exact
#: row of a pair in contact, and the repair then scales the whole jam, some 900
#: vehicles, to a standstill, every step.) With ``lateral_weight_3d`` = 0 the QP's
#: objective is the identity and its rows unit normals, in step-bound units: Ruiz
#: equilibration has nothing to even out (without it the antipodal 3D crowd of 100 took
#: as many iterations, and each set-up a fifth less work), and a tolerance of 1e-3 stays
#: within the clearance the QP asks for beyond the exact rows (2e-3 of a step): a quarter
#: fewer iterations for the same plan (79 steps, path ratio 1.24), the rare answer short
#: of the exact rows being scaled back by the layer's repair as always. In 2D (lateral
#: weight 2) the scaling pays for itself: without it, 28 % more iterations.
QP_SETTINGS_3D = {"scaling": 0, "eps_abs": 1e-3, "eps_rel": 1e-3}


def _check_options(o: dict[str, Any]) -> None:
    def bad(key: str, msg: str, fix: str) -> ProblemError:
        return ProblemError(msg, field=f"method.crowd.{key}", fix=fix)

    if o["mode"] not in ("centralized", "decentralized"):
        raise bad("mode", f"'{o['mode']}' is not a mode", "centralized or decentralized")
    if o["unstick_side"] not in ("auto", "free", "right"):
        raise bad("unstick_side", f"'{o['unstick_side']}' is not a side",
                  "auto, free or right")
    if not 0.0 <= o["turn_deg"] < 90.0:
        raise bad("turn_deg", f"is {o['turn_deg']:g}", "use 0 <= turn_deg < 90 degrees")
    if not 0.0 <= o["unstick_deg"] <= 180.0:
        raise bad("unstick_deg", f"is {o['unstick_deg']:g}", "use 0 <= unstick_deg <= 180")
    if o["look_ahead"] < 0 or o["stuck_steps"] < 1 or o["stall_steps"] < 1:
        raise bad("look_ahead", "look_ahead must be >= 0, stuck_steps and stall_steps >= 1",
                  "e.g. look_ahead = 4, stuck_steps = 20")


def _right(g: np.ndarray) -> np.ndarray:
    """Unit "right" of each unit direction (n, d): 2D (g_y, -g_x); 3D g x z, or g x x for
    a (nearly) vertical g."""
    if g.shape[1] == 2:
        return np.stack([g[:, 1], -g[:, 0]], axis=1)
    # g x z = (g_y, -g_x, 0); g x x = (0, g_z, -g_y), written out (np.cross's own cost)
    vertical = (np.linalg.norm(g[:, :2], axis=1) < 1e-3)[:, None]
    zero = np.zeros(len(g))
    r = np.where(vertical, np.stack([zero, g[:, 2], -g[:, 1]], axis=1),
                 np.stack([g[:, 1], -g[:, 0], zero], axis=1))
    return r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-300)


def _check_decentralized(p: PositionsProblem, o: dict[str, Any], reach: float) -> None:
    """Reject the decentralized options ``crowd`` cannot run with: a ``slide`` outside
    [0, 1], a ``stuck_steps_decentralized`` below 1, a ``back_away`` that is not a
    boolean, and a ``sensing_range`` (metres)
    shorter than ``reach``, the distance within which the safety layer must see every
    neighbour that can meet this step (any shorter, and a vehicle could step into one it
    does not see)."""
    for key, lo, hi, example in (("slide", 0.0, 1.0, 0.5),
                                 ("stuck_steps_decentralized", 1, 10**7, 50),
                                 ("sensing_range", 0.0, 1e6, 0.0)):
        check_range("crowd", o, key, lo=lo, hi=hi, example=example)
    if not isinstance(o["back_away"], bool):
        raise ProblemError(f"is {o['back_away']!r}", field="method.crowd.back_away",
                           fix="true or false")
    rng = o["sensing_range"]
    if o["mode"] == "decentralized" and rng and rng < reach:
        raise ProblemError(
            f"is {rng:g} m, shorter than the safety layer's reach {reach:.4g} m "
            "(twice the largest kept radius and step: a neighbour closer than that can "
            "meet a vehicle this step, so the vehicle must sense it)", file=p.source,
            field="method.crowd.sensing_range",
            fix=f"use sensing_range >= {reach:.4g}, or 0 (automatic)")


class _Crowd:
    """State of one run: targets, progress counters, the safety layer."""

    def __init__(self, p: PositionsProblem, o: dict[str, Any]) -> None:
        self.p, self.o = p, o
        decentral = o["mode"] == "decentralized"
        self.s = p.step_limits
        self.r = p.kept_radii  # r* + E (a kept margin) or r* (detection width)
        lateral = o["lateral_weight_3d" if p.starts.shape[1] == 3 else "lateral_weight"]
        self.guard = SafetyFilter(self.r, self.s, p.obstacles, mode=o["mode"],
                                  lateral_weight=lateral,
                                  qp_settings=QP_SETTINGS_3D if p.starts.shape[1] == 3
                                  else None,
                                  slide=o["slide"] if decentral else 0.0)
        #: steps without progress before the breaker turns (decentralized: its own count)
        self._stuck_steps = o["stuck_steps_decentralized" if decentral else "stuck_steps"]
        # cruise speeds spread over [1 - speed_spread, 1] (golden-ratio sequence), so that
        # vehicles bound for one point do not all arrive there together
        self.speed = 1.0 - o["speed_spread"] * ((np.arange(p.n) * 0.6180339887498949) % 1.0)
        self.best = np.full(p.n, np.inf)
        self.stuck = np.zeros(p.n, int)
        self.stats = {"turned": 0, "unstuck": 0, "made_way": 0}
        if decentral:
            self.stats["backed_away"] = 0
        #: closing on a vehicle ahead counts within this distance, metres
        self._ahead = 2 * float(self.r.max()) + o["look_ahead"] * 2 * float(self.s.max())
        self._cruise = self.s * self.speed  # full step of each vehicle, metres
        self._progress = 0.1 * self.s  # closer by this counts as progress, metres
        self._turn = np.deg2rad(o["turn_deg"])
        self._unstick = np.deg2rad(o["unstick_deg"])
        #: the breaker turns away from the neighbours (``free``), or to the right (the
        #: default of centralized mode, whose jams turn together; ``auto``: by mode)
        side = o["unstick_side"]
        self._free_unstick = side == "free" or (side == "auto" and o["mode"] == "decentralized")
        #: the k-d tree's radius, and the layer's (a little more: its own test is exact);
        #: decentralized with a ``sensing_range``: what a vehicle senses, no more (the
        #: right-hand rule's look-ahead is cut to it)
        self._search = max(self._ahead, self.guard.reach())
        if decentral and o["sensing_range"]:
            self._search = float(o["sensing_range"])
            self._ahead = min(self._ahead, self._search)
        self._guard_sq = (self.guard.reach() * (1 + 1e-9)) ** 2

    def set_targets(self, target: np.ndarray) -> None:
        self.target = target
        self.best[:] = np.inf
        self.stuck[:] = 0

    def desired(self, x: np.ndarray, near: np.ndarray | None = None) -> np.ndarray:
        """Desired steps (n, d), metres (items 1-3 of the module docstring); ``near`` as
        for :meth:`_closing_ahead` (default: searched here)."""
        return self._desired(x, self.near(x) if near is None else near)[0]

    def _desired(self, x: np.ndarray, near: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`desired`, and the squared distances (P,) of the pairs ``near``."""
        gap = self.target - x
        dist = np.linalg.norm(gap, axis=1)
        here = dist <= 1e-12
        g = gap / np.where(here, 1.0, dist)[:, None]
        length = np.minimum(dist, self._cruise)
        # progress counters for the deadlock breaker
        better = dist < self.best - self._progress
        # a vehicle at its target starts afresh: pushed off it later, its way back is
        # progress (with the best ever, 0, it would never be, and the breaker's turn
        # would circle it round its target at one step's distance for ever)
        self.best = np.where(here, np.inf, np.where(better, dist, self.best))
        self.stuck = np.where(better | here, 0, self.stuck + 1)
        angle = np.zeros(len(x))
        ahead, sq = self._closing_ahead(x, g, length, near)
        # a vehicle with no other vehicle or obstacle within the layer's reach is not
        # stuck: its straight step is safe and comes closer (a turn only delays it)
        crowded = np.zeros(len(x), bool)
        close = sq <= self._guard_sq
        crowded[np.compress(close, near, axis=0).ravel()] = True
        if self.guard.pieces.count:
            crowded[self.guard.obstacle_rows(x)[0]] = True
        self.stuck[~crowded] = 0
        angle[ahead] = self._turn
        # not within two steps of the target: from a distance d between one and about
        # 1.25 steps a turn of 60 deg comes closer by less than the progress, and at
        # d = one step not at all (an equilateral triangle), so a stuck vehicle whose
        # turned steps pass would circle its target for ever
        stuck = (self.stuck >= self._stuck_steps) & (dist > NO_UNSTICK_STEPS * self._cruise)
        angle[stuck] = self._unstick
        self.stats["turned"] += int(ahead.sum())
        self.stats["unstuck"] += int(stuck.sum())
        angle[dist <= length] = 0.0  # the last step lands on the target
        side = _right(g)
        push = None
        if self._free_unstick and stuck.any():
            push = self._away(x, near, sq, close)
            side[stuck] = self._free_side(push, g, stuck, side)
        v = np.cos(angle)[:, None] * g + np.sin(angle)[:, None] * side
        if push is not None and self.o["mode"] == "decentralized" and self.o["back_away"]:
            self._back_away(push, stuck, v)
        u = length[:, None] * v
        if self.o["mode"] == "decentralized" and self.o["yield_steps"] and close.any():
            self._make_way(x, g, dist, length, np.compress(close, near, axis=0), u)
        return u, sq

    def _make_way(self, x: np.ndarray, g: np.ndarray, dist: np.ndarray, length: np.ndarray,
                  ij: np.ndarray, u: np.ndarray) -> None:
        """Decentralized yielding (item 6 of the module docstring), in place on the
        desired steps ``u`` (n, d): vehicle a makes way for a neighbour b within the
        layer's reach (the pairs ``ij``) when a's weight (:meth:`weights`) is below b's
        and a is ahead of b (``(x_a - x_b) . g_b > 0``): its desired step becomes a full
        cruise step across b's heading, away from b's line (the sum over every such b,
        nearer ones counting more), when a is in b's way (ahead of b, before b's target,
        nearer b's line than their kept distance). What a uses of b is what it senses: b's position
        and heading."""
        w = np.clip(dist / (self.o["yield_steps"] * self._cruise), MIN_WEIGHT, 1.0)
        acc = np.zeros_like(x)
        for a, b in ((ij[:, 0], ij[:, 1]), (ij[:, 1], ij[:, 0])):
            r = x.take(a, axis=0) - x.take(b, axis=0)
            gb = g.take(b, axis=0)
            along = np.einsum("kd,kd->k", r, gb)
            perp = r - along[:, None] * gb
            pn = np.linalg.norm(perp, axis=1)
            R = self.r[a] + self.r[b]
            # a is in b's way: ahead of b and closer to b's path (the segment from x_b
            # to b's target) than the pair's kept distance (beyond the target it is
            # not: targets are kept apart, and a vehicle resting on its target next to
            # b's made way and came back in turn, for ever)
            t = np.minimum(along, dist[b])
            off = np.linalg.norm(r - t[:, None] * gb, axis=1)
            way = ((along > 0) & (off < R) & (w[a] < w[b]) & (length[b] > 0))
            if not way.any():
                continue
            a, r, gb, perp, pn = a[way], r[way], gb[way], perp[way], pn[way]
            flat = pn <= 1e-9 * np.linalg.norm(r, axis=1)  # right on b's line: b's right
            perp = np.where(flat[:, None], _right(gb), perp / np.where(flat, 1.0, pn)[:, None])
            wt = 1.0 / np.maximum(np.einsum("kd,kd->k", r, r), 1e-300)
            for k in range(x.shape[1]):
                acc[:, k] += np.bincount(a, perp[:, k] * wt, len(x))
        an = np.linalg.norm(acc, axis=1)
        ys = an > 0
        self.stats["made_way"] += int(ys.sum())
        u[ys] = acc[ys] * (self._cruise[ys] / an[ys])[:, None]

    def _back_away(self, push: np.ndarray, stuck: np.ndarray, v: np.ndarray) -> None:
        """Decentralized, in place on the unit desired directions ``v`` (n, d): a vehicle
        stuck for :data:`BACK_AWAY_FROM` to :data:`BACK_AWAY_UNTIL` times
        ``stuck_steps_decentralized`` steps backs away from its neighbours (along
        ``push``, :meth:`_away`), then its counter starts afresh. Within its halves a
        vehicle in a core of travellers in contact has only outward steps, and turning
        never loosens the core; a rim vehicle that backs away gives its neighbours room."""
        k = self.stuck
        n_push = np.linalg.norm(push, axis=1)
        back = stuck & (k >= BACK_AWAY_FROM * self._stuck_steps) & (n_push > 0)
        if not back.any():
            return
        v[back] = push[back] / n_push[back, None]
        self.stats["backed_away"] += int(back.sum())
        self.stuck[back & (k >= BACK_AWAY_UNTIL * self._stuck_steps)] = 0

    def _away(self, x: np.ndarray, near: np.ndarray, sq: np.ndarray, close: np.ndarray
              ) -> np.ndarray:
        """``-sum (x_j - x_i) / |x_j - x_i|^2`` over each vehicle's neighbours within the
        layer's reach (the pairs ``near`` where ``close``), (n, d), 1/metres: away from
        them, the nearer counting more."""
        ij = np.compress(close, near, axis=0)
        i, j = ij[:, 0], ij[:, 1]
        rel = (x.take(j, axis=0) - x.take(i, axis=0)) / np.maximum(sq[close], 1e-300)[:, None]
        push = np.zeros_like(x)
        for k in range(x.shape[1]):
            push[:, k] = np.bincount(j, rel[:, k], len(x)) - np.bincount(i, rel[:, k], len(x))
        return push

    def _free_side(self, push: np.ndarray, g: np.ndarray, stuck: np.ndarray,
                   right: np.ndarray) -> np.ndarray:
        """The unit directions (S, d) across the goal direction, away from the
        neighbours within the layer's reach, of the ``stuck`` vehicles (S of them): the
        part across ``g`` of ``push`` (:meth:`_away`); ``right`` where that vanishes. A
        jammed vehicle turned always to its right presses into the neighbours on that
        side (in decentralized mode, where each keeps only its half of every pair's room,
        a whole jam of 40 froze so)."""
        push, gs = push[stuck], g[stuck]
        across = push - np.einsum("kd,kd->k", push, gs)[:, None] * gs
        nrm = np.linalg.norm(across, axis=1)
        ok = nrm > 1e-9 * np.linalg.norm(push, axis=1)
        return np.where(ok[:, None], across / np.where(ok, nrm, 1.0)[:, None], right[stuck])

    def _closing_ahead(self, x: np.ndarray, g: np.ndarray, length: np.ndarray,
                       near: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vehicles with another within ``look_ahead`` steps ahead that they close on
        (n,), and the squared distances of the pairs ``near`` (P, 2), the pairs (i < j)
        closer than :meth:`_reach` (or more)."""
        n, d = x.shape
        out = np.zeros(n, bool)
        if n < 2 or not len(near):
            return out, np.zeros(len(near))
        i, j = np.ascontiguousarray(near.T)
        # row gathers with take (several times faster than fancy indexing, same values)
        rel = x.take(j, axis=0) - x.take(i, axis=0)  # x_j - x_i
        sq = np.einsum("kd,kd->k", rel, rel)
        reach = self._ahead
        if reach <= 0:
            return out, sq
        # along each one's direction: a = rel . g_i (j ahead of i when > 0), b = rel . g_j
        a = np.einsum("kd,kd->k", rel, g.take(i, axis=0))
        b = np.einsum("kd,kd->k", rel, g.take(j, axis=0))
        li, lj = length[i], length[j]
        # closing is symmetric: rel . (v_i - v_j) > 0 for i towards j and j towards i
        ok = (li * a - lj * b > 0) & (sq <= reach * reach)
        out[i[ok & (a > 0) & (li > 0)]] = True
        out[j[ok & (b < 0) & (lj > 0)]] = True
        return out, sq

    def near(self, x: np.ndarray) -> np.ndarray:
        """The pairs (P, 2), i < j, closer than the look-ahead reach or the safety
        layer's: one k-d tree search a step serves both."""
        if len(x) < 2:
            return np.zeros((0, 2), int)
        return cKDTree(x).query_pairs(self._search, output_type="ndarray")

    def weights(self, x: np.ndarray) -> np.ndarray | None:
        """The QP's weight of each vehicle (n,) (item 5 of the module docstring): its
        distance to go in ``yield_steps`` of its cruise step, within [MIN_WEIGHT, 1];
        None when ``yield_steps`` is 0."""
        k = self.o["yield_steps"]
        if not k:
            return None
        dist = np.linalg.norm(self.target - x, axis=1)
        return np.clip(dist / (k * self._cruise), MIN_WEIGHT, 1.0)

    def step(self, x: np.ndarray) -> np.ndarray:
        near = self.near(x)
        u_des, sq = self._desired(x, near)
        # the layer gets the pairs within its reach (and a hair more: its test is exact)
        return x + self.guard.filter(x, u_des, np.compress(sq <= self._guard_sq, near, axis=0),
                                     weights=self.weights(x))


def run(p: PositionsProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Goal-directed crowd planner (module docstring); ``options`` resolved and checked by
    :func:`validate` (once, before the run: :func:`trajopt.planners.resolve_options`)."""
    t0 = time.perf_counter()
    targets = [consensus_targets(p.leg(m)) for m in range(p.n_legs)]
    from trajopt.planners._targets import front_end, no_path

    sub, front = front_end(p)  # [sampling]: the targets become moving sub-goals
    if front is not None and not front.ok:
        return no_path(p, "crowd", front, t0)
    pl = _Crowd(p, options)
    leg = 0
    pl.set_targets(targets[0])
    xs = [p.starts.astype(float)]
    step_ms: list[float] = []
    leg_done = np.full(p.n_legs, -1)
    outcome, message, still = Outcome.STALLED, "", 0
    progress.start(p.max_steps, f"{p.name} crowd",
                   target=targets[0] if p.n_legs == 1 else None)
    progress.report(0, 0.0, x=xs[0])
    for k in range(p.max_steps):
        ts = time.perf_counter()
        x = xs[-1]
        if sub is not None:
            pl.target, changed = sub.update(x)
            pl.best[changed] = np.inf  # progress is measured to the new sub-goal
        x_new = pl.step(x)
        step_ms.append(1e3 * (time.perf_counter() - ts))
        xs.append(x_new)
        progress.update()
        progress.report(k + 1, (k + 1) * p.dt, x=x_new)
        if np.linalg.norm(x_new - targets[leg], axis=1).max() <= p.goal_tolerance:
            leg_done[leg] = k + 1
            if leg == p.n_legs - 1:
                outcome = Outcome.CONVERGED
                break
            leg += 1
            pl.set_targets(targets[leg])
        moved = np.linalg.norm(x_new - x, axis=1) > 1e-9 * pl.s
        still = 0 if moved.any() else still + 1
        if still >= options["stall_steps"]:
            message = f"deadlock: no vehicle moved for {still} steps"
            break
    progress.close()
    X = np.array(xs)
    steps = X.shape[0] - 1
    if outcome != Outcome.CONVERGED and not message:
        message = unreached(X[-1], targets[leg], p.goal_tolerance, steps)
    stats = dict(pl.stats)
    if front is not None:
        stats.update(front.stats(), subgoals_advanced=sub.advanced,
                     subgoals_backtracked=sub.backtracked)
    g = pl.guard.stats
    outcomes = dict(sorted(pl.guard.outcomes.items()))
    note = _outcome_note(outcomes, g["qp_fallbacks"])
    if note:
        message = f"{message}; {note}" if message else note
    stats.update(steps=steps, mode=options["mode"], legs=p.n_legs,
                 legs_done=int((leg_done >= 0).sum()), safety_qp_solves=g["qp_solves"],
                 safety_qp_outcomes=outcomes, safety_qp_fallbacks=g["qp_fallbacks"],
                 safety_qp_setups=pl.guard.session.setups,
                 safety_qp_iterations=pl.guard.session.iterations,
                 safety_scaled=g["scaled_groups"], safety_stopped=g["stopped_groups"],
                 step_ms_mean=float(np.mean(step_ms)) if step_ms else 0.0,
                 step_ms_max=float(np.max(step_ms)) if step_ms else 0.0)
    return Result(problem=p, method="crowd", outcome=outcome, t=np.arange(X.shape[0]) * p.dt,
                  x=X, targets=targets[-1], radii=p.radii, safety_radii=p.safety_radii,
                  solve_wall_s=time.perf_counter() - t0, stats=stats,
                  arrays={"step_ms": np.array(step_ms), "leg_done": leg_done},
                  message=message)


def _outcome_note(outcomes: dict[str, int], fallbacks: int) -> str:
    """The message's account of the safety layer's QPs when any was not plainly solved
    (empty otherwise): every outcome with its count, and how each was used."""
    if set(outcomes) <= {"optimal"}:
        return ""
    total = sum(outcomes.values())
    parts = ", ".join(f"{v} {k}" for k, v in outcomes.items())
    note = f"safety layer QPs: {total} ({parts})"
    if outcomes.get("infeasible"):
        note += f"; {outcomes['infeasible']} infeasible with the clearance buffer were " \
                "solved again without it"
    if outcomes.get("max_iter"):
        note += f"; {outcomes['max_iter']} at the iteration limit gave their last iterate, " \
                "made exact by the repair"
    if fallbacks:
        note += f"; {fallbacks} without a usable point took the decentralized fallback"
    return note


def validate(p: PositionsProblem, options: dict[str, Any],
             targets: list[np.ndarray] | None = None) -> None:
    """Reject what ``crowd`` cannot run with: bad options, targets closer than the
    physical radii sum (they cannot both be occupied). ``targets``: each leg's, when the
    caller has them already (the protocol's equilibrium is a linear solve)."""
    _check_options(options)
    _check_decentralized(p, options, reach_of(p.kept_radii, p.step_limits))
    for key, lo, hi, example in (("look_ahead", 0.0, 100.0, 4.0), ("stuck_steps", 1, 10**7, 20),
                                 ("stall_steps", 1, 10**7, 400),
                                 ("lateral_weight", 0.0, 1e6, 0.0),
                                 ("yield_steps", 0.0, 1e6, 4.0),
                                 ("lateral_weight_3d", 0.0, 1e6, 0.0)):
        check_range("crowd", options, key, lo=lo, hi=hi, example=example)
    check_range("crowd", options, "speed_spread", lo=0.0, hi=1.0, hi_open=True, example=0.0)
    kept = p.kept_radii
    for m in range(p.n_legs):
        target = consensus_targets(p.leg(m)) if targets is None else targets[m]
        what = "goal" if m == p.n_legs - 1 else f"waypoints[{m}]"
        check_goals(p, target, 0.0, what, True)
        for i, j, d in _close_pairs(target, kept, strict=True)[:1]:
            raise ProblemError(
                f"targets of '{p.agents[i].name}' and '{p.agents[j].name}' are {d:.4g} m "
                f"apart, closer than the sum of their kept radii r* + E = "
                f"{kept[i] + kept[j]:.4g} m (E is a kept margin), so crowd cannot place both",
                file=p.source, field=f"agents[{j}].{what}",
                fix=f"move the {what.split('[')[0]}s at least r*_i + E_i + r*_j + E_j apart, "
                "lower team.safety, or declare team.safety_meaning = \"detection\"")


#: The method (found by :data:`trajopt.planners.METHODS`).
METHOD = register(Method(
    "positions", "crowd", run, defaults=DEFAULTS, priority=30,
    description="goal-directed steps with a right-hand rule through the separating "
    "half-space safety layer (OSQP): collision-free for any E, for dense crowds",
    validate=validate, guarantee=Guarantee.KEPT_RADII))
