"""Method ``scp`` of the positions family (sequential convex programming) and the final
collision guard of the horizon methods.

Every trajectory is judged here by an independent checker: the closest approach of two
points moving linearly during an interval, in closed form, for every pair and interval
(nothing from trajopt.metrics, trajopt.models.geometry or the formulation)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.families.positions import PositionsProblem
from trajopt.formulations.positions_scp import closest_on_segments, pair_cuts, retime
from trajopt.io.loader import parse_data
from trajopt.models.result import Outcome
from trajopt.planners._horizon import guard
from trajopt.planners.positions_scp import guess, right_of
from trajopt.scenarios import antipodal_swap, random_reconfiguration


def closest_approach(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> float:
    """min over t in [0, 1] of |(a0 + t (a1 - a0)) - (b0 + t (b1 - b0))|, closed form."""
    r0 = a0 - b0
    v = (a1 - a0) - (b1 - b0)
    vv = float(v @ v)
    t = 0.0 if vv == 0.0 else min(1.0, max(0.0, -float(r0 @ v) / vv))
    return float(np.linalg.norm(r0 + t * v))


def worst_clearance(x: np.ndarray, radii: np.ndarray) -> float:
    """Smallest (closest approach - radii sum) over every pair and interval of x (K, n, d)."""
    K, n, _ = x.shape
    worst = np.inf
    for k in range(max(K - 1, 1)):
        a, b = x[k], x[min(k + 1, K - 1)]
        for i in range(n):
            for j in range(i + 1, n):
                worst = min(worst, closest_approach(a[i], b[i], a[j], b[j])
                            - radii[i] - radii[j])
    return worst


def crowd(n: int, dim: int, **kw) -> PositionsProblem:
    """The issue's crowd: r* = 0.09 m, 1 m/s (max_step r*/2 per dt = 0.045 s), starts 3 r*
    apart."""
    return antipodal_swap(n, dim, spacing=0.27, radius=0.09, safety=kw.pop("safety", 0.01),
                          dt=0.045, **kw)


def _steps_ok(x: np.ndarray, limits: np.ndarray) -> bool:
    return bool((np.linalg.norm(np.diff(x, axis=0), axis=-1) <= limits * (1 + 1e-6)).all())


@pytest.mark.parametrize("dim", [2, 3])
def test_antipodal_swap_from_the_symmetric_start(dim: int) -> None:
    p = crowd(8, dim)
    r = trajopt.solve(p, "scp")
    assert r.summary["status"] == "reached", r.message
    assert worst_clearance(r.x, p.radii) >= 0.0
    assert _steps_ok(r.x, p.step_limits)
    dist = np.linalg.norm(p.goals - p.starts, axis=1)
    ratio = r.summary["path_length_total"] / dist.sum()
    assert 1.0 <= ratio < 1.3
    # makespan within twice the straight-line time
    assert r.x.shape[0] - 1 <= 2 * np.ceil((dist / p.step_limits).max())
    assert np.allclose(r.x[0], p.starts) and np.allclose(r.x[-1], p.goals, atol=p.goal_tolerance)


def test_zero_safety_width_still_clears_the_physical_radii() -> None:
    p = crowd(6, 2, safety=0.0)
    r = trajopt.solve(p, "scp")
    assert r.summary["status"] == "reached"
    assert worst_clearance(r.x, p.radii) >= 0.0


@settings(max_examples=12, deadline=None)
@given(n=st.integers(2, 6), dim=st.sampled_from([2, 3]), seed=st.integers(0, 10_000))
def test_random_dense_teams_never_collide(n: int, dim: int, seed: int) -> None:
    """Small teams with starts and goals barely more than the avoidance distance apart: a
    plan is either collision-free on every segment or not a plan."""
    p = random_reconfiguration(n, dim, seed, spacing=0.45, density=0.7, radius=0.1,
                               safety=0.1, dt=0.1)
    r = trajopt.solve(p, "scp", max_iter=25)
    if r.outcome in (Outcome.CONVERGED, Outcome.STALLED):
        assert worst_clearance(r.x, p.radii) >= 0.0
        assert _steps_ok(r.x, p.step_limits)
    assert r.summary["status"] != "collided"


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=6, max_size=6), st.floats(0.05, 1.0),
       st.floats(0.0, 2 * np.pi), st.floats(-1, 1))
def test_per_interval_half_space_lemma(v: list[float], sigma: float, az: float, z: float
                                       ) -> None:
    """n . r_k >= sigma and n . r_{k+1} >= sigma with a unit n imply |r(tau)| >= sigma on
    the whole segment; and the normal at the nearest point of a clear segment keeps both
    ends on its side (the previous iterate satisfies its own linearisation)."""
    r0, r1 = np.array(v[:3]), np.array(v[3:])
    nrm = np.array([np.sqrt(1 - z * z) * np.cos(az), np.sqrt(1 - z * z) * np.sin(az), z])
    d = closest_approach(r0, r1, np.zeros(3), np.zeros(3))
    if nrm @ r0 >= sigma and nrm @ r1 >= sigma:
        assert d >= sigma - 1e-12
    c, dist = closest_on_segments(r0[None], r1[None])
    assert dist[0] == pytest.approx(d, abs=1e-12)
    # the normal's direction is only as exact as c's round-off (~1e-16 m) over the
    # distance: below a micrometre it is numerically undefined (hypothesis found
    # r0 = (0, 0, 1), r1 = (0, 4.6e-9, 0), a 2e-8 error in n_c . r0)
    if dist[0] > 1e-6:
        n_c = c[0] / dist[0]
        assert n_c @ r0 >= dist[0] - 1e-9 and n_c @ r1 >= dist[0] - 1e-9


def test_pair_cuts_find_every_close_pair() -> None:
    """The k-d tree search misses no pair that comes within sigma + extra."""
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(0, 0.1, (6, 12, 2)), axis=0)
    sigma = np.full((12, 12), 0.3)
    c = pair_cuts(x, sigma, 0.1, 0.0)
    found = set(zip(c.k.tolist(), c.i.tolist(), c.j.tolist(), strict=True))
    for k in range(5):
        for i in range(12):
            for j in range(i + 1, 12):
                near = closest_approach(x[k, i], x[k + 1, i], x[k, j], x[k + 1, j]) < 0.4
                assert near == ((k, i, j) in found)


def test_retime_keeps_relative_segments_and_bounds() -> None:
    rng = np.random.default_rng(1)
    knots = np.cumsum(rng.normal(0, 0.3, (5, 3, 2)), axis=0)
    step = np.array([0.1, 0.2, 0.15])
    fine = retime(knots, 2, step)
    assert _steps_ok(fine, step)
    # every fine sample lies on its knot segment at the same fraction for all agents
    for s in fine:
        k = np.argmin([closest_approach(knots[m, 0], knots[m + 1, 0], s[0], s[0])
                       for m in range(4)])
        a, b = knots[k], knots[k + 1]
        seg = b[0] - a[0]
        tau = float((s[0] - a[0]) @ seg / (seg @ seg))
        assert np.allclose(s, a + tau * (b - a), atol=1e-9)


def test_guess_breaks_the_symmetry_consistently() -> None:
    """Antipodal partners bend to opposite sides, so their guesses pass each other."""
    p = crowd(6, 3)
    side = right_of(p.goals - p.starts)
    assert np.allclose(np.linalg.norm(side, axis=1), 1)
    assert np.allclose(np.einsum("nd,nd->n", side, p.goals - p.starts), 0, atol=1e-12)
    g = guess(p.starts, p.goals, p.step_limits, 120, 0.1, 0.0)
    assert np.allclose(g[0], p.starts) and np.allclose(g[-1], p.goals)
    assert _steps_ok(g, p.step_limits)


def test_cross_check_against_the_nlp() -> None:
    """On a small swap the SCP's plan is about as short as the NLP's optimum."""
    p = crowd(4, 2)
    a = trajopt.solve(p, "scp")
    b = trajopt.solve(p, "nlp")
    assert a.summary["status"] == b.summary["status"] == "reached"
    la, lb = a.summary["path_length_total"], b.summary["path_length_total"]
    assert la <= 1.05 * lb
    assert worst_clearance(a.x, p.radii) >= 0 and worst_clearance(b.x, p.radii) >= 0
    # both methods ran the final guard, which found nothing to repair
    for r in (a, b):
        assert r.stats["collisions_planned"] == 0 and r.stats["repaired"] is False


def test_goal_inside_a_closed_ring_is_not_a_plan() -> None:
    """The loader accepts a goal walled in by overlapping spheres; no method can get there,
    and the SCP says so (stalled, or an error) instead of returning a plan."""
    ring = [{"type": "sphere", "center": [0.5 * np.cos(a), 0.5 * np.sin(a)], "radius": 0.25}
            for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
    doc = {"family": "positions", "name": "walled", "team": {"radius": 0.1, "safety": 0.0},
           "agents": [{"start": [-2, 0.05], "goal": [0, 0]}, {"start": [2, 0], "goal": [2, 1]}],
           "graph": {"topology": "complete"}, "obstacles": ring}
    p = parse_data(doc, None)
    r = trajopt.solve(p, "scp", max_iter=10)
    assert r.outcome in (Outcome.STALLED, Outcome.ERROR), r.message
    assert r.summary["status"] in ("stalled", "error") and r.message
    if r.outcome == Outcome.STALLED:
        assert r.summary["collisions"] == 0


def test_horizon_too_short_is_infeasible() -> None:
    r = trajopt.solve(crowd(4, 2), "scp", horizon=10)
    assert r.outcome == Outcome.INFEASIBLE and "horizon" in r.message


def test_sphere_obstacle_is_avoided() -> None:
    doc = {"family": "positions", "name": "ball", "team": {"radius": 0.1, "safety": 0.05},
           "agents": [{"start": [-1, 0.01], "goal": [1, 0]}, {"start": [1, 0], "goal": [-1, 0]}],
           "graph": {"topology": "complete"},
           "obstacles": [{"type": "sphere", "center": [0, 0], "radius": 0.3}]}
    p = parse_data(doc, None)
    r = trajopt.solve(p, "scp")
    assert r.summary["status"] == "reached", r.message
    ob = p.obstacles[0]
    for k in range(r.x.shape[0] - 1):
        for i in range(2):
            gap = closest_approach(r.x[k, i], r.x[k + 1, i], ob.center, ob.center)
            assert gap >= ob.radius + p.radii[i]


def test_bad_options_name_the_field() -> None:
    with pytest.raises(ProblemError, match="method.scp.block"):
        trajopt.solve(crowd(4, 2), "scp", block=0)


@pytest.mark.parametrize("dim", [2, 3])
def test_guard_never_returns_a_collision_as_a_plan(dim: int) -> None:
    """A planted head-on plan through each other: replayed collision-free, or an error."""
    p = crowd(4, dim)
    K = 120
    tau = np.linspace(0, 1, K)[:, None, None]
    x = (1 - tau) * p.starts[None] + tau * p.goals[None]
    assert worst_clearance(x, p.radii) < 0
    stats: dict = {}
    y, outcome, msg = guard(p, x, Outcome.CONVERGED, "", stats)
    assert stats["collisions_planned"] > 0 and "colliding" in msg
    if outcome in (Outcome.CONVERGED, Outcome.STALLED):
        assert stats["repaired"] and worst_clearance(y, p.radii) >= 0
        assert _steps_ok(y, p.step_limits)
    else:
        assert outcome == Outcome.ERROR
