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
    """Starts 2 (r* + E) apart with E = 0.01 m, the densest the loader accepts for a kept
    margin (the safety radii touch at the start): the pairs' separations are reduced to
    the fixed gaps less the planning margin, never below the kept radii sum. Safety is
    what is tested here: path and time are long at this density."""
    p = generated("antipodal", 12, dim, 2 * 0.10 / 0.09 * (1 + 1e-9), 0.01)
    rho = p.safety_radii
    assert np.linalg.norm(p.starts[0] - p.starts[1]) < (rho[0] + rho[1]) * 1.01 or dim == 3
    r = trajopt.solve(p, "scp", max_wall_s=3.0)   # what is returned at the budget
    _check_plan(p, r, 3.0, 20.0)
    assert worst_clearance(r.x, rho) >= -1e-6
    assert r.stats["warm"] == "crowd"
    assert r.stats["collisions_planned"] == 0


def test_random_dense_swap_at_minimum_spacing() -> None:
    p = generated("random_swap", 12, 2, 2 * 0.095 / 0.09 * (1 + 1e-9), 0.005, seed=3)
    r = trajopt.solve(p, "scp")
    _check_plan(p, r, 3.0, 8.0)
    assert worst_clearance(r.x, p.safety_radii) >= -1e-6


@pytest.mark.parametrize("dim", [2, 3])
def test_standard_crowd_meets_the_issue_bounds(dim: int) -> None:
    """Issue 15's crowd (3 r* spacing, E = 0.01 m) at N = 24: the SCP's own plan (clear of
    r* + E, or of the physical radii r*), path ratio 1.10 in 2D and 1.25 in 3D (the N = 100
    goals are 1.05 and 1.20, met there: the detour round the centre is a larger share of a
    small circle's diameter, and the small shell's horizon, the retimed crowd's arrival of
    37 steps, 1.85 straight-line times, leaves little room to straighten: ratio 1.22, 1.20
    with horizon = 40), makespan within 4 straight-line times (benchmarks/crowds.py
    measures the 2x of the goal at N = 100)."""
    p = generated("antipodal", 24, dim, 3, 0.01)
    r = trajopt.solve(p, "scp")
    _check_plan(p, r, 1.10 if dim == 2 else 1.25, 4.0)
    assert r.stats["plan"].split(":")[0] in ("scp", "scp at r*")


def test_one_sweep_still_returns_a_safe_plan() -> None:
    """Cut the SCP short (one sweep): whatever it returns -- its own feasible iterate or
    the crowd's trajectory at the kept radii -- keeps r* + E (E a kept margin) on every
    segment."""
    p = generated("antipodal", 24, 2, 3, 0.01)
    r = trajopt.solve(p, "scp", max_iter=1)
    _check_plan(p, r, 1.5, 3.0)
    assert worst_clearance(r.x, p.safety_radii) >= -1e-6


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
    assert st["horizon"] <= st["warm_steps"]     # not rounded up to whole knot segments
    _check_plan(p, r, 1.5, 4.0)
    assert r.x.shape[0] - 1 <= max(st["horizon"], st["warm_steps"])
    if st["plan"] != "scp" and not st["plan"].startswith("scp at r*"):
        return
    assert r.x.shape[0] - 1 <= st["horizon"]


def test_bad_warm_lateral_names_the_field() -> None:
    from trajopt.core.errors import ProblemError

    p = generated("antipodal", 4, 2, 3, 0.01)
    with pytest.raises(ProblemError, match="method.scp.warm_lateral"):
        trajopt.solve(p, "scp", warm_lateral=-1.0)


def test_dense_3d_crowd_is_clear_on_every_segment() -> None:
    """A dense 3D crowd (the antipodal shell of 40 at 3 r*, E = 0.01 m, every vehicle
    through the centre at once): whatever the SCP returns -- its own plan, clear of r* + E
    or only of r*, or the warm start's -- clears the physical radii on every straight
    segment of the whole trajectory (the independent checker above, over all pairs),
    within the step bounds, and arrives."""
    p = generated("antipodal", 40, 3, 3, 0.01)
    r = trajopt.solve(p, "scp")
    _check_plan(p, r, 1.25, 4.0)
    assert r.stats["collisions_planned"] == 0 and not r.stats["repaired"]
    gap = worst_clearance(r.x, p.radii)
    assert gap >= 0.0
    if r.stats["clear"] == "safety":   # planned at r* + E: that clearance too
        assert worst_clearance(r.x, p.safety_radii) >= -1e-9


def test_a_plan_clear_only_of_the_physical_radii_is_flagged_and_clear() -> None:
    """When the sweeps stop with every segment clear of r* but not of r* + E (here: a
    large E = 0.03 m, two sweeps: the first clears r*, the second aims at r* + E), the plan
    is the SCP's best such iterate, flagged as such with how far inside r* + E it comes,
    and the independent checker finds it clear of the physical radii on every segment
    (and inside the safety radii, as flagged); it is never a trajectory that enters r*."""
    from dataclasses import replace

    from trajopt.models.problem import DETECTION

    g = generated("antipodal", 24, 3, 3, 0.03)
    # E as the thesis's detection width: the kept radius is r*, so such a plan is one
    p = replace(g, agents=tuple(replace(a, safety_meaning=DETECTION) for a in g.agents))
    r = trajopt.solve(p, "scp", max_iter=2)
    _check_plan(p, r, 1.5, 4.0)
    st = r.stats
    assert st["clear"] == "physical" and st["plan"].startswith("scp at r*")
    assert st["deficit"] > 0 and st["collisions_planned"] == 0
    assert worst_clearance(r.x, p.radii) >= 0.0
    inside = worst_clearance(r.x, p.safety_radii)
    assert inside < 0 and inside == pytest.approx(st["safety_gap"], abs=1e-9)


def test_a_margin_crowd_stopped_early_keeps_r_star_plus_e() -> None:
    """The same crowd with E a kept margin (the generator's default) and the same two
    sweeps: whatever the SCP returns -- its plan, or the guard's replay of it through the
    safety layer -- keeps r* + E on every segment (the independent checker), never a plan
    only clear of r*."""
    p = generated("antipodal", 24, 3, 3, 0.03)
    r = trajopt.solve(p, "scp", max_iter=2)
    assert worst_clearance(r.x, p.safety_radii) >= -1e-6
    assert not str(r.stats.get("plan", "")).startswith("scp at r*:")
    assert r.summary["status"] in ("reached", "stalled")


def test_clearance_matches_an_independent_check() -> None:
    """planners.positions_scp.clearance (the acceptance test of an iterate clear of the
    physical radii) against the brute-force closest approach of every pair and interval:
    equal where some pair comes within the reach, and inf exactly where none does."""
    from trajopt.planners.positions_scp import CLEARANCE_REACH, clearance

    rng = np.random.default_rng(11)
    for trial in range(40):
        n, d = int(rng.integers(2, 9)), int(rng.choice([2, 3]))
        x = np.cumsum(rng.normal(scale=0.3, size=(6, n, d)), axis=0)
        radii = rng.uniform(0.05, 0.4, n)
        got = clearance(x, radii, [])
        want = worst_clearance(x, radii)
        if want < CLEARANCE_REACH:
            assert got == pytest.approx(want, abs=1e-12), trial
        else:
            assert got == np.inf, trial


def test_knot_segments_of_other_lengths_weigh_and_bound_as_their_steps() -> None:
    """HorizonQP with per-segment strides (the shorter last segment that ends the horizon
    on the warm start's arrival): the objective is the sum over segments of effort
    |dx|^2 / (S_k s), time (S_{k-1} + S_k) / 2 |x - x*|^2 / L and length |dx| / s, a
    uniform ``strides`` is the plain stride, and each segment's step cone is S_k s."""
    from trajopt.formulations.positions_scp import Cuts, HorizonQP

    rng = np.random.default_rng(2)
    n, d, M = 4, 3, 5
    kw = dict(M=M, starts=rng.normal(size=(n, d)), targets=rng.normal(size=(n, d)),
              stride=3, step=rng.uniform(0.5, 1.0, n), L=rng.uniform(1.0, 2.0, n),
              w_effort=0.7, w_time=0.3, w_length=1.0)
    plain, same = HorizonQP(**kw), HorizonQP(**kw, strides=np.full(M, 3))
    assert abs(plain.P - same.P).max() == 0 and np.array_equal(plain.q, same.q)
    seg = np.array([3, 3, 3, 3, 1])
    qp = HorizonQP(**kw, strides=seg)
    x = rng.normal(size=(M + 1, n, d))
    x[0], x[-1] = kw["starts"], kw["targets"]
    dx = np.diff(x, axis=0)
    s, L = kw["step"], kw["L"]
    want = (0.7 * (dx ** 2).sum(-1) / (seg[:, None] * s)).sum() \
        + (0.3 * (0.5 * (seg[:-1] + seg[1:]))[:, None]
           * ((x[1:-1] - kw["targets"]) ** 2).sum(-1) / L).sum() \
        + (np.linalg.norm(dx, axis=-1) / s).sum()
    assert qp.objective(x) == pytest.approx(want, rel=1e-12)
    prog, _ = qp.assemble(x, Cuts.empty(d), 1.0, 1e4)
    nn = prog.cones[0][1]   # the length bounds l <= S_k s (1 - STEP_MARGIN) end the rows
    bounds = prog.b[nn - M * n:nn].reshape(M, n)
    np.testing.assert_allclose(bounds, seg[:, None] * s[None] * (1 - 1e-7))
    with pytest.raises(ValueError):
        HorizonQP(**kw, strides=np.array([3, 3, 0, 3, 3]))


def test_bad_tol_clear_names_the_field() -> None:
    from trajopt.core.errors import ProblemError

    p = generated("antipodal", 4, 2, 3, 0.01)
    for bad in (-0.1, 2.0):
        with pytest.raises(ProblemError, match="method.scp.tol_clear"):
            trajopt.solve(p, "scp", tol_clear=bad)


def test_conflict_blocks_partition_the_team_and_keep_conflicts_together() -> None:
    """Every agent in exactly one block of at most ``size``; the two agents of a pair
    short of separation share a block whenever their conflict component fits in one."""
    from trajopt.planners.positions_scp import conflict_blocks

    rng = np.random.default_rng(4)
    for trial in range(60):
        n, size = int(rng.integers(2, 60)), int(rng.integers(1, 12))
        m = int(rng.integers(1, 2 * n))
        pairs = rng.integers(0, n, (m, 2))
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
        if not len(pairs):
            continue
        blocks = conflict_blocks(n, size, pairs)
        every = np.concatenate(blocks)
        assert np.array_equal(np.sort(every), np.arange(n)), trial
        assert all(0 < b.size <= size for b in blocks), trial
        home = np.empty(n, int)
        for k, b in enumerate(blocks):
            home[b] = k
        # components of the conflict graph (brute force)
        comp = np.arange(n)
        for _ in range(n):
            for a, b in pairs:
                lo = min(comp[a], comp[b])
                comp[comp == comp[a]] = lo
                comp[comp == comp[b]] = lo
        for a, b in pairs:
            if (comp == comp[a]).sum() <= size:
                assert home[a] == home[b], (trial, a, b)
