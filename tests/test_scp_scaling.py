"""Method ``scp`` at the edge of what the loader accepts: the scaling changes (the crowd
warm start, the capped stride, the reduced separations of close fixed knots, the feasible
fallback) must never cost safety.

Every trajectory is judged by an independent checker: the closest approach of two points
moving linearly during an interval, in closed form, vectorised over every pair and
interval (nothing from trajopt.metrics, trajopt.models.geometry or the formulation)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import trajopt
from trajopt.io.loader import parse_data
from trajopt.planners.positions_scp import MARGIN, pair_sigma


def worst_clearance(x: np.ndarray, radii: np.ndarray) -> float:
    """min over intervals and pairs of (closest approach on the segment - radii sum)."""
    x = np.asarray(x, float)
    n = x.shape[1]
    i, j = np.triu_indices(n, 1)
    r0 = x[:-1, i] - x[:-1, j]                        # (K-1, pairs, d)
    v = (x[1:, i] - x[1:, j]) - r0
    vv = np.einsum("kpd,kpd->kp", v, v)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(vv > 0, -np.einsum("kpd,kpd->kp", r0, v) / vv, 0.0)
    t = np.clip(t, 0.0, 1.0)
    gap = np.linalg.norm(r0 + t[..., None] * v, axis=-1) - (radii[i] + radii[j])[None]
    return float(gap.min())


def generated(kind: str, n: int, dim: int, spacing_radii: float, safety: float, **kw):
    """A ``[generate]`` crowd through the loader, as a file would give it (r* = 0.09 m,
    1 m/s, max_step r*/2)."""
    gen = {"kind": kind, "n": n, "dim": dim, "radius": 0.09, "safety": safety,
           "spacing_radii": spacing_radii, "speed": 1.0, "max_step": 0.045, **kw}
    return parse_data({"family": "positions", "generate": gen}, Path(f"edge_{kind}.toml"))


def _check_plan(p, r, ratio_max: float, makespan_max: float) -> None:
    assert r.summary["status"] == "reached", r.message
    assert worst_clearance(r.x, p.radii) >= 0.0
    steps = np.linalg.norm(np.diff(r.x, axis=0), axis=-1)
    assert (steps <= p.step_limits * (1 + 1e-6)).all()
    dist = np.linalg.norm(p.goals - p.starts, axis=1)
    ratio = np.linalg.norm(np.diff(r.x, axis=0), axis=-1).sum() / dist.sum()
    assert 1.0 <= ratio <= ratio_max
    # makespan within makespan_max straight-line times (issue 15 asks 2 at 3 r* spacing)
    assert r.x.shape[0] - 1 <= makespan_max * np.ceil((dist / p.step_limits).max())


@pytest.mark.parametrize("dim", [2, 3])
def test_antipodal_at_the_densest_spacing_the_loader_allows(dim: int) -> None:
    """Starts 2.05 r* apart (the loader needs > 2 r*) with E = 0.01 m: the starts are
    closer than the safety radii sum, so the pairs' separations are reduced to the fixed
    gaps, never below r*_i + r*_j. Safety is what is tested here: path and time are
    long at this density (3D: 12 vehicles of radius 0.09 m on a shell of radius 0.18 m)."""
    p = generated("antipodal", 12, dim, 2.05, 0.01)
    rho = p.safety_radii
    assert np.linalg.norm(p.starts[0] - p.starts[1]) < rho[0] + rho[1] or dim == 3
    r = trajopt.solve(p, "scp", max_wall_s=3.0)   # what is returned at the budget
    _check_plan(p, r, 3.0, 20.0)
    assert r.stats["warm"] == "crowd"
    assert r.stats["collisions_planned"] == 0


def test_random_dense_swap_at_minimum_spacing() -> None:
    p = generated("random_swap", 12, 2, 2.05, 0.005, seed=3)
    r = trajopt.solve(p, "scp")
    _check_plan(p, r, 3.0, 8.0)


@pytest.mark.parametrize("dim", [2, 3])
def test_standard_crowd_meets_the_issue_bounds(dim: int) -> None:
    """Issue 15's crowd (3 r* spacing, E = 0.01 m) at N = 24: the SCP's own plan, path
    ratio 1.10 in 2D and 1.25 in 3D (the N = 100 goals are 1.05 and 1.20: the detour round
    the centre is a larger share of a small circle's diameter; in 3D the horizon is the
    retimed arrival of a crowd that swerves rather than waits, 38 steps instead of 72,
    makespan 1.71 s instead of 2.88 s, for a ratio 1.23 instead of 1.18), makespan within
    4 straight-line times (the small shell crowds the centre more than at N = 100, where
    benchmarks/crowds.py measures the 2x of the goal)."""
    p = generated("antipodal", 24, dim, 3, 0.01)
    r = trajopt.solve(p, "scp")
    _check_plan(p, r, 1.10 if dim == 2 else 1.25, 4.0)
    assert r.stats["plan"] == "scp"


def test_one_sweep_still_returns_a_safe_plan() -> None:
    """Cut the SCP short (one sweep): whatever it returns -- its own feasible iterate or
    the warm start's trajectory -- clears the physical radii on every segment."""
    p = generated("antipodal", 24, 2, 3, 0.01)
    r = trajopt.solve(p, "scp", max_iter=1)
    _check_plan(p, r, 1.5, 3.0)


def test_bend_guess_still_available() -> None:
    p = generated("antipodal", 8, 2, 3, 0.01)
    r = trajopt.solve(p, "scp", warm="bend")
    assert r.stats["warm"] == "bend"
    _check_plan(p, r, 1.3, 2.5)


def test_pair_sigma_fits_the_fixed_knots() -> None:
    rng = np.random.default_rng(0)
    n = 30
    starts = rng.uniform(-1, 1, (n, 2))
    targets = rng.uniform(-1, 1, (n, 2))
    radii = np.full(n, 0.01)
    rho = radii + rng.uniform(0, 0.2, n)
    sigma = pair_sigma(starts, targets, radii, rho)
    full = rho[:, None] + rho[None, :]
    phys = radii[:, None] + radii[None, :]
    assert np.allclose(sigma, sigma.T)
    assert (sigma <= full + 1e-15).all() and (sigma >= phys - 1e-15).all()
    for pts in (starts, targets):
        gap = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        off = ~np.eye(n, dtype=bool)
        ok = (sigma + MARGIN <= gap) | (sigma == phys)
        assert ok[off].all()


def test_retime_warp_keeps_the_order_of_configurations_within_the_bounds() -> None:
    """The warped warm start: the same start and end, every step within the bounds, every
    sample on the original trajectory at one common time for the whole team, and a
    trajectory whose fastest agent is always at its bound is left as it is."""
    from trajopt.planners.positions_scp import retime_warp

    rng = np.random.default_rng(5)
    step = rng.uniform(0.5, 1.0, 6)
    d = rng.normal(size=(40, 6, 3))
    d *= (step / np.linalg.norm(d, axis=-1))[..., None]      # every agent at its bound
    slow = rng.uniform(0.1, 1.0, (40, 1, 1))                  # the whole team slowed
    x = np.concatenate([np.zeros((1, 6, 3)), np.cumsum(d * slow, axis=0)])
    y = retime_warp(x, step)
    assert y.shape[0] - 1 == int(np.ceil(slow.sum() - 1e-9)) < 40
    np.testing.assert_array_equal(y[0], x[0])
    np.testing.assert_array_equal(y[-1], x[-1])
    assert (np.linalg.norm(np.diff(y, axis=0), axis=-1) <= step * (1 + 1e-12)).all()
    # each sample is x at one warped time for all agents: the same fraction of one segment
    for k in range(y.shape[0]):
        seg = x[1:] - x[:-1]
        frac = np.einsum("knd,knd->kn", y[k] - x[:-1], seg) / np.einsum("knd,knd->kn", seg, seg)
        on = np.linalg.norm(x[:-1] + frac[..., None] * seg - y[k], axis=-1).max(axis=1)
        j = int(np.argmin(on + (np.ptp(frac, axis=1) > 1e-9)))
        assert on[j] < 1e-9 and -1e-9 <= frac[j, 0] <= 1 + 1e-9
    np.testing.assert_allclose(retime_warp(x[:2], step), x[:2])
    full = np.concatenate([np.zeros((1, 6, 3)), np.cumsum(d, axis=0)])
    np.testing.assert_allclose(retime_warp(full, step), full, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_the_horizon_is_the_retimed_warm_starts_arrival(dim: int) -> None:
    """The horizon is the crowd warm start's arrival after the team-wide time warp (never
    longer than the crowd took), and the plan is collision-free within it."""
    p = generated("antipodal", 16, dim, 3, 0.01)
    r = trajopt.solve(p, "scp")
    st = r.stats
    assert st["warm"] == "crowd"
    S = st["stride"]
    assert st["horizon"] < st["warm_steps"] + S
    _check_plan(p, r, 1.5, 4.0)
    assert r.x.shape[0] - 1 <= max(st["horizon"], st["warm_steps"])


def test_bad_warm_lateral_names_the_field() -> None:
    from trajopt.core.errors import ProblemError

    p = generated("antipodal", 4, 2, 3, 0.01)
    with pytest.raises(ProblemError, match="method.scp.warm_lateral"):
        trajopt.solve(p, "scp", warm_lateral=-1.0)
