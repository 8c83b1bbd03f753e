"""Method ``relax`` of the attitudes family: consensus + decentralised Q-CAC (thesis CURR).

Each step ``k`` (sections 4.4.1-4.4.4, "first way" with look-ahead β):

1. The consensus reference ``p`` (offset-removed attitudes, :mod:`..formulations.
   attitudes_consensus`) is propagated up to step ``k + β`` by the SDP-synthesised
   ``P = Λ (L ⊗ I4)`` (real PSD cones; Clarabel by default). For protocol
   ``independent`` the reference is each spacecraft's goal. With a ``[network]`` table
   (:mod:`trajopt.models.network`) reference step m uses the graph of step m and the reference
   values each spacecraft last received (range: between the spacecraft's positions).
2. Spacecraft ``i`` takes as guidance ``q_N = q_off^i ⊗ p^i(k+s)`` for the largest
   ``s <= β`` whose attitude is safe against the obstacle vectors predicted for ``k + 2``
   (``q_safe`` of 4.4.4; the largest ``s`` when none is).
3. Every spacecraft solves its own convex program (:mod:`..formulations.attitudes_qcac`):
   torque ``τ(k)`` out, dynamics (4.3.4), rate/torque bounds and one cone (4.4.14) per
   active obstacle vector, found by ray-sphere intersection (4.4.3) from the other
   spacecraft's attitudes predicted two steps ahead; plume cones ramp in continuously and
   the plume's owner keeps its plume off the other cameras
   (:mod:`..formulations.attitudes_plumes`, docs/attitudes.md "Why relax does not give
   up"). A program that fails goes down the fallback chain :data:`FALLBACKS`, ending in
   braking at full torque; every rung is counted in ``stats["fallback_steps"]``.
4. The bodies are propagated with (4.3.1)/(4.3.3) (the attitude renormalised, 4.6).

The run ends ``converged`` when every spacecraft is within the goal tolerance of its target
at rest, ``stalled`` when the team stops moving short of it or the step budget runs out
(a cone can make a target unreachable: the cones are hard, the targets soft, 4.5.4), and
``infeasible`` only when the motion just committed enters a cone although the whole
fallback chain was tried (no admissible manoeuvre found; the message names the cone).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from trajopt.backends import get_backend
from trajopt.core.progress import Progress
from trajopt.families.attitudes import AttitudesProblem
from trajopt.formulations import attitudes_cones as cones_mod
from trajopt.formulations import attitudes_consensus as ac
from trajopt.formulations import attitudes_plumes as pl
from trajopt.formulations import attitudes_qcac as qcac_prog
from trajopt.maths import quaternion as qt
from trajopt.models import dynamics as dyn
from trajopt.models import network as nw
from trajopt.models.result import Guarantee, Outcome, Result
from trajopt.planners import Method, check_range, check_solver, register

DEFAULTS: dict[str, Any] = {
    "look_ahead": 2,  #: β of 4.4.4, steps
    "mode": "normalize",  #: "normalize" (4.6) or "norm_constraint" (4.4.2)
    "cone_form": "soc",  #: "soc" or "lmi" for (4.4.14)
    "solver": "clarabel",  #: conic backend (needs PSD cones for the SDP)
    "time_constant": 3.0,  #: s, of the tracking program's rate command
    "margin_deg": 1.0,  #: planning margin added to every keep-out angle, degrees
    "reference_rate": 0.8,  #: reference turn-rate bound as a fraction of max_rate
    "mu_margin": 0.1,  #: mu = 1 + cos(angle) + mu_margin in (4.4.14)
    "rest_rate": 1e-3,  #: rad/s: "at rest" for convergence
    "stall_steps": 40,  #: steps without motion before a run is declared stalled
    "anticipation": 1.0,  #: plume rays are also met with a sphere this many times larger
    "braking": 1.5,  #: keep-out angles grow by this times the stopping angles (0 = off)
    "plume_zone": 1.5,  #: plume cones ramp in from a miss distance of this many radii
    "plume_sharing": "auto",  #: "on": plume owners keep plumes off cameras too; "auto":
    # on unless the protocol is "independent" (4.5.4: no cooperation), "off"
    "backup": True,  #: commit a step only if braking the whole team from it stays clear
    "consensus": "auto",  #: "sdp" (4.4.1), "closed_form" (no solver), "auto": the SDP
    # unless its step could overshoot (dt gain max(L_ii + k_i) > 1) or n > 8 (cost)
    "detour_deg": 30.0,  #: deg: a team at rest short of its targets turns each spacecraft
    # a cone holds this far around it (0 = off; docs/attitudes.md, "Detours")
    "detour_after": 10,  #: steps at rest before a detour
    "detour_steps": 40,  #: steps a detour's guidance is held
}

#: A camera within this margin (rad) of a cone is blocked by it (a detour candidate).
_BLOCKED = float(np.radians(5.0))
#: Plume rays are met with a sphere this many times larger when looking for what holds a
#: spacecraft: a cone about to switch on holds it as much as one that is on.
_DETOUR_INFLATE = 1.5


def _detours(p: AttitudesProblem, geo: cones_mod.ConeGeometry, q: np.ndarray,
             targets: np.ndarray, angle: float, tries: np.ndarray,
             held_by: np.ndarray | None = None) -> dict[int, np.ndarray]:
    """Detour guidance (spacecraft -> attitude (4,)) for a team at rest at ``q`` (n, 4)
    short of ``targets``: every spacecraft away from its target that is held by a cone
    within :data:`_BLOCKED` of its margin (plume rays met with a sphere
    :data:`_DETOUR_INFLATE` times larger) is guided to its attitude turned by ``angle``
    (rad) about an axis that slides it around that cone instead of pressing on it: the
    cone's obstacle vector when it holds the spacecraft's camera (the camera keeps its
    angle to it), the line of sight to the camera's owner when it holds the spacecraft's
    plume (the ray keeps its miss distance). The sense is the one that brings the attitude
    nearer its target, the other one on every second try (``tries[i]``, counted here).
    A spacecraft no cone is that near to is held by the cone whose backup check last
    braked it (``held_by[i]``, -1 for none), if any.
    Safety does not rest on it: the programs and the backup check judge every step."""
    err = qt.angle_between(q, targets)
    m = geo.margins(q, _DETOUR_INFLATE)  # a cone about to switch on holds as one that is on
    out: dict[int, np.ndarray] = {}
    for i in np.flatnonzero(err > p.goal_tolerance):
        held = ((geo.i == i) | ((geo.j == i) & geo.plume)) & ~geo.attitude & (m < _BLOCKED)
        if held.any():
            c = int(np.argmin(np.where(held, m, np.inf)))
        elif held_by is not None and held_by[i] >= 0 and not geo.attitude[held_by[i]]:
            c = int(held_by[i])
        else:
            continue
        cone = p.cones[c]
        axis = cones_mod.obstacle_vector(p, cone, q, _DETOUR_INFLATE)
        if axis is None and cone.i == i:
            continue
        if cone.i != i:  # i's plume holds another camera
            axis = p.spacecraft[cone.i].position - p.spacecraft[i].position
        if axis is None or not np.linalg.norm(axis) > 0:
            continue
        turns = [qt.normalize(qt.multiply(qt.from_axis_angle(axis, sign * angle), q[i]))
                 for sign in (1.0, -1.0)]
        gap = [float(qt.angle_between(t, targets[i])) for t in turns]
        pick = int(np.argmin(gap)) ^ int(tries[i] % 2)
        tries[i] += 1
        out[int(i)] = turns[pick]
    return out

CONSENSUS = ("auto", "sdp", "closed_form")
#: "auto" uses the SDP for at most this many spacecraft (its cost grows with n).
_SDP_MAX_N = 8

MODES = ("normalize", "norm_constraint")
CONE_FORMS = ("soc", "lmi")


def _check(options: dict[str, Any]) -> None:
    from trajopt.core.errors import ProblemError

    if options["mode"] not in MODES:
        raise ProblemError(f"mode '{options['mode']}' is unknown", field="method.relax.mode",
                           fix="one of: " + ", ".join(MODES))
    if options["cone_form"] not in CONE_FORMS:
        raise ProblemError(f"cone_form '{options['cone_form']}' is unknown",
                           field="method.relax.cone_form", fix="one of: soc, lmi")
    if options["plume_sharing"] not in ("auto", "on", "off"):
        raise ProblemError(f"plume_sharing '{options['plume_sharing']}' is unknown",
                           field="method.relax.plume_sharing", fix="one of: auto, on, off")
    if options["look_ahead"] < 1:
        raise ProblemError("look_ahead must be at least 1", field="method.relax.look_ahead")
    if options["consensus"] not in CONSENSUS:
        raise ProblemError(f"consensus '{options['consensus']}' is unknown",
                           field="method.relax.consensus", fix="one of: " + ", ".join(CONSENSUS))
    if options["consensus"] == "closed_form" and options["mode"] != "normalize":
        raise ProblemError("consensus = 'closed_form' renormalises every step",
                           field="method.relax.consensus",
                           fix="use mode = 'normalize', or consensus = 'sdp' for the norm "
                               "constraint (4.4.2)")


def consensus_law(p: AttitudesProblem, options: dict[str, Any]) -> str:
    """The consensus law ``"sdp"`` or ``"closed_form"`` that option ``consensus`` picks
    for ``p``: ``auto`` keeps the thesis's SDP where it is cheap and its Euler step
    cannot overshoot (at most :data:`_SDP_MAX_N` spacecraft and ``dt gain (L_ii + k_i)
    <= 1``: with ``Λ = I`` a step then moves no further than the neighbours' average),
    and always for mode ``norm_constraint``."""
    if options["consensus"] != "auto":
        return str(options["consensus"])
    if options["mode"] != "normalize" or p.protocol == "independent":
        return "sdp"
    law, _ = ac.law_for(p)
    reach = p.dt * p.gain * float(np.max(np.diag(law.laplacian) + law.setpoint_gains))
    return "sdp" if p.n <= _SDP_MAX_N and reach <= 1.0 + 1e-12 else "closed_form"


class Reference:
    """The consensus reference, extended lazily; ``at(k)`` is p(k), shape (n, 4)."""

    def __init__(self, p: AttitudesProblem, options: dict[str, Any]) -> None:
        self.law, p0 = ac.law_for(p)
        self.kind = consensus_law(p, options)
        self.degrees = np.diag(self.law.laplacian) + self.law.setpoint_gains
        self.fixed = p.protocol == "independent"
        self.steps = [self.law.setpoints.copy() if self.fixed else p0]
        self.dt = p.dt
        self.rate = options["reference_rate"] * p.max_rate
        self.mode = options["mode"]
        self.solver = get_backend(options["solver"], kind="conic", cones=["psd", "soc"])
        self.sdp_solves = 0
        self.net = None if self.fixed else nw.make(p.network, p.graph.adjacency, p0)
        self.where = p.positions
        if self.net is not None:
            self.law.laplacian = self.net  # type: ignore[assignment]  (net @ p is L p)

    def at(self, k: int) -> np.ndarray:
        while len(self.steps) <= k:
            if self.fixed:
                self.steps.append(self.steps[-1])
                continue
            if self.net is not None:
                self.net.step(len(self.steps) - 1, self.steps[-1], where=self.where)
            if self.kind == "closed_form":
                nxt = ac.closed_form_step(self.steps[-1], self.law, self.dt, self.rate,
                                          self.degrees)
            else:
                nxt, _ = ac.step(self.steps[-1], self.law, self.dt, self.rate, self.mode,
                                 self.solver)
                self.sdp_solves += 1
            self.steps.append(nxt)
        return self.steps[k]


def _guidance_team(ref: Reference, k: int, beta: int, q_pred: np.ndarray, margin: float,
                   last: np.ndarray, offsets: np.ndarray, geo: cones_mod.ConeGeometry
                   ) -> np.ndarray:
    """``q_N`` of every spacecraft (n, 4): its furthest safe look-ahead reference
    attitude (``q_safe`` of 4.4.4), or its last safe guidance ``last[i]`` when none is.

    Safe means: no cone of ``i`` violated (with ``margin``), the other spacecraft taken
    both at their predicted attitudes ``q_pred`` and at their last guidance ``last`` (so
    that two spacecraft are never guided into each other's cones); ``offsets`` are the
    ``q_off^i``. All candidates of all spacecraft are judged in one evaluation
    (:meth:`ConeGeometry.owner_trial_margins`); tests/test_attitude_team_speed.py checks
    it against the per-spacecraft loop it replaced."""
    n = len(q_pred)
    cands = np.stack([qt.normalize(qt.multiply(offsets, ref.at(k + s)))
                      for s in range(beta, 0, -1)])  # (S, n, 4)
    if not len(geo.i):
        return cands[0]
    ctx = np.stack([q_pred, last])  # (2, n, 4)
    marg = geo.owner_trial_margins(cands[:, None], ctx[None])  # (S, 2, m)
    bad = (~(marg >= margin)).any(axis=1).astype(float)  # (S, m)
    member = np.zeros((len(geo.i), n))
    member[np.arange(len(geo.i)), geo.i] = 1.0
    ok = (bad @ member) == 0  # (S, n): every cone of i safe
    first = np.argmax(ok, axis=0)  # the furthest safe look-ahead
    out = cands[first, np.arange(n)]
    none = ~ok.any(axis=0)
    out[none] = last[none]
    return out


def _safe_team(geo: cones_mod.ConeGeometry, q_pred: np.ndarray, q_try: np.ndarray
               ) -> np.ndarray:
    """Whether every spacecraft ``i`` at ``q_try[i]`` (the others at ``q_pred``) clears
    all its cones, (n,) bool."""
    n = len(q_pred)
    if not len(geo.i):
        return np.ones(n, bool)
    bad = (~(geo.owner_trial_margins(q_try, q_pred) >= 0)).astype(float)
    member = np.zeros((len(geo.i), n))
    member[np.arange(len(geo.i)), geo.i] = 1.0
    return (bad @ member) == 0


#: The fallback chain of a spacecraft's program, tried in order until one is feasible:
#: (name, braking margins on, planning margin on, the plume owner's bounds on). When all
#: fail, the spacecraft brakes as hard as its torque allows ("brake").
FALLBACKS = {
    "full": (True, True, True),
    "no_braking": (False, True, True),
    "no_margin": (False, False, True),
    "camera_only": (False, False, False),
}
#: The plume owner keeps its plumes this much further off the cameras than the cameras
#: keep off the plumes (rad): the owner's bounds are linearised, the cameras' cones exact.
_OWNER_MARGIN = float(np.radians(1.0))
#: Rate (rad/s) below which every body axis counts as at rest in a refined owner bound.
_AT_REST = 1e-3
#: Steps over which the net motion of a team at its targets counts as rest.
_REST_WINDOW = 10
#: Extra solves of a program whose plan puts its plume on a camera (re-linearised there).
_REFINE = 2
#: A predicted sample deeper than this inside a cone ends the run as infeasible, rad.
_ENTRY_TOL = 1e-7
#: Largest rotation between two checked points of a committed motion, rad.
_COMMIT_STEP = float(np.radians(0.1))
#: Rounds of braking the spacecraft of a cone the committed motion would enter.
_RESCUES = 2


def _motion(a: np.ndarray, b: np.ndarray, parts: int | None = None) -> np.ndarray:
    """The motion from team attitudes ``a`` to ``b`` (n, 4) along every shortest arc, at
    ``parts`` points (the end included, the start not): (parts, n, 4). By default the
    points are at most :data:`_COMMIT_STEP` of rotation apart (finer than the judge's
    0.2 deg), so a cone the judge would see entered between samples is seen here."""
    if parts is None:
        turn = float(np.max(qt.angle_between(a, b))) if len(a) else 0.0
        parts = max(4, int(np.ceil(turn / _COMMIT_STEP)))
    return _chord(a, b, np.arange(1, parts + 1) / parts)


def _chord(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The team attitudes at chord parameters ``s`` (P,) in [0, 1] of the motion from
    ``a`` to ``b`` (n, 4) along every shortest arc (normalised chord points, on the slerp
    arc): (P, n, 4)."""
    b = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
    s = np.asarray(s, float)[:, None, None]
    return qt.normalize((1 - s) * a[None] + s * b[None])


#: Bisections that locate where a plume cone switches on or off between two check points,
#: and the points then taken on either side of it (quadratically spaced: the entry point
#: of a ray that has just met the sphere moves like the square root of the distance).
_SWITCH_BISECTIONS, _SWITCH_POINTS = 30, 32


def _motion_margins(geo: cones_mod.ConeGeometry, a: np.ndarray, b: np.ndarray
                    ) -> np.ndarray:
    """Smallest margin (rad) per cone, shape (m,), over the motion from team attitudes
    ``a`` to ``b`` (n, 4): the check points of :func:`_motion` (the start included), and,
    wherever a cone switches on or off between two of them (a plume ray starting or
    ending to meet a sphere), points gathered at the switch.

    Why: where a ray first grazes a sphere its entry point appears at the tangent point and
    then swings without bound in speed, so a cone can be entered just after it switches on
    and left before the next check point, however dense the points are in rotation (issue
    17: a team of 20, tuning seed 62, entered a plume cone by 0.53 deg between two points
    0.1 deg apart, the later at a margin of 0.003 deg). The switch is located by
    bisection on the cone's activity, and the cone is judged at points ``s* ± Δ u²``
    (``u`` in (0, 1]) about it, ``Δ`` the interval, where the entry point's swing is
    resolved evenly."""
    pts = np.concatenate([a[None], _motion(a, b)])
    m = geo.margins(pts)
    worst = m.min(axis=0)
    fin = np.isfinite(m)
    flips = np.argwhere(fin[1:] != fin[:-1])  # (interval, cone)
    if not len(flips):
        return worst
    parts = len(pts) - 1
    u = (np.arange(1, _SWITCH_POINTS + 1) / _SWITCH_POINTS) ** 2

    def frames(s: np.ndarray) -> np.ndarray:
        return _chord(a, b, np.clip(s, 0.0, 1.0))

    for j, c in flips:
        sub = geo.subset(np.array([c]))
        lo, hi = j / parts, (j + 1) / parts  # the chord parameters of points j and j + 1
        on_lo = bool(fin[j, c])
        for _ in range(_SWITCH_BISECTIONS):
            mid = 0.5 * (lo + hi)
            if bool(np.isfinite(sub.margins(frames(np.array([mid])))[0, 0])) == on_lo:
                lo = mid
            else:
                hi = mid
        step = 1.0 / parts
        s = np.concatenate([hi + step * u, lo - step * u, [lo, hi]])
        worst[c] = min(worst[c], float(sub.margins(frames(s))[:, 0].min()))
    return worst


def _brake(J: np.ndarray, w: np.ndarray, dt: float, max_torque: float) -> np.ndarray:
    """The torque (3,) N m that brings ``w(k+1)`` nearest to zero within the per-axis
    bound (Euler's equations (4.3.3) solved for ``w(k+1) = 0`` and clipped)."""
    J = np.asarray(J, float)
    tau = qt.cross(w, J * w) - J * w / dt
    return np.clip(tau, -max_torque, max_torque)


#: Longest braking continuation the backup check follows, steps (a team at the rate
#: limits stops in about 2.5 s = 13 steps of 0.2 s).
_BACKUP_STEPS = 60


def _backup_margins(geo: cones_mod.ConeGeometry, q: np.ndarray, w: np.ndarray,
                    J: np.ndarray, dt: float, max_torque: np.ndarray,
                    start: np.ndarray | None = None) -> np.ndarray:
    """Smallest margin (rad) per cone, shape (m,), along the team's *backup*: from
    attitudes ``q`` (n, 4) and rates ``w`` (n, 3), every spacecraft brakes at full torque
    (:func:`_brake`, per spacecraft) until all are at rest, the motion checked on points
    at most :data:`_COMMIT_STEP` apart and at rest. With ``start`` (n, 4) the segment
    from ``start`` to ``q`` (the motion a step commits to) is checked as well.

    Why (docs/attitudes.md, "Why relax does not give up"): if the backup of the state a
    step commits to is clear, the next step can always fall back to braking the whole
    team, which flies exactly that backup's first segment and leaves a state whose backup
    is the rest of it, clear again. So a team that starts at rest outside every cone
    never enters one, whatever the programs plan: relax commits a step only when its
    backup is clear, and brakes spacecraft (all of them at worst) until it is.

    Only cones that can come within reach are evaluated (the others get ``+inf``): a
    camera or inertial cone whose margin at the start exceeds the rotation both its
    spacecraft can still make, or a plume whose ray stays further off the sphere than
    the plume can still turn (the cone cannot switch on), cannot be entered."""
    J = np.asarray(J, float)
    tmax = np.asarray(max_torque, float)[:, None]
    path = [q] if start is None else [start, q]
    for _ in range(_BACKUP_STEPS):
        if not np.any(w):
            break
        tau = np.clip(qt.cross(w, J * w) - J * w / dt, -tmax, tmax)
        w = w + dt * (tau - qt.cross(w, J * w)) / J
        w = np.where(np.abs(w) < 1e-12, 0.0, w)
        q = qt.normalize(q + 0.5 * dt * qt.multiply(q, np.c_[w, np.zeros(len(w))]))
        path.append(q)
    path = np.array(path)  # (T, n, 4)
    turn = np.sum(qt.angle_between(path[1:], path[:-1]), axis=0) if len(path) > 1 \
        else np.zeros(len(q))  # (n,) rotation each spacecraft can still make
    m = len(geo.i)
    first = geo.margins(path[0])
    reach = turn[geo.i] + np.where(geo.j >= 0, turn[np.maximum(geo.j, 0)], 0.0) + 1e-9
    need = np.isfinite(first) & (first < reach)
    if geo._any_plume:  # a plume cone can switch on: judge the ray, not the margin
        pl = geo._plume_idx
        d = qt.rotate(path[0][geo.j[pl]], geo.source[pl])
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        rel = geo.centre[pl] - geo.origin[pl]
        dist = np.linalg.norm(rel, axis=1)
        off = np.arccos(np.clip(np.einsum("kc,kc->k", d, rel) / dist, -1.0, 1.0))
        half = np.arcsin(np.clip(geo.radius[pl] / dist, 0.0, 1.0))
        need[pl] = (dist <= geo.radius[pl]) | (off - turn[geo.j[pl]] <= half + 1e-9)
    worst = np.where(np.isfinite(first), first, np.inf)
    rows = np.flatnonzero(need)
    if rows.size and len(path) > 1:
        sub = geo.subset(rows)
        for a, b in zip(path[:-1], path[1:], strict=True):
            worst[rows] = np.minimum(worst[rows], _motion_margins(sub, a, b))
    return worst if m else np.zeros(0)


def _capped(required: float, brake_q: np.ndarray, body: np.ndarray, y: np.ndarray,
            slack: float) -> float:
    """``required``, lowered to the angle the braking attitude ``brake_q`` keeps between
    ``body`` and ``y`` (minus ``slack``), so that braking stays admissible."""
    at = float(np.arccos(np.clip(qt.rotate(brake_q, body) @ y, -1.0, 1.0)))
    return min(required, at - slack / max(np.sin(at), 0.05))


def _plan(i, builder, q_next, w, guide, fixed, cam, pairs, margin, stop, share, field,
          cameras, backend, counters, q_brake=None, brake_safe=False, reach=None):
    """Run the fallback chain of spacecraft ``i``; returns (torque or None, index of the
    rung that succeeded (len(FALLBACKS) when none did), largest cone count).

    ``reach`` = (rate after a full-torque step (rad/s), stopping angle from it (rad)) of
    ``i``: the plume's stopping path is judged from the fastest state this step can
    reach, not from the current one (else the owner may speed up into a path it cannot
    leave)."""
    n_max = 0
    for rung, (braking, margined, owner) in enumerate(FALLBACKS.values()):
        if share and not owner and brake_safe:
            break  # braking keeps this camera safe: brake rather than drop the plume duty
        extra = (stop[i] + stop) if braking else np.zeros(len(stop))
        m = margin if margined else 0.0
        active = [qcac_prog.Cone(camera=cameras[c.camera], obstacle=y,
                                 angle=c.angle + m + _at(extra, c)) for c, y in fixed]
        # plume cones ramp in (weight wt < 1 while the ray still misses the sphere)
        slack = 1.2 * builder.dt ** 2 * float(np.sum((2 * np.abs(w) + 1e-3) ** 2)) + 1e-6
        for c, y, wt in cam:
            ang = wt * (c.angle + m + _at(extra, c))
            if wt < 1 and q_brake is not None:  # not a cone yet: braking stays admissible
                ang = max(0.0, _capped(ang, q_brake, cameras[c.camera], y, slack))
            active.append(qcac_prog.Cone(camera=cameras[c.camera], obstacle=y, angle=ang))
        if share and owner:  # this spacecraft's plumes kept off the others' cameras
            w_hi, stop_hi = reach if reach is not None else (float(np.linalg.norm(w)),
                                                             stop[i])
            span = (stop_hi if braking else 0.0) + (float(np.linalg.norm(w)) + w_hi) \
                * builder.dt
            # the cameras may turn by their own stopping angles towards the plume too
            keep = m + _OWNER_MARGIN + (stop if braking else 0.0)
            bounds = field.thruster_bounds(i, np.full(len(stop), 1.0) * keep, 0.0,
                                           w_inertial=qt.rotate(q_next, w), span=span)
            for c, v, cphi in bounds:
                t = field.problem.spacecraft[i].thrusters[c.source].direction
                ang = float(np.arccos(np.clip(cphi, -0.999, 1.0)))
                if q_brake is not None:  # a courtesy bound never forbids braking
                    ang = max(0.0, _capped(ang, q_brake, t, v, slack))
                active.append(qcac_prog.Cone(camera=t, obstacle=v, angle=ang))
        seps = [(q_o, c.angle + m + _at(extra, c)) for c, q_o in pairs]
        for _ in range(1 + (_REFINE if share and owner else 0)):
            prog = builder.build(q_next, w, guide, active, seps)
            t_solve = time.perf_counter()
            sol, z = qcac_prog.solve(prog, backend)
            counters["solver_wall"] += time.perf_counter() - t_solve
            counters["solves"] += 1
            counters["solver_time"] += sol.solve_time_s or 0.0
            if z["tau"] is None or not (share and owner):
                break
            # the owner's bounds are linearised: check the planned attitude against the
            # true (ramped) cones and, where it enters one, linearise there and solve again
            q2 = qt.normalize(z["q"])
            if field.owner_excess(i, q2, m / 2 + _OWNER_MARGIN) <= 0:
                break
            counters["refinements"] += 1
            for c, v, cphi in field.thruster_bounds(i, np.full(len(stop), 1.0) * keep,
                                                    stop[i] if braking else 0.0, q2):
                t = field.problem.spacecraft[i].thrusters[c.source].direction
                ang = float(np.arccos(np.clip(cphi, -0.999, 1.0)))
                if q_brake is not None and not np.any(np.abs(w) > _AT_REST):
                    # an owner at rest inside the courtesy zone may stay (else it can
                    # never move again); a moving owner keeps the refined bound
                    ang = max(0.0, _capped(ang, q_brake, t, v, slack))
                active.append(qcac_prog.Cone(camera=t, obstacle=v, angle=ang))
        n_max = max(n_max, len(active) + len(pairs))
        if z["tau"] is not None:
            return z["tau"], rung, n_max
        if not (active or seps):
            break
    return None, len(FALLBACKS), n_max


def _at(extra: np.ndarray, cone) -> float:
    """The braking margin of ``cone``: its source spacecraft's entry (0 for inertial)."""
    return float(extra[cone.j]) if cone.j >= 0 else float(extra[cone.i])


def run(p: AttitudesProblem, options: dict[str, Any], progress: Progress) -> Result:
    """Consensus-based Q-CAC (4.4.4) with the SDP-synthesised consensus (4.4.1).
    ``options`` are resolved (checked by :func:`validate`)."""
    t0 = time.perf_counter()
    n, dt = p.n, p.dt
    beta = int(options["look_ahead"])
    margin = np.radians(options["margin_deg"])
    weight = qcac_prog.rate_weight(dt, options["time_constant"])
    targets = p.targets()
    ref = Reference(p, options)
    J = p.inertias
    rate_limits, torque_limits, offsets = p.rate_limits, p.torque_limits, p.offsets
    backend = get_backend(options["solver"], kind="conic",
                          cones=["soc"] if options["cone_form"] == "soc" else ["psd"])
    builders = [qcac_prog.ProgramBuilder(J[i], dt, rate_limits[i], torque_limits[i], weight,
                                         options["cone_form"], options["mu_margin"])
                for i in range(n)]
    geo = cones_mod.geometry(p)
    cameras = [s.cameras for s in p.spacecraft]
    decel = torque_limits / J.max(axis=1)  # rad/s^2 any body axis can brake at
    q = qt.normalize(p.q0)
    w = p.w0.copy()
    qs, ws, taus, refs = [q.copy()], [w.copy()], [], [q.copy()]
    q_next = np.array([dyn.step_attitude(q[i], w[i], dt) for i in range(n)])
    outcome, message = Outcome.STALLED, ""
    still, max_cones = 0, 0
    counters = {"solves": 0, "solver_time": 0.0, "solver_wall": 0.0, "refinements": 0,
                "rescues": 0, "detours": 0}
    detour_angle = np.radians(options["detour_deg"])
    detours: dict[int, tuple[np.ndarray, int]] = {}
    tries = np.zeros(n, int)
    held_by = np.full(n, -1)  # the cone whose backup check last braked each spacecraft
    attempts = [0] * (len(FALLBACKS) + 1)  # steps planned by each rung; last = braking
    zone = float(options["plume_zone"])
    field = pl.PlumeField(p)
    share = options["plume_sharing"] == "on" or (options["plume_sharing"] == "auto"
                                                 and p.protocol != "independent")
    progress.start(p.max_steps, f"{p.name} relax", target=targets)
    progress.report(0, 0.0, q=qs[0])  # live states for --stream (trajopt.core.progress)
    for k in range(p.max_steps):
        # others' attitudes two steps ahead, assuming their rates hold
        q_pred = np.array([dyn.step_attitude(q_next[j], w[j], dt) for j in range(n)])
        tau_k = np.zeros((n, 3))
        w_new = np.empty((n, 3))
        stop = options["braking"] * np.linalg.norm(w, axis=1) ** 2 / (2 * decel)
        w_hi = np.minimum(np.linalg.norm(w, axis=1) + decel * dt, np.sqrt(3) * rate_limits)
        stop_hi = options["braking"] * w_hi ** 2 / (2 * decel)
        plumes_of = geo.active(q_pred, options["anticipation"])
        field.update(q_pred, zone)
        q_brake = np.array([dyn.step_attitude(q_next[i], dyn.step_rate(
            J[i], w[i], _brake(J[i], w[i], dt, torque_limits[i]), dt), dt) for i in range(n)])
        guide = _guidance_team(ref, k, beta, q_pred, margin, refs[-1], offsets, geo)
        if detour_angle > 0 and p.cones:
            if still >= options["detour_after"] and not detours:
                detours = {i: (g, k + int(options["detour_steps"])) for i, g in
                           _detours(p, geo, q, targets, detour_angle, tries,
                                    held_by).items()}
                counters["detours"] += len(detours)
            detours = {i: d for i, d in detours.items() if k < d[1]}
            for i, (g, _) in detours.items():
                guide[i] = g
        brake_safe = _safe_team(geo, q_pred, q_brake)
        for i in range(n):
            fixed = [(c, y) for c, y in plumes_of[i] if c.kind != "plume"]
            cam = field.camera_cones(i) if zone > 0 else \
                [(c, y, 1.0) for c, y in plumes_of[i] if c.kind == "plume"]
            pairs = cones_mod.separations(p, q_pred, i)
            tau, used, n_active = _plan(i, builders[i], q_next[i], w[i], guide[i], fixed, cam,
                                        pairs, margin, stop, share, field,
                                        cameras[i], backend, counters, q_brake[i],
                                        brake_safe=bool(brake_safe[i]),
                                        reach=(float(w_hi[i]), float(stop_hi[i])))
            max_cones = max(max_cones, n_active)
            attempts[used] += 1
            if tau is None:  # every program failed: brake as hard as the limits allow
                tau = _brake(J[i], w[i], dt, torque_limits[i])
            tau_k[i] = np.clip(tau, -torque_limits[i], torque_limits[i])
        for i in range(n):
            w_new[i] = dyn.step_rate(J[i], w[i], tau_k[i], dt)
        q_after = np.array([dyn.step_attitude(q_next[i], w_new[i], dt) for i in range(n)])
        braked = np.zeros(n, bool)
        for _ in range(n + 1 if options["backup"] else _RESCUES):
            # the motion to k+2, and (backup) the whole team braking from there to rest:
            # where either enters a cone, the spacecraft of that cone brake now instead
            if options["backup"] and p.cones:
                worst = _backup_margins(geo, q_after, w_new, J, dt, torque_limits, q_next)
            else:
                worst = _motion_margins(geo, q_next, q_after) if p.cones else np.zeros(1)
            bad = np.flatnonzero(worst < (0.0 if options["backup"] else -_ENTRY_TOL))
            if not bad.size or braked.all():
                break
            who = {int(x) for x in geo.i[bad]} | {int(x) for x in geo.j[bad] if x >= 0}
            who = {i for i in who if not braked[i]} or set(np.flatnonzero(~braked).tolist())
            for c in bad:  # what held each braked spacecraft (a detour's cone)
                for i in (int(geo.i[c]), int(geo.j[c])):
                    if i >= 0:
                        held_by[i] = int(c)
            for i in who:
                braked[i] = True
                tau_k[i] = _brake(J[i], w[i], dt, torque_limits[i])
                w_new[i] = dyn.step_rate(J[i], w[i], tau_k[i], dt)
                q_after[i] = dyn.step_attitude(q_next[i], w_new[i], dt)
            counters["rescues"] += 1
        inside = _motion_margins(geo, q_next, q_after) if p.cones else np.zeros(1)
        q, w, q_next = q_next, w_new, q_after
        if inside.min() < -_ENTRY_TOL:
            c = p.cones[int(np.argmin(inside))]
            outcome = Outcome.INFEASIBLE
            message = (f"step {k}: no admissible manoeuvre found: camera {c.camera} of "
                       f"'{p.spacecraft[c.i].name}' enters the {c.kind} cone of "
                       f"'{p.spacecraft[c.j].name if c.j >= 0 else 'inertial'}' "
                       f"({np.degrees(inside.min()):.3g} deg) at step {k + 2} although "
                       f"every program of the fallback chain was tried "
                       f"({attempts[-1]} braking steps so far)")
            break
        qs.append(q.copy())
        ws.append(w.copy())
        taus.append(tau_k)
        refs.append(guide)
        progress.update()
        progress.report(len(qs) - 1, (len(qs) - 1) * dt, q=q)
        err = float(qt.angle_between(q, targets).max())
        rate = float(np.abs(w).max())
        # at rest: no rate, or no net motion over the last _REST_WINDOW steps (a spacecraft
        # held at a bound by its tracking can chatter with tiny rates of either sign)
        net = float(qt.angle_between(q, qs[-1 - _REST_WINDOW]).max()) / (_REST_WINDOW * dt) \
            if len(qs) > _REST_WINDOW else rate
        if err <= p.goal_tolerance and min(rate, net) <= options["rest_rate"]:
            outcome = Outcome.CONVERGED
            break
        still = still + 1 if rate <= options["rest_rate"] else 0
        if still >= options["stall_steps"]:
            message = (f"stopped at step {k + 1}: the team is at rest "
                       f"{np.degrees(err):.3g} deg from its targets")
            break
    else:
        message = f"step budget of {p.max_steps} used up"
    progress.close()
    if ref.net is not None and outcome == Outcome.STALLED and p.protocol in ("rendezvous",
                                                                              "formation"):
        why = ref.net.diagnosis(names=[s.name for s in p.spacecraft])
        message += f"; {why}" if why else ""
    K = len(qs)
    taus.append(np.zeros((n, 3)))
    return Result(
        problem=p, method="relax", outcome=outcome, t=np.arange(K) * dt, q=np.array(qs),
        targets=targets, solve_wall_s=time.perf_counter() - t0,
        stats={"steps": K - 1, "sdp_solves": ref.sdp_solves, "consensus": ref.kind,
               "qcac_solves": counters["solves"],
               "solver": options["solver"], "mode": options["mode"],
               "cone_form": options["cone_form"], "solver_time_s": counters["solver_time"],
               "qcac_backend_wall_s": counters["solver_wall"],
               "fallback_steps": dict(zip([*FALLBACKS, "brake"], attempts, strict=True)),
               "braking_steps": attempts[-1],
               "owner_refinements": counters["refinements"],
               "commit_rescues": counters["rescues"], "detours": counters["detours"],
               "program_variables": qcac_prog.N_VARS,
               "program_constraints_max": qcac_prog.size(max_cones)[1],
               "max_active_cones": max_cones,
               **({} if ref.net is None else {"network": dict(ref.net.stats)})},
        arrays={"w": np.array(ws), "tau": np.array(taus), "guidance": np.array(refs)},
        message=message,
    )


def validate(p: AttitudesProblem, options: dict[str, Any]) -> None:
    """Reject what relax cannot run with, before any work (``trajopt check`` and every
    solve): an unknown mode or cone form, a solver without the cones it needs."""
    _check(options)
    for key, lo, hi, example in (("look_ahead", 1, 50, 2), ("margin_deg", 0.0, 89.0, 1.0),
                                 ("stall_steps", 1, 10**7, 40), ("anticipation", 1.0, 100.0, 1.0),
                                 ("braking", 0.0, 100.0, 1.5), ("detour_deg", 0.0, 180.0, 30.0),
                                 ("detour_after", 1, 10**7, 10), ("detour_steps", 1, 10**7, 40)):
        check_range("relax", options, key, lo=lo, hi=hi, example=example)
    if options["plume_zone"] != 0:  # 0 = the thesis's switch-on cones (documented)
        check_range("relax", options, "plume_zone", lo=1.0, hi=100.0, example=1.5,
                    why="0 switches the ramp off")
    for key, hi, example in (("time_constant", 1e4, 3.0), ("reference_rate", 1.0, 0.8),
                             ("mu_margin", 10.0, 0.1), ("rest_rate", 1.0, 1e-3)):
        check_range("relax", options, key, lo=0.0, lo_open=True, hi=hi, example=example)
    check_solver("relax", options, cones=["soc"] if options["cone_form"] == "soc" else ["psd"])


#: The method (found by :data:`trajopt.planners.METHODS`).
METHOD = register(Method(
    "attitudes", "relax", run, defaults=DEFAULTS, priority=10,
    description="thesis CURR: SDP consensus + per-spacecraft Q-CAC SOC/LMI programs",
    validate=validate, network=True, guarantee=Guarantee.KEEP_OUT))
