"""Time parameterisation of planned paths with toppra (issue #7, appendix A).

A planner returns a geometric path: samples x(k) of every vehicle, shape (K, n, d) metres,
whose timing reflects the planner's step, not what a drone can fly. :func:`retime` finds
the fastest timing of the *same* path under per-axis limits

    |x_dot_a(t)| <= v_max_a,   |x_ddot_a(t)| <= a_max_a      for every vehicle and axis a,

by toppra's reachability analysis (TOPP-RA, Pham & Pham 2018). Conventions:

- A team is retimed *jointly*: the stacked vector of every vehicle's position (n*d
  coordinates) follows one path parameter s, so the vehicles keep their relative order
  along the plan and a plan that is collision-free as a joint path stays so. The slowest
  vehicle (or axis) sets the pace.
- The path parameter is the cumulative chord length of the joint samples (metres).
  Consecutive samples closer than :data:`MIN_STEP` are merged. With ``simplify = eps > 0``
  the samples are first thinned by Ramer-Douglas-Peucker on the joint path: every dropped
  sample lies within eps of the kept chord for each vehicle, which removes the
  step-to-step jitter of per-step planners.
- With a deviation budget (``max_deviation``, per vehicle) the thinning and the splines'
  knots are chosen against it and the result certifies, per vehicle, how far the retimed
  path strays from the plan (:attr:`TimedPath.vehicle_deviation`, see
  :mod:`trajopt.tracking.fit`): a plan that keeps its vehicles r* + E apart gives a
  reference that keeps them r* + E - deviation apart.
- The path is split at *corners* (joint direction turning by more than ``corner_angle``)
  into rest-to-rest pieces: toppra needs a twice-differentiable path, and a cubic spline
  through a sharp corner would overshoot. Each piece is a cubic spline through its samples
  (a straight line for two samples) and starts and ends at rest; smooth plans (consensus
  steps) stay one piece. Waypoint polylines therefore stop at every waypoint.
- toppra enforces the limits on its grid only; the limits it is given are shrunk by
  ``margin`` and the result is checked on dense output samples (:func:`check_limits`).

The output :class:`TimedPath` is sampled like a toppra trajectory: ``traj(t, order)`` with
order 0, 1, 2 for position, velocity and acceleration, shape (..., n, d).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from trajopt.core.errors import SolverError
from trajopt.tracking.fit import (
    DEVIATION_TOL,
    Fit,
    fit_piece,
    thin_path,
    worst_sample,
)

#: Default per-axis speed limit, m/s: the thesis's AR.Drone command limit "0.1 (1 m/s)"
#: (appendix A.7).
DEFAULT_V_MAX = 1.0
#: Default per-axis acceleration limit, m/s^2. The AR.Drone's default 12 deg maximum tilt
#: allows about g tan(12 deg) ~ 2.1 m/s^2; the thesis flew it gently in a 3 m x 4 m space.
#: We take half of the tracker's default 1 m/s^2 command limit, so that the PID keeps
#: authority to correct errors while the reference accelerates.
DEFAULT_A_MAX = 0.5
#: Default corner angle, radians: the joint path is split into rest-to-rest pieces where
#: its direction turns by more than this between consecutive samples.
DEFAULT_CORNER_ANGLE = math.radians(30.0)
#: Default fraction by which toppra's limits are tightened (it enforces them on its grid
#: only; between grid points the sampled output may exceed them slightly).
DEFAULT_MARGIN = 0.01
#: Samples of a path closer than this (joint chord, metres) are merged.
MIN_STEP = 1e-7
#: Fewest toppra grid intervals per piece.
MIN_GRID = 100
#: Relative tolerance of :func:`check_limits` on top of the limits themselves.
LIMIT_TOL = 1e-6
#: Share of a deviation budget the thinning may use (the splines get the rest, less what
#: the thinning actually used).
THIN_SHARE = 0.5


@dataclass(frozen=True)
class LimitCheck:
    """The limits check of a timed trajectory on its output samples.

    ``max_velocity_ratio`` is max over samples, vehicles and axes of |v_a| / v_max_a
    (1.0 means a limit is met exactly); likewise ``max_accel_ratio``. ``ok`` is True when
    both are at most ``1 + tolerance``. ``samples`` is the number of sample times checked.
    """

    max_velocity_ratio: float
    max_accel_ratio: float
    tolerance: float
    samples: int

    @property
    def ok(self) -> bool:
        """Both ratios within ``1 + tolerance``."""
        return (self.max_velocity_ratio <= 1 + self.tolerance
                and self.max_accel_ratio <= 1 + self.tolerance)


def _axis_limits(value: float | np.ndarray, d: int, name: str) -> np.ndarray:
    v = np.broadcast_to(np.asarray(value, float), (d,)).copy()
    if not np.all(np.isfinite(v)) or (v <= 0).any():
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return v


class TimedPath:
    """A retimed path: rest-to-rest toppra pieces played one after the other.

    Attributes
    ----------
    shape
        (n, d): vehicles and axes of one sample.
    duration
        Total time, seconds.
    v_max, a_max
        The per-axis limits it was timed for, shape (d,), m/s and m/s^2.
    sample_times
        Time at which each input sample is reached, shape (K,), seconds (nondecreasing;
        merged duplicates share a time).
    vehicle_deviation
        Per vehicle, a certified bound on how far its retimed path strays from the plan,
        shape (n,), metres: every reference configuration has one configuration of the
        plan's continuous path within ``vehicle_deviation[i]`` of it for every vehicle i at
        once (thinning plus the spline's bound, see :mod:`trajopt.tracking.fit`; 0 for a
        vehicle at rest and for straight pieces).
    path_deviation
        The largest of ``vehicle_deviation``, metres.
    deviation_budget
        The budget the deviation was held to, shape (n,), metres, or None.
    pieces
        Number of rest-to-rest pieces.
    """

    def __init__(self, shape: tuple[int, int], pieces: list[Any], offsets: np.ndarray,
                 rest: np.ndarray, v_max: np.ndarray, a_max: np.ndarray,
                 sample_times: np.ndarray, vehicle_deviation: np.ndarray,
                 deviation_budget: np.ndarray | None = None) -> None:
        self.shape = shape
        self._pieces = pieces
        self._offsets = offsets  # start time of each piece, (P,)
        self._rest = rest  # (D,) position when there is no motion at all / after the end
        self.v_max = v_max
        self.a_max = a_max
        self.sample_times = sample_times
        self.vehicle_deviation = np.asarray(vehicle_deviation, float)
        self.path_deviation = float(self.vehicle_deviation.max(initial=0.0))
        self.deviation_budget = deviation_budget
        self.duration = float(offsets[-1] + pieces[-1].duration) if pieces else 0.0

    @property
    def pieces(self) -> int:
        """Number of rest-to-rest pieces."""
        return len(self._pieces)

    @property
    def start(self) -> np.ndarray:
        """Position at t = 0, shape (n, d), metres."""
        return self(0.0)

    @property
    def end(self) -> np.ndarray:
        """Position at the end, shape (n, d), metres."""
        return self._rest.reshape(self.shape).copy()

    def __call__(self, t: float | np.ndarray, order: int = 0) -> np.ndarray:
        """Position (order 0), velocity (1) or acceleration (2) at time(s) ``t``.

        Before 0 and after :attr:`duration` the path rests at its first / last point.
        Returns shape (n, d) for scalar ``t``, else (len(t), n, d).
        """
        if order not in (0, 1, 2):
            raise ValueError(f"order must be 0, 1 or 2, not {order}")
        tt = np.atleast_1d(np.asarray(t, float))
        D = self.shape[0] * self.shape[1]
        out = np.zeros((tt.size, D))
        if not self._pieces:
            if order == 0:
                out[:] = self._rest
        else:
            tc = np.clip(tt, 0.0, self.duration)
            idx = np.clip(np.searchsorted(self._offsets, tc, side="right") - 1, 0,
                          len(self._pieces) - 1)
            for p in np.unique(idx):
                sel = idx == p
                piece = self._pieces[p]
                local = np.clip(tc[sel] - self._offsets[p], 0.0, piece.duration)
                out[sel] = np.asarray(piece(local, order)).reshape(-1, D)
            if order > 0:
                out[(tt < 0) | (tt > self.duration)] = 0.0
        out = out.reshape(tt.size, *self.shape)
        return out[0] if np.ndim(t) == 0 else out

    def grid_times(self) -> np.ndarray:
        """toppra's grid times of every piece, and the midpoints between them, seconds."""
        ts = []
        for off, piece in zip(self._offsets, self._pieces, strict=True):
            g = np.asarray(piece._ts, float)  # toppra's ParametrizeConstAccel grid times
            ts += [off + g, off + (g[:-1] + g[1:]) / 2]
        return np.unique(np.concatenate(ts)) if ts else np.zeros(1)

    def sample(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t (K,), x, v, a (K, n, d)) at ``0, dt, 2 dt, ...`` up to and including the end."""
        K = max(1, int(math.ceil(self.duration / dt - 1e-9)) + 1)
        t = np.arange(K) * dt
        return t, self(t, 0), self(t, 1), self(t, 2)


def _split_corners(P: np.ndarray, corner_angle: float) -> list[tuple[int, int]]:
    """Index ranges [i0, i1] (inclusive) of the pieces of the polyline ``P`` (m, D)."""
    c = np.diff(P, axis=0)
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    cosang = np.clip(np.sum(c[:-1] * c[1:], axis=1), -1.0, 1.0)
    corners = (np.nonzero(cosang < math.cos(corner_angle))[0] + 1).tolist()
    bounds = [0, *corners, P.shape[0] - 1]
    return list(zip(bounds[:-1], bounds[1:], strict=True))


#: Fewest toppra grid intervals per knot interval of a spline: the spline's curvature
#: changes within a knot interval, and toppra enforces the limits on its grid only.
GRID_PER_KNOT = 4


#: Points checked between two of toppra's grid points before a piece is accepted. Knots
#: refined against a deviation budget are short where the path turns, and the acceleration
#: between grid points peaks more sharply there: with 3 points room_windows_1's reference
#: (budget 1.25 cm) peaked 0.08 % above its limit unseen; 7 points see it, and the error of
#: the sampled peak falls with the square of the spacing.
SLOW_CHECK_POINTS = 7
#: Extra fraction by which a piece that broke a limit is slowed beyond the measured ratio
#: (the limits are measured on samples; the tracker samples at other times).
SLOW_MARGIN = 1e-3


class _Slowed:
    """A toppra trajectory flown ``1 / alpha`` times slower: the same path, with velocity
    times alpha and acceleration times alpha^2 (alpha <= 1)."""

    def __init__(self, traj: Any, alpha: float) -> None:
        self._traj, self._alpha = traj, alpha
        self.duration = traj.duration / alpha
        self._ts = np.asarray(traj._ts, float) / alpha

    def __call__(self, t: np.ndarray, order: int = 0) -> np.ndarray:
        return np.asarray(self._traj(np.asarray(t) * self._alpha, order)) * self._alpha ** order


def _within_limits(traj: Any, vlim: np.ndarray, alim: np.ndarray, n: int, d: int) -> Any:
    """``traj`` itself when it keeps the limits on its grid and at
    :data:`SLOW_CHECK_POINTS` points between, else the same path uniformly slowed until it
    does (with :data:`SLOW_MARGIN` to spare). toppra enforces the limits at its grid
    points only; between them a spline's curvature can push the acceleration a little past
    (0.1-0.2 % on the soccer plans, 20 % on a tight tour corner)."""
    g = np.asarray(traj._ts, float)
    lam = np.arange(1, SLOW_CHECK_POINTS + 1) / (SLOW_CHECK_POINTS + 1)
    t = np.union1d(g, (g[:-1, None] + lam * np.diff(g)[:, None]).ravel())
    rv, ra = limit_ratios(np.asarray(traj(t, 1)).reshape(-1, n, d),
                          np.asarray(traj(t, 2)).reshape(-1, n, d), vlim, alim)
    if rv <= 1.0 and ra <= 1.0:
        return traj
    alpha = min(1.0 / max(rv, 1.0), 1.0 / math.sqrt(max(ra, 1.0))) * (1.0 - SLOW_MARGIN)
    return _Slowed(traj, alpha)


def _grid(ss: np.ndarray, grid_step: float | None) -> np.ndarray:
    """toppra gridpoints: the knots ``ss`` plus uniform subdivisions of each interval."""
    h = ss[-1] / MIN_GRID
    if grid_step is not None:
        h = min(h, grid_step)
    pts = [ss[:1]]
    for a, b in zip(ss[:-1], ss[1:], strict=True):
        m = max(GRID_PER_KNOT, int(math.ceil((b - a) / h - 1e-9)))
        pts.append(np.linspace(a, b, m + 1)[1:])
    return np.concatenate(pts)


def _budget(max_deviation: float | np.ndarray | None, n: int) -> np.ndarray | None:
    """Per-vehicle deviation budget, shape (n,), metres, or None."""
    if max_deviation is None:
        return None
    b = np.asarray(max_deviation, float)
    if b.ndim > 1 or (b.ndim == 1 and b.size != n) or not np.all(np.isfinite(b)) \
            or (b < 0).any():
        raise ValueError(f"max_deviation must be a nonnegative finite scalar or one per "
                         f"vehicle, shape ({n},), metres; got {max_deviation!r}")
    return np.broadcast_to(b, (n,)).copy()


def _merge(P: np.ndarray, n: int, d: int) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Samples of ``P`` (K, n*d) kept after merging near-duplicates (closer than
    :data:`MIN_STEP`), the kept index each sample belongs to (K,), and per vehicle the
    largest distance of a merged sample from its kept one (n,), metres."""
    keep = [0]
    owner = np.zeros(len(P), int)
    for k in range(1, len(P)):
        if np.linalg.norm(P[k] - P[keep[-1]]) > MIN_STEP:
            keep.append(k)
        owner[k] = len(keep) - 1
    off = np.linalg.norm((P - P[np.asarray(keep)[owner]]).reshape(-1, n, d), axis=-1)
    return keep, owner, off.max(axis=0)


def _fit_pieces(Q: np.ndarray, i0: int, i1: int, n: int, d: int,
                tol: np.ndarray | None) -> list[tuple[int, int, Fit]]:
    """Splines of the samples ``Q[i0..i1]`` within ``tol`` (n,) of their polyline: one
    piece if it fits (:func:`~trajopt.tracking.fit.fit_piece`), else split at its worst
    interior sample into two rest-to-rest pieces, recursively (two samples make a straight
    piece, which fits any tolerance); a piece that strays for a vehicle of zero tolerance
    becomes straight pieces at once. In path order."""
    out, stack = [], [(i0, i1)]
    while stack:
        a, b = stack.pop()
        fit = fit_piece(Q[a:b + 1], n, d, tol)
        if fit.ok or b - a < 2:
            out.append((a, b, fit))
        elif (fit.offsets[tol <= DEVIATION_TOL] > DEVIATION_TOL).any():
            stack += [(k, k + 1) for k in range(b - 1, a - 1, -1)]
        else:
            k = a + worst_sample(fit, n, d, tol)
            stack += [(k, b), (a, k)]
    return out


def retime(path: np.ndarray, v_max: float | np.ndarray = DEFAULT_V_MAX,
           a_max: float | np.ndarray = DEFAULT_A_MAX, *,
           corner_angle: float = DEFAULT_CORNER_ANGLE, margin: float = DEFAULT_MARGIN,
           grid_step: float | None = None, simplify: float = 0.0,
           max_deviation: float | np.ndarray | None = None) -> TimedPath:
    """Time-optimal timing of a sampled path under per-axis velocity/acceleration limits.

    Parameters
    ----------
    path
        Samples along the path, shape (K, d) for one vehicle or (K, n, d) for a team,
        metres. The team is retimed jointly (one path parameter, see the module notes).
    v_max, a_max
        Per-axis limits, scalars or shape (d,), m/s and m/s^2 (the same for every vehicle).
    corner_angle
        Split into rest-to-rest pieces where the joint direction turns by more than this,
        radians.
    margin
        toppra gets the limits times ``1 - margin`` (it enforces them on its grid only).
    grid_step
        Largest toppra grid interval along the path, metres (default: 1/100 of a piece).
    simplify
        Thinning tolerance per vehicle, metres (0: keep every sample): a sample is dropped
        when every vehicle lies within it of the kept chord (Ramer-Douglas-Peucker, see
        :func:`~trajopt.tracking.fit.thin_path`). Dropped samples are reached at the time
        of the closest kept sample before them.
    max_deviation
        The deviation budget: how far each vehicle's retimed path may stray from the
        plan's polyline, a scalar or shape (n,), metres (None: no budget, best effort).
        The thinning tolerance is capped at :data:`THIN_SHARE` of it and the splines get
        knots, or rest-to-rest splits, until the certified deviation
        (:attr:`TimedPath.vehicle_deviation`) is within it.

    Returns
    -------
    TimedPath
        Starting and ending at rest; ``traj(t, order)`` gives (n, d) (or (d,)-shaped rows
        of one vehicle as (1, d)).

    Raises
    ------
    SolverError
        If toppra finds no parameterisation (a numerically degenerate path), or the
        deviation budget cannot be met.
    """
    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    x = np.asarray(path, float)
    if x.ndim == 2:
        x = x[:, None, :]
    if x.ndim != 3 or x.shape[0] < 1 or not np.all(np.isfinite(x)):
        raise ValueError(f"path must be finite samples of shape (K, d) or (K, n, d), "
                         f"got shape {np.shape(path)}")
    if not 0 <= margin < 1:
        raise ValueError(f"margin must be in [0, 1), got {margin}")
    if not (math.isfinite(simplify) and simplify >= 0):
        raise ValueError(f"simplify must be a nonnegative length, metres, got {simplify}")
    K, n, d = x.shape
    vlim = _axis_limits(v_max, d, "v_max")
    alim = _axis_limits(a_max, d, "a_max")
    budget = _budget(max_deviation, n)
    P = x.reshape(K, n * d)
    keep, owner, deviation = _merge(P, n, d)
    if simplify > 0 and len(keep) > 2:
        tol = np.full(n, simplify)
        if budget is not None:
            tol = np.minimum(tol, THIN_SHARE * budget)
        sub, thin = thin_path(P[keep], n, d, tol)
        deviation = deviation + thin
        owner = np.searchsorted(sub, owner, side="right") - 1
        keep = [keep[i] for i in sub]
    Q = P[keep]
    rest = Q[-1].copy()
    if Q.shape[0] < 2:
        return TimedPath((n, d), [], np.zeros(0), rest, vlim, alim, np.zeros(K), deviation,
                         budget)
    toppra.setup_logging("WARNING")
    vl = np.tile(vlim * (1 - margin), n)
    al = np.tile(alim * (1 - margin), n)
    cons = [constraint.JointVelocityConstraint(np.stack([-vl, vl], 1)),
            constraint.JointAccelerationConstraint(np.stack([-al, al], 1))]
    spline_tol = None if budget is None else np.maximum(budget - deviation, 0.0)
    pieces, offsets, knot_t = [], [], np.zeros(Q.shape[0])
    spline = np.zeros(n)
    t0 = 0.0
    for c0, c1 in _split_corners(Q, corner_angle):
        for i0, i1, fit in _fit_pieces(Q, c0, c1, n, d, spline_tol):
            grid = _grid(fit.ss, grid_step)
            inst = algo.TOPPRA(cons, fit.geo, gridpoints=grid,
                               parametrizer="ParametrizeConstAccel")
            traj = inst.compute_trajectory(0.0, 0.0)
            if traj is None or not np.isfinite(traj.duration):
                raise SolverError(f"toppra found no time parameterisation of path piece "
                                  f"{len(pieces)} (samples {i0}..{i1})")
            traj = _within_limits(traj, vlim, alim, n, d)
            pieces.append(traj)
            offsets.append(t0)
            at_knot = np.searchsorted(grid, fit.ss)
            knot_t[i0:i1 + 1] = t0 + np.asarray(traj._ts)[at_knot[fit.original]]
            spline = np.maximum(spline, fit.offsets)
            t0 += traj.duration
    deviation = deviation + spline
    if budget is not None and (deviation > budget + DEVIATION_TOL).any():
        i = int(np.argmax(deviation - budget))
        raise SolverError(f"the retimed path of vehicle {i} strays {deviation[i]:.3g} m from "
                          f"the plan, more than its deviation budget of {budget[i]:.3g} m; "
                          "fix: a larger [retime] deviation_share (or safety width E)")
    return TimedPath((n, d), pieces, np.array(offsets), rest, vlim, alim, knot_t[owner],
                     deviation, budget)


def retime_result(result: Any, v_max: float | np.ndarray = DEFAULT_V_MAX,
                  a_max: float | np.ndarray = DEFAULT_A_MAX, *,
                  scale: float | np.ndarray | None = None, **options: Any) -> TimedPath:
    """Retime the positions of a planner's :class:`~trajopt.models.result.Result`.

    ``result.x`` (K, n, d) is used in metres. For a result on the unit sphere (family
    ``sphere``) the positions are first scaled to metres: by ``scale`` (a scalar or one
    radius per vehicle, shape (n,), metres), else by the problem's ``scales`` (n,) (each
    vehicle's distance from the sphere's centre: the sphere radius, or Earth radius plus
    altitude for aircraft). Options are those of :func:`retime`.
    """
    if result.x is None:
        raise ValueError("only results with positions x (K, n, d) can be retimed")
    x = np.asarray(result.x, float)
    if scale is None and getattr(result.problem, "family", "") == "sphere":
        scale = getattr(result.problem, "scales", None)
        if scale is None:
            raise ValueError("a sphere result needs scale= (metres per unit radius, scalar "
                             "or one per vehicle) to be retimed")
    if scale is not None:
        s = np.asarray(scale, float)
        x = x * (s[None, :, None] if s.ndim == 1 else s)
    return retime(x, v_max, a_max, **options)


def limit_ratios(v: np.ndarray, a: np.ndarray, v_max: float | np.ndarray,
                 a_max: float | np.ndarray) -> tuple[float, float]:
    """(max |v| / v_max, max |a| / a_max) over samples (..., d) with per-axis limits (d,)."""
    d = np.shape(v)[-1]
    rv = np.abs(v) / _axis_limits(v_max, d, "v_max")
    ra = np.abs(a) / _axis_limits(a_max, d, "a_max")
    return float(rv.max(initial=0.0)), float(ra.max(initial=0.0))


def check_limits(traj: TimedPath, dt: float | None = None, *, tol: float = LIMIT_TOL
                 ) -> LimitCheck:
    """Check the per-axis limits of ``traj`` on its output samples.

    The samples are toppra's grid times, the midpoints between them and, when ``dt`` is
    given, every multiple of ``dt`` (the tracker's sample times).
    """
    t = traj.grid_times()
    if dt is not None:
        t = np.union1d(t, traj.sample(dt)[0])
    rv, ra = limit_ratios(traj(t, 1), traj(t, 2), traj.v_max, traj.a_max)
    return LimitCheck(max_velocity_ratio=rv, max_accel_ratio=ra, tolerance=tol,
                      samples=int(t.size))
