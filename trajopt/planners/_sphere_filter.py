"""The ``filter`` mode of the sphere ``relax`` method: reconfigurations of airspace size.

Each step every vehicle takes the projected consensus step towards its virtual leader
(thesis 5.4, u_nom = -dt P_i y^i saturated at tan δ) through the tangent-plane safety
layer of :mod:`trajopt.safety.sphere` (one exact 2-variable QP per vehicle, vectorised),
which keeps every pairwise angle >= β^ij and every cone on the great-circle arcs between
samples by construction. Deadlocks are resolved by two rules:

- **right-hand rule**: a vehicle with a pair constraint ahead (within 60° of its heading)
  turns its nominal step ``turn_deg`` to the right, so head-on and crossing encounters
  pass each other on the same side;
- **boundary following** (as the Bug algorithms): a vehicle that has not come closer to
  its goal for ``ESCALATE`` steps starts following the boundary of whatever blocks it
  (two parked aircraft forming a wedge, a cluster) with it on its left: each step it
  tries headings from 60° left of its last heading turning right in 30° steps (at the
  start: from its goal direction), and takes the first along which the safe step makes
  at least half a step of progress, backing out of a wedge if need be. It leaves the
  boundary once it is a step closer to its goal than where it started following, or
  closer at all with the way to its goal open (no pair constraint within 60° of the goal
  direction and the safe goal step at least 90 % of the nominal one), or after
  ``FOLLOW_MAX`` steps (the boundary of moving aircraft moves: start afresh).

- **detours**: a vehicle that has made no progress for ``DETOUR_AFTER`` steps follows a
  virtual leader placed 8° away in a random direction (seeded, deterministic) for up to
  ``DETOUR_STEPS`` steps, then its goal again: it breaks the loops the rules above can
  fall into (a cycle of boundary following around a cluster).

A run whose vehicles all stop improving their best distance to the goal for ``patience``
steps ends ``stalled`` with the vehicles that have not arrived (a goal enclosed by parked
vehicles cannot be reached: this is bounded by ``patience``, not by ``max_steps``).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from trajopt.core.progress import Progress
from trajopt.families.sphere import SphereProblem
from trajopt.formulations.sphere_step import nominal_step
from trajopt.maths import quaternion as quat
from trajopt.maths.sphere_geometry import angle, normalize
from trajopt.models.network import Network
from trajopt.models.result import Outcome
from trajopt.safety.sphere import (
    PAIR_PAD,
    TangentProgram,
    build_constraints,
    pairs_in_reach,
    rotate_right,
)

#: Steps without improvement after which a vehicle turns harder.
ESCALATE = 20
#: Detours (random virtual leaders) of vehicles that make no progress: after this many
#: steps without progress (and between two detours), this far away, for at most this
#: many steps; the generator's seed (runs are deterministic).
DETOUR_AFTER = 150
DETOUR_ANGLE = math.radians(8.0)
DETOUR_STEPS = 40
DETOUR_SEED = 20121
#: Steps after which a vehicle stops following a boundary (it may start again, afresh).
FOLLOW_MAX = 80
#: Headings of the scan when a vehicle starts following (right of its goal direction)
#: and while it follows (from 60° left of its last heading, turning right), rad.
SCAN_ENTER = np.radians(np.arange(0.0, 360.0, 30.0))
SCAN_FOLLOW = np.radians(np.arange(-60.0, 300.0, 30.0))
#: Progress along a scanned heading (fraction of a full step) that accepts it.
SCAN_ACCEPT = 0.5
#: A vehicle improves when its distance to the goal drops below best * (1 - this).
IMPROVE_REL = 1e-3


def directions_reconfigure(p: SphereProblem, x: np.ndarray, leaders: np.ndarray | None = None,
                           net: Network | None = None) -> np.ndarray:
    """y = gain ((L ⊗ I3) x + x - x_v) for protocol reconfigure, (n, 3); ``leaders`` the
    virtual leaders x_v (default the goals); ``net`` the network of the run, if any
    (:mod:`trajopt.models.network`: its current graph and held values replace L x)."""
    L = p.graph.laplacian if net is None else net
    return p.gain * (L @ x + (x - (p.goals if leaders is None else leaders)))


def scan(prog: TangentProgram, ref: np.ndarray, rows: np.ndarray, length: np.ndarray,
         offsets: np.ndarray) -> np.ndarray:
    """Safe 2-D steps (len(rows), 2) of the scan: headings ``ref`` (len(rows), 2, unit)
    turned right by each of ``offsets`` (rad) in turn; the first along which the safe
    step of ``length`` (len(rows),) makes at least :data:`SCAN_ACCEPT` of it, else the
    best one. All headings are solved in one vectorised call."""
    K, m = offsets.size, rows.size
    heads = np.concatenate([rotate_right(ref, psi) for psi in offsets])      # (K m, 2)
    v = prog.solve(np.tile(length, K)[:, None] * heads, np.tile(rows, K)).reshape(K, m, 2)
    gain = np.einsum("kmd,kmd->km", v, heads.reshape(K, m, 2))
    ok = gain >= SCAN_ACCEPT * length[None]
    pick = np.where(ok.any(axis=0), ok.argmax(axis=0), gain.argmax(axis=0))
    return v[pick, np.arange(m)]


def filter_run(p: SphereProblem, options: dict[str, Any], progress: Progress,
               net: Network | None = None
               ) -> tuple[Outcome, list[np.ndarray], dict[str, Any], str]:
    """Run the filter mode (over the network ``net``, if any); returns (outcome, samples,
    stats, message)."""
    d = p.max_step
    turn0 = math.radians(float(options["turn_deg"]))
    patience = int(options["patience"])
    sep = np.asarray(p.separation, float)
    beta_max = float(sep.max(initial=0.0))
    cones = [(ob.axis, ob.half_angle) for ob in p.obstacles]
    goals = p.goals
    leaders = goals.copy()
    detour = np.zeros(p.n, bool)
    until = np.zeros(p.n, int)
    last_detour = np.full(p.n, -10 ** 9)
    rng = np.random.default_rng(DETOUR_SEED)
    x = p.starts.copy()
    xs = [x]
    best = angle(x, goals)
    last_improve = np.zeros(p.n, int)
    follow = np.zeros(p.n, bool)
    hit = np.zeros(p.n)
    since = np.zeros(p.n, int)
    heading = np.zeros((p.n, 3))
    stats: dict[str, Any] = {"mode": "filter", "filter_time_s": 0.0, "pairs_in_play_max": 0,
                             "rows_per_vehicle_max": 0, "hold_vehicle_steps": 0,
                             "turn_vehicle_steps": 0, "follow_vehicle_steps": 0, "detours": 0,
                             "step_ms_max": 0.0}
    progress.start(p.max_steps, f"{p.name} relax (filter)", target=goals)
    progress.report(0, 0.0, x=x)
    outcome, message = Outcome.STALLED, ""
    for k in range(1, p.max_steps + 1):
        t0 = time.perf_counter()
        dist = angle(x, goals)
        # detours: a vehicle with no progress for DETOUR_AFTER steps follows a virtual
        # leader DETOUR_ANGLE away in a random direction for up to DETOUR_STEPS steps
        start = (~detour & (k - 1 - last_improve >= DETOUR_AFTER)
                 & (k - 1 - last_detour >= DETOUR_AFTER) & (dist > p.goal_tolerance))
        if start.any():
            rows = np.flatnonzero(start)
            t = rng.normal(size=(rows.size, 3))
            t -= np.einsum("ni,ni->n", t, x[rows])[:, None] * x[rows]
            t /= np.linalg.norm(t, axis=1, keepdims=True)
            leaders[rows] = x[rows] * np.cos(DETOUR_ANGLE) + t * np.sin(DETOUR_ANGLE)
            detour[rows], until[rows], last_detour[rows] = True, k + DETOUR_STEPS, k
            follow[rows] = False
            stats["detours"] += int(rows.size)
        done = detour & ((k > until) | (angle(x, leaders) < d))
        detour[done] = False
        leaders[done] = goals[done]
        if net is not None:
            net.step(k - 1, x)
        u_nom, _ = nominal_step(x, directions_reconfigure(p, x, leaders, net), p.dt, d)
        pairs = pairs_in_reach(x, beta_max + 2 * d)
        if len(pairs):
            b = sep[pairs[:, 0], pairs[:, 1]]
            th = angle(x[pairs[:, 0]], x[pairs[:, 1]])
            keep = (b > 0) & (th < b + 2 * d + 1e-9)
            pairs, b = pairs[keep], b[keep]
        else:
            b = np.zeros(0)
        cons = build_constraints(x, pairs, b + PAIR_PAD, cones, d)
        prog = TangentProgram(x, cons, d)
        vn = prog.to2d(u_nom)
        blocked = prog.ahead(vn)
        v = prog.solve(np.where(blocked[:, None], rotate_right(vn, turn0), vn))
        if follow.any():  # leave the boundary: a step closer than the hit point, or the way
            rows = np.flatnonzero(follow)  # to the goal is open (nothing ahead, full step)
            open_way = ~prog.ahead(vn)[rows] & (np.einsum("nk,nk->n", v[rows], vn[rows])
                                                >= 0.9 * np.einsum("nk,nk->n", vn[rows],
                                                                   vn[rows]))
            leave = ((open_way & (dist[rows] < hit[rows])) | (dist[rows] < hit[rows] - d)
                     | (k - since[rows] > FOLLOW_MAX))
            follow[rows[leave]] = False
        enter = (~follow & ((k - 1 - last_improve) >= ESCALATE) & prog.has
                 & (dist > p.goal_tolerance))
        follow |= enter
        hit[enter] = dist[enter]
        since[enter] = k
        if follow.any():
            rows = np.flatnonzero(follow)
            length = np.tan(np.minimum(dist[rows], d))
            goal_dir = vn[rows] / np.maximum(np.linalg.norm(vn[rows], axis=1), 1e-300)[:, None]
            last = np.stack([np.einsum("ni,ni->n", heading[rows], prog.e1[rows]),
                             np.einsum("ni,ni->n", heading[rows], prog.e2[rows])], 1)
            last /= np.maximum(np.linalg.norm(last, axis=1), 1e-300)[:, None]
            new = enter[rows]
            vf = np.empty((rows.size, 2))
            if new.any():
                vf[new] = scan(prog, goal_dir[new], rows[new], length[new], SCAN_ENTER)
            if (~new).any():
                vf[~new] = scan(prog, last[~new], rows[~new], length[~new], SCAN_FOLLOW)
            v[rows] = vf
            moved = np.linalg.norm(vf, axis=1) > 0
            heading[rows[moved]] = (vf[moved, :1] * prog.e1[rows[moved]]
                                    + vf[moved, 1:] * prog.e2[rows[moved]])
            stats["follow_vehicle_steps"] += int(rows.size)
        x_new, st = prog.step(v)
        dt_step = time.perf_counter() - t0
        stats["filter_time_s"] += dt_step
        stats["step_ms_max"] = max(stats["step_ms_max"], 1e3 * dt_step)
        stats["pairs_in_play_max"] = max(stats["pairs_in_play_max"], len(pairs))
        stats["rows_per_vehicle_max"] = max(stats["rows_per_vehicle_max"], st.max_rows)
        stats["hold_vehicle_steps"] += st.holds
        stats["turn_vehicle_steps"] += int(blocked.sum())
        x = x_new
        xs.append(x)
        progress.update()
        progress.report(k, k * p.dt, x=x)
        dist = angle(x, goals)
        if dist.max() <= p.goal_tolerance:
            outcome = Outcome.CONVERGED
            break
        better = dist < best * (1.0 - IMPROVE_REL)
        best = np.minimum(best, dist)
        last_improve[better] = k
        if k - last_improve.max() >= patience:
            late = np.flatnonzero(dist > p.goal_tolerance)
            names = ", ".join(p.agents[i].name for i in late[:8])
            more = f" and {late.size - 8} more" if late.size > 8 else ""
            message = (f"no vehicle came closer to its goal for {patience} steps (step {k}): "
                       f"{late.size} not arrived ({names}{more}), the farthest "
                       f"{math.degrees(float(dist.max())):.3g}° from its goal")
            break
    else:
        message = (f"not within {p.goal_tolerance:g} rad of the goals after {p.max_steps} "
                   f"steps ({int((angle(x, goals) > p.goal_tolerance).sum())} not arrived)")
    progress.close()
    stats["step_ms_mean"] = 1e3 * stats["filter_time_s"] / max(len(xs) - 1, 1)
    return outcome, xs, stats, message


def rotation_phase(p: SphereProblem, x: np.ndarray) -> list[np.ndarray]:
    """The rigid rotation phase (5.6.1): x(k+1) = (I_n ⊗ R) x(k)."""
    rot = p.rotation
    axis = rot.axis if rot.axis is not None else normalize(p.starts.mean(axis=0))
    R = quat.rotation_matrix(quat.from_axis_angle(axis, rot.angle)).T
    out = []
    for _ in range(rot.steps):
        x = normalize(x @ R.T)
        out.append(x)
    return out
