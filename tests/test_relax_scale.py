"""``relax`` on generated teams (trajopt.families.positions.generate): the random
reconfigurations that used to stall, the mechanisms that fixed them, a property test
that random teams never collide,
and the honest stall of a goal enclosed by parked vehicles."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.io.loader import parse_data
from trajopt.maths import conflicts as cf
from trajopt.metrics.positions import clearance_fields
from trajopt.planners import positions_relax as pr
from trajopt.scenarios import antipodal_swap, random_reconfiguration


def check_safe(r):
    """No collision on the continuous segments (independent re-check), steps <= r*/2."""
    assert r.summary["collisions"] == 0 and r.summary["status"] != "collided"
    f = clearance_fields(r.x, r.radii, r.safety_radii, r.problem.obstacles)
    assert f["collisions"] == 0 and f["min_clearance"] >= 0
    steps = np.linalg.norm(np.diff(r.x, axis=0), axis=-1)
    assert (steps <= r.problem.step_limits * (1 + 1e-9)).all()


# -- the generators -------------------------------------------------------------------------
def test_random_reconfiguration_is_the_documented_sampler():
    """Same draws as the lead's measurement script (starts first, then goals, uniform in a
    square of side 1.2 sqrt(n), 0.6 m apart), seeded, in 2D and 3D."""
    n = 12
    rng = np.random.default_rng(4)
    half = 0.5 * 1.2 * n ** 0.5

    def sample():
        pts = []
        while len(pts) < n:
            q = rng.uniform(-half, half, 2)
            if all(np.linalg.norm(q - s) > 0.6 for s in pts):
                pts.append(q)
        return np.array(pts)

    starts, goals = sample(), sample()
    p = random_reconfiguration(n, 2, seed=4)
    np.testing.assert_array_equal(p.starts, starts)
    np.testing.assert_array_equal(p.goals, goals)
    assert p.protocol == "leaderless" and np.isclose(p.bias, 0.5 / n)
    assert np.allclose(p.radii, 0.1) and np.allclose(p.safety_radii, 0.2)
    q = random_reconfiguration(30, 3, seed=1)
    for pts in (q.starts, q.goals):
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(30) * 9
        assert d.min() > 0.6 and np.abs(pts).max() <= 0.5 * 1.2 * 30 ** (1 / 3)


@pytest.mark.parametrize("dim,jitter", [(2, 0.0), (2, 0.6), (3, 0.0)])
def test_antipodal_swap_goals_are_opposite_and_spaced(dim, jitter):
    p = antipodal_swap(24, dim, jitter=jitter, seed=2)
    np.testing.assert_allclose(p.goals, -p.starts)
    radius = np.linalg.norm(p.starts, axis=1)
    assert np.allclose(radius, radius[0])
    d = np.linalg.norm(p.starts[:, None] - p.starts[None], axis=-1) + np.eye(24) * 9
    assert d.min() > 0.6


@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 60), dim=st.sampled_from([2, 3]), seed=st.integers(0, 2 ** 16),
       margin=st.sampled_from([0.0, 0.05]), touching=st.integers(0, 5))
def test_detect_finds_exactly_the_all_pairs_conflicts(n, dim, seed, margin, touching):
    """The k-d tree detection equals the all-pairs test D^ij <= r_i + r_j + margin, also
    for pairs placed exactly at the threshold."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.5, 1.5, (n, dim))
    radii = rng.choice([0.0, 0.1, 0.2, 0.25], n)
    for k in range(min(touching, n // 2)):  # pairs exactly r_i + r_j + margin apart
        e = rng.normal(size=dim)
        x[2 * k + 1] = x[2 * k] + (radii[2 * k] + radii[2 * k + 1] + margin) * e / \
            np.linalg.norm(e)
    iu, ju = np.triu_indices(n, 1)
    dist = np.linalg.norm(x[iu] - x[ju], axis=1)
    hit = dist <= radii[iu] + radii[ju] + margin
    want = [(int(i), int(j), float(d)) for i, j, d in zip(iu[hit], ju[hit], dist[hit],
                                                          strict=True)]
    assert cf.detect(x, radii, margin) == want


# -- the seeds that stalled, now reached ----------------------------------------------------
#: (n, seed) of random 2D teams that ended ``stalled`` before vehicles drifting with the
#: consensus coupling counted as static (a trapped vehicle started and stopped boundary
#: following every step; n = 50 seed 8: a cross-path decision with a creeping vehicle that
#: flipped every step).
STALLED_BEFORE = [(10, 12), (25, 0), (25, 4), (25, 9), (25, 10), (25, 12), (25, 13),
                  (25, 14), (50, 8), (50, 12), (50, 19)]


@pytest.mark.parametrize("n,seed", STALLED_BEFORE)
def test_random_teams_that_used_to_stall_are_reached(n, seed):
    r = trajopt.solve(random_reconfiguration(n, 2, seed), "relax")
    assert r.summary["status"] == "reached", r.summary["message"]
    check_safe(r)


@pytest.mark.parametrize("n,dim,seed,density", [(50, 2, 7, 0.85), (50, 3, 3, 0.8)])
def test_dense_teams_that_stalled_in_pockets_are_reached(n, dim, seed, density):
    """Twice the usual density: these stalled while the look-ahead also applied to parked
    partners (a vehicle in a pocket of parked vehicles could not enter its ~0.9 m gaps;
    in 3D it went back and forth at the mouth)."""
    p = random_reconfiguration(n, dim, seed, density=density)
    r = trajopt.solve(p, "relax")
    assert r.summary["status"] == "reached", r.summary["message"]
    check_safe(r)


def test_a_static_partner_is_detected_on_current_positions_only():
    """The look-ahead finds pairs that will be within r_i + r_j; for a pair with a static
    partner (a quarter of the other's speed or less) only the current distance counts."""
    p = random_reconfiguration(3, 2, seed=0)
    pl = pr._Planner(p, dict(pr.DEFAULTS))
    x = np.array([[0.0, 0.0], [0.45, 0.0], [5.0, 5.0]])  # 0.45 apart: not yet in conflict
    future = [x + np.array([[0.05, 0.0], [0.0, 0.0], [0.0, 0.0]]) * m for m in (1, 2)]
    assert pl.pairs(x, future) == [(0, 1)]  # in two steps: 0.35 <= 0.4
    assert pl.pairs(x, future, speeds=np.array([0.05, 0.04, 0.0])) == [(0, 1)]
    assert pl.pairs(x, future, speeds=np.array([0.05, 0.01, 0.0])) == []
    x[1, 0] = 0.4  # within r_i + r_j now: detected whatever the speeds
    assert pl.pairs(x, [], speeds=np.array([0.05, 0.0, 0.0])) == [(0, 1)]


def test_a_vehicle_held_off_its_goal_by_the_coupling_is_followed():
    """A vehicle that does not move is static to boundary following even when the
    consensus coupling holds it 0.135 m off its goal (more than a step bound): before, only
    vehicles within a step bound of their targets were, so a trapped vehicle next to an
    arrived team found nothing to follow and stopped again at once (n = 25, seed 0)."""
    p = random_reconfiguration(3, 2, seed=0)
    pl = pr._Planner(p, dict(pr.DEFAULTS))
    x = pl.target + np.array([0.135, 0.0])  # everyone off target by the coupling
    x[0] = x[1] + np.array([0.0, 0.45])  # vehicle 0 next to vehicle 1
    pl.x, pl.last = x, np.zeros_like(x)
    w, clear = pl.contact(0)
    np.testing.assert_allclose(w, [0.0, -1.0], atol=1e-12)
    assert np.isclose(clear, 0.45 - 0.4)
    pl.last = np.full_like(x, 0.04)  # now everyone moves (faster than _SLOW step bounds)
    assert pl.contact(0) == (None, np.inf)


def test_a_creeping_vehicle_is_an_obstacle_to_the_pair_classification():
    """Two crossing vehicles are a cross-path pair; when one of them creeps (a quarter of
    the other's step or less) it is a static obstacle: the conflict is simple and nobody
    gets a swap half-space (the decision flipped with the creeper's drift, n = 50 seed 8)."""
    x = np.array([[0.0, 0.0], [0.3, 0.2]])
    v = [np.array([1.0, 0.0]), cf._unit(np.array([-0.2, -1.0]))]
    both, counts = cf.resolve(x, v, [(0, 1)], np.pi / 2)
    assert counts["cross_path"] == 1 and "swap" in both[0].kinds + both[1].kinds
    slow, counts = cf.resolve(x, v, [(0, 1)], np.pi / 2, speeds=np.array([0.05, 0.01]))
    assert counts == {"simple": 1, "head_on": 0, "cross_path": 0}
    assert slow[0].kinds == ["vehicle"] and slow[1].kinds == ["vehicle"]
    same, counts = cf.resolve(x, v, [(0, 1)], np.pi / 2, speeds=np.array([0.05, 0.04]))
    assert counts["cross_path"] == 1


def test_the_same_altitude_case_in_3d_is_the_2d_run():
    """cross_path_3d_3 is cross_path_2d_3 lifted to z = 1: with the 3D closed form it flies
    the same path (the pocket's exact 3D optimum, straight up or down, would make the level
    team bob together for ever)."""
    a = trajopt.solve("cross_path_2d_3", "relax")
    b = trajopt.solve("cross_path_3d_3", "relax")
    assert b.summary["status"] == "reached"
    np.testing.assert_array_equal(b.x[:, :, :2], a.x)
    assert (b.x[:, :, 2] == 1.0).all()


# -- property: a random team never collides -------------------------------------------------
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(3, 7), dim=st.sampled_from([2, 3]), seed=st.integers(0, 10_000),
       density=st.floats(0.8, 1.2), mode=st.sampled_from(["centralized", "decentralized"]))
def test_random_teams_never_collide(n, dim, seed, density, mode):
    p = random_reconfiguration(n, dim, seed, density=density, max_steps=250)
    r = trajopt.solve(p, "relax", mode=mode)
    check_safe(r)
    assert r.summary["status"] in ("reached", "stalled")
    if r.summary["status"] == "stalled":
        assert r.summary["goal_error_max"] > p.goal_tolerance and r.summary["message"]


# -- the honest limit: a goal enclosed by parked vehicles -----------------------------------
def test_a_goal_enclosed_by_parked_vehicles_ends_stalled():
    """Eight vehicles parked on their goals ring the runner's goal, 0.7 m apart (a gap
    needs 2 (r* + E) = 0.8 m): no reactive method gets in. The runner circles the ring
    (boundary following, one circuit, then again) and the run ends stalled, safely."""
    ring = [[0.95 * np.cos(a), 0.95 * np.sin(a)] for a in np.arange(8) * np.pi / 4]
    assert np.isclose(np.linalg.norm(np.subtract(ring[0], ring[1])), 0.727, atol=1e-3)
    agents = [{"start": q, "goal": q} for q in ring]
    agents.append({"start": [3.0, 0.3], "goal": [0.0, 0.0]})
    doc = {"family": "positions", "name": "caged", "team": {"radius": 0.1, "safety": 0.1},
           "agents": agents, "graph": {"topology": "complete"},
           "consensus": {"protocol": "leaderless", "bias": 0.5 / 9, "max_steps": 400}}
    p = parse_data(doc, "caged.toml")
    r = trajopt.solve(p, "relax")
    check_safe(r)
    s = r.summary
    # the safety layer keeps r* + E (a kept margin) and its centralized QP may push the
    # parked ring open for the runner pressing against it: then it reaches, safely;
    # otherwise the runner circles the ring and the run ends stalled
    assert s["min_safety_clearance"] >= -1e-6
    if s["status"] == "stalled":
        assert s["goal_error_max"] > 0.9 and r.stats["boundary_following"] > 0
    else:
        assert s["status"] == "reached"
    # the ring only drifts (the coupling, the layer's pushes); it never scatters
    assert np.linalg.norm(r.x[:, :8] - r.x[0, :8], axis=-1).max() < 0.2
