"""Sampling front end of the positions family: one collision-free path per vehicle against
the static obstacles (OMPL RRT-Connect, then path simplification), which the planners
follow as moving sub-goals.

The file's ``[sampling]`` table (docs/problem-format.md) turns it on. For each vehicle,
on its own (the other vehicles are the planners' business):

1. **RRT-Connect** (OMPL, ``pip install "trajopt[plan]"``) in the box ``bounds_lo`` ..
   ``bounds_hi`` (default: the box holding every obstacle, start and goal). A state is
   valid when its exact distance to every obstacle (:mod:`trajopt.models.geometry`) is at least
   ``rho = r* + E + margin`` (the safety radius plus ``margin``); a motion is valid when
   the exact distance of the straight segment is (OMPL's motion validator is replaced by
   the closed-form segment check: nothing between samples is missed).
2. **Simplification**: OMPL's ``PathSimplifier.simplifyMax``, a greedy shortcut (from
   each kept point, the farthest later point in view), then the taut pass
   (:func:`trajopt.frontends.corridor.taut`: convex programs over separating planes that shorten
   the path while every segment provably keeps rho, each round checked exactly) and a
   last shortcut. A vehicle whose start and goal lie beside those of a vehicle already
   planned first tries that vehicle's path (:func:`reuse`, checked exactly) and runs
   RRT-Connect only when it does not fit.

The result is a polyline from the start to the goal whose every segment keeps ``rho``
from every obstacle, exactly.

**Moving sub-goals** (:class:`SubGoals`): each vehicle steers to a point of its path; the
point advances to the next path point as soon as the straight segment from the vehicle to
that next point keeps the vehicle's safety radius from the obstacles (so the vehicle cuts
no corner into an obstacle, and skips points it already sees past). While that line to
its sub-goal is clear (:attr:`SubGoals.clear`), relax gives it obstacle cones only for the
obstacles already within its safety radius (no look-ahead widening): its desired step runs
along a segment known to keep that radius. A vehicle pushed off its path (by the others)
whose sub-goal stays out of sight for :data:`BACKTRACK_STEPS` updates goes back to the
latest earlier path point it sees. The relax and crowd
planners replace their targets by these sub-goals at every step; the horizon methods
(nlp, scp) start from the paths (:func:`path_guess`).

OMPL is an optional extra: without it a problem with ``[sampling]`` is rejected with a
:class:`~trajopt.core.errors.ProblemError` that says how to install it -- never planned without
the front end.
"""

from __future__ import annotations

import gc
import time
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from trajopt.core.errors import ProblemError
from trajopt.frontends.corridor import taut
from trajopt.models.geometry import (
    obstacle_bounds,
    point_obstacle_distance,
    segments_obstacle_distance,
)

PLANNERS = ("rrt_connect",)
#: Vertex spacing of the taut pass (:func:`trajopt.frontends.corridor.taut`), metres: fine enough
#: for the polyline to bend around a window's rounded edge (measured on the fig. 3.28
#: room: 0.5 m leaves the paths 0.5 % longer, 0.1 m gains 0.1 % for 3 times the time).
TAUT_SPACING = 0.25
#: Whether OMPL's PathSimplifier.simplifyMax runs before the taut pass.
OMPL_SIMPLIFY = True
#: A vehicle first tries the paths already planned for the others (:func:`reuse`) whose
#: ends lie within REUSE_NEAR times its start-goal distance of its own ends.
REUSE = True
REUSE_NEAR = 0.25
#: A vehicle whose line to its sub-goal has been blocked this many updates in a row goes
#: back to the latest earlier point of its path that it sees (:class:`SubGoals`).
BACKTRACK_STEPS = 20


@dataclass(frozen=True, kw_only=True)
class SamplingSpec:
    """The ``[sampling]`` table: planner name, time limit per vehicle (s), extra
    clearance ``margin`` (m), sampling box ``lo``/``hi`` (d,) m (None: automatic), RNG
    seed, and whether to pull the path taut (``rope``)."""

    planner: str = "rrt_connect"
    time_s: float = 1.0
    margin: float = 0.01
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None
    seed: int = 0
    rope: bool = True


def parse(r: Any, dim: int) -> SamplingSpec | None:
    """The file's optional ``[sampling]`` table (``r`` the file's Reader), or None."""
    if not r.has("sampling"):
        return None
    s = r.table("sampling")
    spec = SamplingSpec(
        planner=s.str("planner", "rrt_connect", choices=PLANNERS),
        time_s=s.float("time_s", 1.0, unit="time", positive=True),
        margin=s.float("margin", 0.01, unit="length", min=0.0),
        lo=s.vector("bounds_lo", dim, None, unit="length"),
        hi=s.vector("bounds_hi", dim, None, unit="length"),
        seed=s.int("seed", 0, min=0),
        rope=s.bool("rope", True),
    )
    if (spec.lo is None) != (spec.hi is None):
        raise s.error("bounds_lo", "give both bounds_lo and bounds_hi, or neither")
    if spec.lo is not None and not (spec.hi > spec.lo).all():
        raise s.error("bounds_hi", "must be greater than bounds_lo in every coordinate")
    s.finish()
    return spec


def require_ompl(source: object = None) -> Any:
    """The OMPL modules ``(base, geometric, util)``; a :class:`ProblemError` saying how to
    install them when they are missing."""
    try:
        from ompl import base, geometric, util
    except ImportError as e:
        raise ProblemError(
            f"the sampling front end needs OMPL, which is not installed ({e})",
            file=source, field="sampling",
            fix='pip install "trajopt[plan]" (or pip install ompl), or remove [sampling]'
        ) from None
    return base, geometric, util


# -- clearance checks --------------------------------------------------------------------
class Clearance:
    """Exact clearance tests against static obstacles for a ball of radius ``rho``.

    Axis-aligned boxes (walls) are tested together: a slab test against the boxes grown by
    rho (a superset of the rounded grown box) finds the candidates, and the exact
    closed-form distance (:func:`trajopt.maths.obstacles.segment_box_distance`) decides them.
    Other obstacles are pre-selected by their bounding boxes, then measured exactly."""

    def __init__(self, obstacles: tuple, rho: float) -> None:
        self.rho = float(rho)
        boxes = [o.as_box() for o in obstacles]   # each obstacle says if it is a box
        self.others = tuple(o for o, b in zip(obstacles, boxes, strict=True) if b is None)
        boxes = [b for b in boxes if b is not None]
        d = (np.asarray(obstacles[0].bounds()[0]).size if obstacles else 0)
        self.blo = np.array([lo for lo, _ in boxes], float).reshape(-1, d)
        self.bhi = np.array([hi for _, hi in boxes], float).reshape(-1, d)
        self.glo, self.ghi = self.blo - self.rho, self.bhi + self.rho
        self.lo, self.hi = obstacle_bounds(self.others, d)

    def _near(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Other obstacles whose bounding box comes within rho of the box lo..hi."""
        gap = np.maximum(0.0, np.maximum(self.lo - hi, lo - self.hi))
        return np.flatnonzero(np.einsum("md,md->m", gap, gap) < self.rho ** 2)

    def point_ok(self, p: np.ndarray) -> bool:
        """Whether ``p`` keeps rho from every obstacle."""
        if len(self.blo):
            g = np.maximum(0.0, np.maximum(self.blo - p, p - self.bhi))
            if (np.einsum("md,md->m", g, g) < self.rho ** 2).any():
                return False
        return all(point_obstacle_distance(p, self.others[j]) >= self.rho
                   for j in self._near(p, p))

    def segments_ok(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Whether each segment ``a[k] b[k]`` (m, d) keeps rho from every obstacle (m,)."""
        a = np.atleast_2d(np.asarray(a, float))
        b = np.atleast_2d(np.asarray(b, float))
        ok = np.ones(len(a), bool)
        if not len(a):
            return ok
        if len(self.blo):
            e = (b - a)[:, None, :]
            with np.errstate(divide="ignore", invalid="ignore"):
                t0 = (self.glo[None] - a[:, None, :]) / e
                t1 = (self.ghi[None] - a[:, None, :]) / e
            inside = (a[:, None, :] > self.glo[None]) & (a[:, None, :] < self.ghi[None])
            flat = e == 0
            tmin = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1))
            tmax = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1))
            lo_t, hi_t = tmin.max(axis=-1), tmax.min(axis=-1)
            ks, js = np.nonzero((lo_t <= np.minimum(hi_t, 1.0)) & (hi_t >= 0.0))
            if ks.size:
                from trajopt.maths.obstacles import segment_box_distance

                dist = segment_box_distance(a[ks], b[ks], self.blo[js], self.bhi[js])
                ok[ks[dist < self.rho]] = False
        if self.others:
            lo, hi = np.minimum(a, b), np.maximum(a, b)
            for j in self._near(lo.min(axis=0), hi.max(axis=0)):
                gap = np.maximum(0.0, np.maximum(self.lo[j] - hi, lo - self.hi[j]))
                sel = np.flatnonzero(ok & (np.einsum("md,md->m", gap, gap) < self.rho ** 2))
                if sel.size:
                    dist = segments_obstacle_distance(a[sel], b[sel], self.others[j])
                    ok[sel[dist < self.rho]] = False
        return ok


class ScalarClearance:
    """:class:`Clearance` for one point or one segment at a time, in plain Python (the
    sampler's callbacks, where NumPy's per-call overhead on tiny arrays dominates): boxes
    by slab tests (inside the box: invalid; outside the box grown by rho: valid; between:
    the exact closed-form distance), other obstacles through :class:`Clearance`."""

    def __init__(self, chk: Clearance) -> None:
        self.chk = chk
        self.rho = chk.rho
        self.rho2 = chk.rho ** 2
        self.boxes = [(tuple(lo), tuple(hi), tuple(lo - chk.rho), tuple(hi + chk.rho))
                      for lo, hi in zip(chk.blo, chk.bhi, strict=True)]
        self.d = chk.blo.shape[1] if len(chk.blo) else (chk.lo.shape[1] if len(chk.lo) else 0)
        # other obstacles: bounding boxes grown by rho, and a polytope's facets
        self.other = []
        for ob, lo, hi in zip(chk.others, chk.lo, chk.hi, strict=True):
            faces = None
            if hasattr(ob, "normals"):
                faces = [(tuple(a), float(c)) for a, c in zip(ob.normals, ob.offsets,
                                                                strict=True)]
            self.other.append((ob, tuple(lo - chk.rho), tuple(hi + chk.rho), faces))

    def point_ok(self, p: tuple[float, ...]) -> bool:
        """Whether the point keeps rho from every obstacle."""
        r2 = self.rho2
        for lo, hi, _, _ in self.boxes:
            g = 0.0
            for k in range(self.d):
                v = p[k]
                if v < lo[k]:
                    g += (lo[k] - v) ** 2
                elif v > hi[k]:
                    g += (v - hi[k]) ** 2
            if g < r2:
                return False
        for ob, glo, ghi, faces in self.other:
            if any(not glo[k] < p[k] < ghi[k] for k in range(self.d)):
                continue
            if faces is not None and max(sum(a[k] * p[k] for k in range(self.d)) - c
                                         for a, c in faces) >= self.rho:
                continue  # beyond a facet plane by rho
            if point_obstacle_distance(np.array(p), ob) < self.rho:
                return False
        return True

    @staticmethod
    def _slab(a: tuple, e: tuple, lo: tuple, hi: tuple, d: int) -> bool:
        """Whether the segment a + s e, s in [0, 1], meets the open box lo..hi."""
        t_lo, t_hi = 0.0, 1.0
        for k in range(d):
            if e[k] == 0.0:
                if not lo[k] < a[k] < hi[k]:
                    return False
                continue
            t0, t1 = (lo[k] - a[k]) / e[k], (hi[k] - a[k]) / e[k]
            if t0 > t1:
                t0, t1 = t1, t0
            t_lo, t_hi = max(t_lo, t0), min(t_hi, t1)
            if t_lo >= t_hi:
                return False
        return True

    @staticmethod
    def _dist2(a: tuple, e: tuple, lo: tuple, hi: tuple, d: int) -> float:
        """Squared exact distance from the segment a + s e to the box lo..hi (the knots
        and per-piece minimisers of :func:`trajopt.maths.obstacles.segment_box_distance`)."""
        knots = [0.0, 1.0]
        for k in range(d):
            if e[k] != 0.0:
                for c in (lo[k], hi[k]):
                    t = (c - a[k]) / e[k]
                    if 0.0 < t < 1.0:
                        knots.append(t)
        knots.sort()

        def f(t: float) -> float:
            g = 0.0
            for k in range(d):
                v = a[k] + t * e[k]
                if v < lo[k]:
                    g += (lo[k] - v) ** 2
                elif v > hi[k]:
                    g += (v - hi[k]) ** 2
            return g

        best = min(f(t) for t in knots)
        for t0, t1 in zip(knots[:-1], knots[1:], strict=False):
            m = 0.5 * (t0 + t1)
            num = den = 0.0
            for k in range(d):
                v = a[k] + m * e[k]
                c = lo[k] if v < lo[k] else hi[k] if v > hi[k] else None
                if c is not None:
                    num -= e[k] * (a[k] - c)
                    den += e[k] * e[k]
            if den > 0.0:
                best = min(best, f(min(max(num / den, t0), t1)))
        return best

    def segment_ok(self, a: tuple[float, ...], b: tuple[float, ...]) -> bool:
        """Whether the segment keeps rho from every obstacle (exact)."""
        d = self.d
        e = tuple(b[k] - a[k] for k in range(d))
        smin = tuple(min(a[k], b[k]) for k in range(d))
        smax = tuple(max(a[k], b[k]) for k in range(d))
        for lo, hi, glo, ghi in self.boxes:
            if any(smax[k] <= glo[k] or smin[k] >= ghi[k] for k in range(d)):
                continue  # the bounding boxes are apart
            if not self._slab(a, e, glo, ghi, d):
                continue
            if self._slab(a, e, lo, hi, d) or self._dist2(a, e, lo, hi, d) < self.rho2:
                return False
        for ob, glo, ghi, faces in self.other:
            if not self._slab(a, e, glo, ghi, d):
                continue
            if faces is not None and max(min(sum(n[k] * a[k] for k in range(d)),
                                             sum(n[k] * b[k] for k in range(d))) - c
                                         for n, c in faces) >= self.rho:
                continue  # the whole segment lies beyond one facet plane by rho
            if float(segments_obstacle_distance(np.array(a)[None], np.array(b)[None],
                                                ob)[0]) < self.rho:
                return False
        return True


# -- the paths ---------------------------------------------------------------------------
@dataclass
class GuidePaths:
    """The front end's answer: per vehicle a polyline (k_i, d) from start to goal (None
    where no path was found), and timings in seconds."""

    paths: list[np.ndarray | None]
    plan_s: float
    simplify_s: float
    rho: np.ndarray
    message: str = ""
    #: vehicles whose path came from a neighbour's (:func:`reuse`), not from RRT-Connect
    reused: int = 0

    @property
    def ok(self) -> bool:
        """Whether every vehicle has a path."""
        return all(q is not None for q in self.paths)

    @property
    def length(self) -> float:
        """Total length of the paths, metres."""
        return float(sum(np.linalg.norm(np.diff(q, axis=0), axis=1).sum()
                         for q in self.paths if q is not None))

    def stats(self) -> dict[str, Any]:
        """Run statistics for a result's ``stats``."""
        return {"front_end_plan_s": self.plan_s, "front_end_simplify_s": self.simplify_s,
                "front_end_path_length": self.length, "front_end_reused": self.reused,
                "front_end_waypoints": [0 if q is None else len(q) for q in self.paths]}


def sampling_box(p: Any, spec: SamplingSpec) -> tuple[np.ndarray, np.ndarray]:
    """The box the sampler draws from: the file's bounds, else the box holding every
    obstacle, start and goal."""
    if spec.lo is not None:
        return np.asarray(spec.lo, float), np.asarray(spec.hi, float)
    pts = [p.starts, p.goals]
    for ob in p.obstacles:
        pts.extend(ob.bounds())
    pts = np.vstack([np.atleast_2d(q) for q in pts])
    return pts.min(axis=0), pts.max(axis=0)


_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def guide_paths(p: Any) -> GuidePaths:
    """The front end's paths for problem ``p`` (which has ``p.sampling``), computed once
    per problem object (``compare`` and the warm starts reuse them)."""
    try:
        return _CACHE[p]
    except KeyError:
        pass
    spec: SamplingSpec = p.sampling
    ob_, og, ou = require_ompl(p.source)
    lo, hi = sampling_box(p, spec)
    rho = p.safety_radii + spec.margin
    paths: list[np.ndarray | None] = []
    plan_s = simp_s = 0.0
    missing = []
    reused = 0
    for i, a in enumerate(p.agents):
        chk = Clearance(p.obstacles, rho[i])
        start, goal = np.asarray(a.start, float), np.asarray(a.goal, float)
        t0 = time.perf_counter()
        path = reuse(start, goal, paths, chk) if REUSE else None
        if path is not None:
            reused += 1
            t_plan, t_simp = time.perf_counter() - t0, 0.0
        else:
            path, t_plan, t_simp = _plan_one(ob_, og, ou, start, goal, lo, hi, chk, spec,
                                             spec.seed + i)
        if path is not None and spec.rope:
            ts = time.perf_counter()
            path = shortcut(taut(shortcut(path, chk), p.obstacles, chk, TAUT_SPACING)[0], chk)
            t_simp += time.perf_counter() - ts
        plan_s += t_plan
        simp_s += t_simp
        paths.append(path)
        if path is None:
            missing.append(a.name)
    msg = ""
    if missing:
        msg = (f"the sampling front end found no path within {spec.time_s:g} s for "
               f"{', '.join(missing)} (RRT-Connect against the static obstacles, clearance "
               "r* + E + margin): the goal may be sealed off")
    out = GuidePaths(paths=paths, plan_s=plan_s, simplify_s=simp_s, rho=rho, message=msg,
                     reused=reused)
    _CACHE[p] = out
    return out


def reuse(start: np.ndarray, goal: np.ndarray, found: list[np.ndarray | None],
          chk: Clearance, near: float = REUSE_NEAR) -> np.ndarray | None:
    """A path from ``start`` to ``goal`` through an already planned neighbour's path (the
    shortest candidate), or None: a path in ``found`` (either way round) whose ends lie
    within ``near`` times |goal - start| of ``start`` and ``goal`` gives start -> the
    last of its interior points that ``start`` sees -> ... -> the first later one that
    sees ``goal`` -> goal, kept only when every segment keeps ``chk.rho`` (exact check).
    Vehicles that start and end side by side (the room's four) then need one RRT-Connect
    run between them; the taut pass pulls each one's path tight from there."""
    reach = near * float(np.linalg.norm(goal - start))
    best, best_len = None, np.inf
    for q in found:
        if q is None or len(q) < 3:
            continue
        for path in (q, q[::-1]):
            if np.linalg.norm(path[0] - start) > reach or \
                    np.linalg.norm(path[-1] - goal) > reach:
                continue
            inner = path[1:-1]
            sees_s = chk.segments_ok(np.repeat(start[None], len(inner), axis=0), inner)
            sees_g = chk.segments_ok(inner, np.repeat(goal[None], len(inner), axis=0))
            if not sees_s.any() or not sees_g.any():
                continue
            last_g = int(np.flatnonzero(sees_g)[-1])
            firsts = np.flatnonzero(sees_s[:last_g + 1])
            if not firsts.size:
                continue
            a = int(firsts[-1])
            b = a + int(np.flatnonzero(sees_g[a:])[0])
            cand = np.vstack([start[None], inner[a:b + 1], goal[None]])
            if not chk.segments_ok(cand[:-1], cand[1:]).all():
                continue
            length = float(np.linalg.norm(np.diff(cand, axis=0), axis=1).sum())
            if length < best_len:
                best, best_len = cand, length
    return best


def _plan_one(ob: Any, og: Any, ou: Any, start: np.ndarray, goal: np.ndarray,
              lo: np.ndarray, hi: np.ndarray, chk: Clearance, spec: SamplingSpec,
              seed: int) -> tuple[np.ndarray | None, float, float]:
    """One vehicle: (path (k, d) or None, planning seconds, simplification seconds)."""
    d = start.size
    if chk.segments_ok(start[None], goal[None])[0]:
        return np.array([start, goal]), 0.0, 0.0
    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(int(seed) + 1)
    space = ob.RealVectorStateSpace(d)
    bounds = ob.RealVectorBounds(d)
    for k in range(d):
        bounds.setLow(k, float(min(lo[k], start[k], goal[k])))
        bounds.setHigh(k, float(max(hi[k], start[k], goal[k])))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)

    fast = ScalarClearance(chk)
    if d == 2:
        def tup(s: Any) -> tuple[float, ...]:
            return (s[0], s[1])
    else:
        def tup(s: Any) -> tuple[float, ...]:
            return (s[0], s[1], s[2])

    def vec(s: Any) -> np.ndarray:
        return np.array(tup(s))

    si.setStateValidityChecker(lambda s: fast.point_ok(tup(s)))

    class Motion(ob.MotionValidator):
        def checkMotion(self, s1: Any, s2: Any, *_: Any) -> bool:  # noqa: N802 (OMPL API)
            return fast.segment_ok(tup(s1), tup(s2))

    mv = Motion(si)
    si.setMotionValidator(mv)
    si.setup()
    ss = og.SimpleSetup(si)
    s0, s1 = space.allocState(), space.allocState()
    for k in range(d):
        s0[k], s1[k] = float(start[k]), float(goal[k])
    ss.setStartAndGoalStates(s0, s1)
    planner = og.RRTConnect(si)
    ss.setPlanner(planner)
    t0 = time.perf_counter()
    ss.solve(float(spec.time_s))
    t_plan = time.perf_counter() - t0
    path_out = None
    t_simp = 0.0
    if ss.haveExactSolutionPath():
        path = ss.getSolutionPath()
        t1 = time.perf_counter()
        if OMPL_SIMPLIFY:
            og.PathSimplifier(si).simplifyMax(path)
        t_simp = time.perf_counter() - t1
        path_out = np.array([vec(path.getState(k)) for k in range(path.getStateCount())])
        path_out[0], path_out[-1] = start, goal
        del path
    del ss, planner, mv, si, space, bounds, s0, s1
    gc.collect(0)  # free the OMPL objects now (nanobind reports leaks at exit otherwise)
    if path_out is not None and not chk.segments_ok(path_out[:-1], path_out[1:]).all():
        path_out = None  # cannot happen: every motion was checked exactly
    return path_out, t_plan, t_simp


def shortcut(path: np.ndarray, chk: Clearance) -> np.ndarray:
    """Greedy shortcut: from each kept point, jump to the farthest later point that a
    valid straight segment reaches (one vectorised check per kept point)."""
    out = [0]
    i = 0
    while i < len(path) - 1:
        ok = chk.segments_ok(np.repeat(path[i][None], len(path) - i - 1, axis=0),
                             path[i + 1:])
        ok[0] = True  # the path's own segment is valid
        j = i + 1 + int(np.flatnonzero(ok)[-1])
        out.append(j)
        i = j
    return path[out]


# -- following ---------------------------------------------------------------------------
class SubGoals:
    """Moving sub-goals along each vehicle's path (module docstring).

    ``paths`` one polyline (k_i, d) per vehicle (start first, goal last), ``radii`` the
    clearance (n,) the straight line to the next sub-goal must keep from ``obstacles``."""

    def __init__(self, paths: list[np.ndarray], radii: np.ndarray, obstacles: tuple) -> None:
        self.paths = [np.asarray(q, float) for q in paths]
        self.idx = np.array([min(1, len(q) - 1) for q in self.paths])
        self.chk = [ScalarClearance(Clearance(obstacles, r)) for r in np.asarray(radii, float)]
        self.advanced = 0
        #: sub-goals moved back to an earlier path point (the line was blocked too long)
        self.backtracked = 0
        self.blocked = np.zeros(len(self.paths), int)  # steps each line has been blocked
        #: per vehicle: where it was when its line to its (unchanged) sub-goal was last
        #: found clear, else None
        self._line: list[np.ndarray | None] = [None] * len(self.paths)
        #: per vehicle: whether the straight line from its last position to its sub-goal
        #: keeps its clearance from every obstacle (set by :meth:`update`)
        self.clear = np.zeros(len(self.paths), bool)

    def _on_clear_line(self, i: int, xi: np.ndarray) -> bool:
        """Whether ``xi`` lies on the segment from where vehicle ``i`` last had a clear
        line to its sub-goal to that sub-goal: its line now is a piece of that one, so
        it is clear too (no new check; a vehicle that steers straight at its sub-goal
        stays on it)."""
        a = self._line[i]
        if a is None:
            return False
        g = self.paths[i][self.idx[i]]
        e, v = g - a, xi - a
        ee = float(e @ e)
        if ee == 0.0:
            return bool(v @ v == 0.0)
        t = float(v @ e) / ee
        return 0.0 <= t <= 1.0 and float(np.sum((v - t * e) ** 2)) <= 1e-24 * max(ee, 1.0)

    def update(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sub-goals (n, d) for positions ``x`` (n, d), and which vehicles' sub-goal moved
        on (n,) this call; :attr:`clear` says whose line to its sub-goal is clear."""
        changed = np.zeros(len(self.paths), bool)
        for i, q in enumerate(self.paths):
            xi = tuple(float(v) for v in x[i])
            while self.idx[i] < len(q) - 1:
                if not self.chk[i].segment_ok(xi, tuple(q[self.idx[i] + 1])):
                    break
                self.idx[i] += 1
                changed[i] = True
                self.advanced += 1
            self.clear[i] = changed[i] or self._on_clear_line(i, x[i]) or \
                self.chk[i].segment_ok(xi, tuple(q[self.idx[i]]))
            self._line[i] = np.array(x[i], float) if self.clear[i] else None
            self.blocked[i] = 0 if self.clear[i] else self.blocked[i] + 1
            if self.blocked[i] >= BACKTRACK_STEPS:
                # pushed off its path (by the others) to where its sub-goal is out of
                # sight, for a while: back to the latest earlier path point in sight
                for j in range(int(self.idx[i]) - 1, -1, -1):
                    if self.chk[i].segment_ok(xi, tuple(q[j])):
                        self.idx[i] = j
                        changed[i] = self.clear[i] = True
                        self.blocked[i] = 0
                        self.backtracked += 1
                        break
        return np.array([q[k] for q, k in zip(self.paths, self.idx, strict=True)]), changed


def path_guess(paths: list[np.ndarray], step: np.ndarray, steps: int) -> np.ndarray:
    """Every vehicle along its path at ``step`` (n,) metres per step, waiting at the goal:
    (steps + 1, n, d), metres -- the horizon methods' initial guess."""
    n = len(paths)
    d = paths[0].shape[1]
    out = np.empty((steps + 1, n, d))
    for i, q in enumerate(paths):
        seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        s = np.minimum(np.arange(steps + 1) * step[i], cum[-1])
        for k in range(d):
            out[:, i, k] = np.interp(s, cum, q[:, k])
    return out


def front_guess(p: Any, speed: np.ndarray) -> tuple[list[np.ndarray] | None, int]:
    """For the horizon methods: the front end's paths of ``p`` (None without
    ``[sampling]``) and the steps the slowest vehicle needs along its path at ``speed``
    (n,) metres per step (0 without). Raises :class:`ProblemError` when some vehicle has
    no path (the front end's message)."""
    if getattr(p, "sampling", None) is None:
        return None, 0
    g = guide_paths(p)
    if not g.ok:
        raise ProblemError(g.message, file=p.source, field="sampling",
                           fix="check that every goal can be reached, or raise time_s")
    lengths = np.array([np.linalg.norm(np.diff(q, axis=0), axis=1).sum() for q in g.paths])
    return g.paths, int(np.ceil((lengths / np.asarray(speed, float)).max()))
