"""The deviation budget of the retimed reference (issue 25, deliverable 4).

The retimer certifies, per vehicle, how far its reference strays from the plan. These
tests measure the reference independently (dense samples against the plan's polyline and
the plan's continuous pair distances, closed forms written here) and check the
certificate, the budget, and the bound it is built from.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.tracking.fit import DEVIATION_TOL, spline_offsets
from trajopt.tracking.retime import check_limits, retime

#: Dense evaluation points per knot interval when a spline is measured here.
DENSE = 2001
#: Dense sample times per second of a retimed reference, on top of toppra's grid times.
SAMPLES_PER_S = 200
#: How much the spline bound may over-estimate the densely measured distance: 1.22 is the
#: worst seen over 20 000 random intervals; 1.5 flags a bound that has gone loose.
BOUND_LOOSENESS = 1.5
#: Relative round-off of evaluating a spline and a chord (times the coordinates' size).
FP_REL = 1e-12
#: Guards a division by a zero-length segment (its projection is then 0 anyway).
TINY = np.finfo(float).tiny
#: Round-off allowed in the measured distances, metres.
ROUND = 1e-9


def point_polyline_distance(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point p (M, d) to the polyline poly (K, d) as a set, metres."""
    if len(poly) == 1:
        return np.linalg.norm(p - poly[0], axis=1)
    a, b = poly[:-1], poly[1:]
    ab = b - a
    ab2 = np.maximum((ab * ab).sum(axis=1), TINY)
    lam = np.clip(((p[:, None, :] - a[None]) * ab[None]).sum(axis=2) / ab2, 0.0, 1.0)
    near = a[None] + lam[..., None] * ab[None]
    return np.linalg.norm(p[:, None, :] - near, axis=2).min(axis=1)


def continuous_pair_min(x: np.ndarray) -> np.ndarray:
    """Smallest distance of every pair over the linearly interpolated samples x (K, n, d),
    both vehicles moving at once (closed form per interval), shape (n, n), metres."""
    K, n, _ = x.shape
    out = np.full((n, n), np.inf)
    for i in range(n):
        for j in range(i + 1, n):
            r = x[:, i] - x[:, j]
            r0, dr = r[:-1], np.diff(r, axis=0)
            dd = np.maximum((dr * dr).sum(axis=1), TINY)
            mu = np.clip(-(r0 * dr).sum(axis=1) / dd, 0.0, 1.0)
            m = np.linalg.norm(r0 + mu[:, None] * dr, axis=1).min() if K > 1 \
                else np.linalg.norm(r[0])
            out[i, j] = out[j, i] = m
    return out


def reference_samples(traj) -> np.ndarray:
    """The reference at toppra's grid times, their midpoints and a dense uniform grid,
    shape (M, n, d)."""
    t = np.union1d(traj.grid_times(),
                   np.linspace(0, traj.duration, int(traj.duration * SAMPLES_PER_S) + 2))
    return traj(t)


def jittery_team_plan(seed: int, n: int, K: int, jitter: float) -> np.ndarray:
    """A per-step-like team plan: smooth random curves plus step-to-step jitter,
    shape (K, n, 2), metres."""
    rng = np.random.default_rng(seed)
    turn = np.cumsum(rng.normal(scale=0.25, size=(K, n)), axis=0)
    step = np.stack([np.cos(turn), np.sin(turn)], axis=-1) * rng.uniform(0.05, 0.3, (1, n, 1))
    x = np.cumsum(step, axis=0) + rng.uniform(-2, 2, (1, n, 2))
    return x + rng.normal(scale=jitter, size=x.shape)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 12), st.sampled_from([1e-3, 0.1, 1.0, 5.0]))
def test_spline_bound_is_an_upper_bound_and_close(seed, m, spread):
    import toppra

    rng = np.random.default_rng(seed)
    n, d = 2, 3
    knots = np.cumsum(rng.normal(scale=spread, size=(m, n * d)), axis=0)
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(knots, axis=0), axis=1))])
    geo = toppra.SplineInterpolator(ss, knots, bc_type="natural" if m < 4 else "not-a-knot")
    bound = spline_offsets(geo, knots, ss, n, d)
    fp = FP_REL * (1.0 + np.abs(knots).max())  # round-off of evaluating spline and chord
    lam = np.linspace(0.0, 1.0, DENSE)
    for k in range(m - 1):
        s = ss[k] + lam * (ss[k + 1] - ss[k])
        line = knots[k] + lam[:, None] * (knots[k + 1] - knots[k])
        off = np.linalg.norm((geo(s) - line).reshape(-1, n, d), axis=-1).max(axis=0)
        assert np.all(off <= bound[k] + fp)
        assert np.all(bound[k] <= BOUND_LOOSENESS * off + fp)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 3), st.integers(3, 40),
       st.sampled_from([0.0, 0.002, 0.01]),
       st.lists(st.sampled_from([0.0, 0.001, 0.0075, 0.025]), min_size=3, max_size=3))
def test_the_reference_keeps_within_its_certified_deviation(seed, n, K, jitter, budgets):
    """Measured independently on dense samples: each vehicle's reference stays within its
    certified deviation of its plan polyline, the certificate is within the budget, every
    pair keeps the plan's smallest distance less the two deviations, and the limits
    hold."""
    x = jittery_team_plan(seed, n, K, jitter)
    budget = np.array(budgets[:n])
    traj = retime(x, 1.0, 0.5, simplify=0.01, max_deviation=budget)
    dev = traj.vehicle_deviation
    assert dev.shape == (n,) and np.all(dev <= budget + DEVIATION_TOL)
    assert traj.path_deviation == pytest.approx(dev.max())
    ref = reference_samples(traj)
    for i in range(n):
        far = point_polyline_distance(ref[:, i], x[:, i]).max()
        assert far <= dev[i] + ROUND, (i, far, dev[i])
    plan_min = continuous_pair_min(x)
    for i in range(n):
        for j in range(i + 1, n):
            got = np.linalg.norm(ref[:, i] - ref[:, j], axis=1).min()
            assert got >= plan_min[i, j] - dev[i] - dev[j] - ROUND
    assert check_limits(traj, 1 / 30).ok
    np.testing.assert_allclose(traj.end, x[-1], atol=0)


def arc_plan(chord: float, radius: float, samples: int) -> np.ndarray:
    """One vehicle on a polyline inscribed in a circle: chords of ``chord`` metres, each
    turning by less than the corner angle, so that one spline flies the whole arc."""
    step = 2 * np.arcsin(chord / (2 * radius))
    a = np.arange(samples) * step
    return np.stack([radius * np.sin(a), radius * (1 - np.cos(a))], axis=1)


#: E of the issue's held-out crowds, metres, and the default budget E/4.
CROWD_E = 0.03
CROWD_BUDGET = CROWD_E / 4


def test_without_a_budget_the_spline_strays_past_e_over_4_and_the_budget_holds_it():
    """A plan of 0.6 m chords on a 4 m circle (8.6 deg turns, no corner): a spline through
    its samples follows the circle, 1.1 cm off the chords (the sagitta c^2 / 8R), which a
    zero-margin plan with E = 3 cm cannot afford (E/4 = 7.5 mm). Held to the budget the
    knots bend it back."""
    x = arc_plan(0.6, 4.0, 12)
    sagitta = 0.6 ** 2 / (8 * 4.0)
    free = retime(x, 1.0, 0.5, simplify=0.01)
    far_free = point_polyline_distance(reference_samples(free)[:, 0], x).max()
    assert far_free > 1.3 * CROWD_BUDGET and far_free == pytest.approx(sagitta, rel=0.2)
    held = retime(x, 1.0, 0.5, simplify=0.01, max_deviation=CROWD_BUDGET)
    far = point_polyline_distance(reference_samples(held)[:, 0], x).max()
    assert far <= held.path_deviation + ROUND and held.path_deviation <= CROWD_BUDGET
    assert held.pieces == 1 and check_limits(held, 1 / 30).ok


def test_a_zero_budget_flies_the_polyline_itself():
    """Budget 0: nothing may be dropped or rounded, so every turn becomes a stop and the
    reference lies on the plan's polyline."""
    x = arc_plan(0.3, 1.0, 6)
    traj = retime(x, 1.0, 0.5, simplify=0.01, max_deviation=0.0)
    assert traj.path_deviation <= DEVIATION_TOL and traj.pieces == len(x) - 1
    assert point_polyline_distance(reference_samples(traj)[:, 0], x).max() <= ROUND
    np.testing.assert_allclose(traj(traj.sample_times), x[:, None, :], atol=1e-9)


def test_a_vehicle_at_rest_costs_nothing():
    """A hovering vehicle with no budget does not hold back a moving one with a budget:
    its coordinates are constant, so it is always on its chord."""
    x = np.zeros((10, 2, 2))
    x[:, 0] = arc_plan(0.3, 2.0, 10)
    x[:, 1] = [5.0, 5.0]
    traj = retime(x, 1.0, 0.5, simplify=0.01, max_deviation=[0.01, 0.0])
    assert traj.pieces == 1 and traj.vehicle_deviation[1] <= DEVIATION_TOL


@pytest.mark.parametrize("bad", [-0.01, np.nan, [0.01, 0.02, 0.03], [[0.01]]])
def test_a_bad_budget_is_rejected(bad):
    with pytest.raises(ValueError, match="max_deviation"):
        retime(np.zeros((3, 2, 2)) + np.arange(3)[:, None, None], max_deviation=bad)


def test_the_summary_reports_the_budget_left_for_tracking():
    """A61 flies straight waypoint legs: the reference is the plan (deviation 0), so the
    whole E = 0.1 m is left for tracking, and the flight used its max tracking error."""
    r = trajopt.solve("track_a61_waypoints")
    s = r.summary
    assert s["retime_path_deviation"] == pytest.approx(0.0, abs=1e-12)
    assert s["tracking_budget"] == pytest.approx(0.1, abs=1e-12)
    assert s["tracking_budget_margin"] == pytest.approx(0.1 - s["tracking_max_error"],
                                                        abs=1e-12)
    np.testing.assert_allclose(r.arrays["ref_deviation"], 0.0, atol=1e-12)


def test_a62_reference_keeps_the_kept_radii_less_its_deviation():
    """The relax plan of A.6.2 keeps r* + E from drone 3; its reference keeps at least
    that less the follower's certified deviation, within the default budget E/4."""
    r = trajopt.solve("track_a62_two_drone")
    s, plan = r.summary, r.parts["plan"].summary
    E = r.problem.agents[0].safety
    assert s["retime_path_deviation"] <= E / 4 + DEVIATION_TOL
    assert s["tracking_budget"] >= 3 * E / 4 - DEVIATION_TOL
    assert s["reference_min_safety_clearance"] >= \
        plan["min_safety_clearance"] - s["retime_path_deviation"] - ROUND


# -- the flown guarantee -------------------------------------------------------------------
#
# A plan that keeps r* + E, retimed within the budget and flown with every drone's tracking
# error below the budget left to it, is flown without a collision. The plans are built
# here, their radii fitted so that the closest pair keeps r* + E with zero margin, and the
# flights are judged by the closed form above (continuous_pair_min on the flown samples),
# not by trajopt's metrics.

#: Physical radius below which a generated team is too tight to mean anything, metres.
MIN_RADIUS = 0.02
#: Range of the drones' safety widths E, metres.
E_RANGE = (0.04, 0.12)
#: Smallest spacing of a rigid formation's members, metres.
FORMATION_SPACING = 0.45
#: Radius of the disc a rigid formation is drawn in, metres.
FORMATION_DISC = 0.8
#: Strongest gust std the property test draws, m/s^2 (about 10 cm of tracking error: the
#: premise fails for many such draws, and the distance inequality is checked anyway).
GUST_MAX = 0.1
#: Hold after the reference ends, seconds (the drones settle on their goals).
SETTLE = 2.0


def rigid_plan(rng: np.random.Generator, n: int, K: int) -> np.ndarray:
    """A formation carried along a random polyline while it turns: every pair keeps its
    distance at the samples (the linear interpolation between them cuts corners a little),
    so the closest pair is at its smallest distance the whole time. Shape (K, n, 2)."""
    pts: list[np.ndarray] = []
    while len(pts) < n:  # rejection sampling: at most a few dozen draws for n <= 4
        p = rng.uniform(-FORMATION_DISC, FORMATION_DISC, 2)
        if np.linalg.norm(p) <= FORMATION_DISC and all(
                np.linalg.norm(p - q) >= FORMATION_SPACING for q in pts):
            pts.append(p)
    form = np.array(pts)
    via = rng.uniform(-1.5, 1.5, (3, 2))
    s = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 1.0, K - 1))])
    s /= s[-1]
    legs = np.minimum((s * 2).astype(int), 1)
    lam = s * 2 - legs
    centre = via[legs] + lam[:, None] * (via[legs + 1] - via[legs])
    theta = rng.uniform(-np.pi, np.pi) * s
    c, si = np.cos(theta), np.sin(theta)
    rot = np.stack([np.stack([c, -si], -1), np.stack([si, c], -1)], -2)  # (K, 2, 2)
    return centre[:, None, :] + np.einsum("kab,nb->kna", rot, form)


def swap_plan(rng: np.random.Generator, n: int, K: int) -> np.ndarray:
    """Two drones swap ends of a 2 m line, one detouring above and one below it, the second
    lagging the first, with per-step jitter; the others hover 1.5 m away. (K, n, 2)."""
    h = rng.uniform(0.25, 0.5)
    lag = rng.uniform(0.0, 0.3)
    s = np.linspace(0.0, 1.0, K)
    u = np.clip((s - lag * np.r_[0.0, 1.0][:, None]) / (1 - lag), 0.0, 1.0)  # (2, K)
    x = np.zeros((K, n, 2))
    x[:, 0, 0], x[:, 1, 0] = -1 + 2 * u[0], 1 - 2 * u[1]
    x[:, 0, 1], x[:, 1, 1] = h * np.sin(np.pi * u[0]), -h * np.sin(np.pi * u[1])
    x[:, :2] += rng.normal(scale=rng.uniform(0.0, 0.003), size=(K, 2, 2)) * \
        ((u.T > 0) & (u.T < 1))[:, :, None]  # jitter while moving, none at the ends
    for i in range(2, n):
        x[:, i] = [-1.5 + 1.5 * (i - 2), 1.5]
    return x


def fitted_team(rng: np.random.Generator, plan: np.ndarray) -> tuple[float, np.ndarray]:
    """Random safety widths E (n,) and the largest common r* with which ``plan`` keeps
    every pair r*_i + E_i + r*_j + E_j apart: zero margin for the closest pair."""
    n = plan.shape[1]
    E = rng.uniform(*E_RANGE, n)
    D = continuous_pair_min(plan)
    i, j = np.triu_indices(n, 1)
    r = float(np.min((D[i, j] - E[i] - E[j]) / 2))
    assert r > MIN_RADIUS, "the generators keep their pairs apart"
    return r, E


def fly(plan: np.ndarray, r: float, E: np.ndarray, dist):
    """Fly ``plan`` with trajopt's tracking pipeline (retime within E/4, default PID)."""
    from trajopt.families.tracking import TrackingProblem
    from trajopt.models.problem import Agent, frozen_array

    n = plan.shape[1]
    agents = tuple(Agent(name=f"d{i}", start=frozen_array(plan[0, i]), radius=r,
                         safety=float(E[i])) for i in range(n))
    p = TrackingProblem(name="flown_guarantee", family="tracking", dim=2, agents=agents,
                        plan_source="waypoints",
                        waypoints=tuple(frozen_array(plan[1:, i]) for i in range(n)),
                        disturbances=dist, settle_time=SETTLE)
    return trajopt.solve(p)


def flown_check(plan: np.ndarray, r: float, E: np.ndarray, res) -> bool:
    """Judge one flight; returns whether the premise held (every drone's tracking error,
    plus its reference's chord sag between samples, below E - its reference deviation).

    Always: every flown pair keeps the plan's smallest distance less both drones'
    deviation, sag and tracking error. With the premise: no pair closer than 2 r*."""
    from trajopt.tracking.retime import LIMIT_TOL

    p = res.problem
    x, x_ref = res.x, res.arrays["x_ref"]
    dev = res.arrays["ref_deviation"]
    assert res.summary["retime_limits_ok"]
    assert np.all(dev <= p.deviation_budgets + DEVIATION_TOL)
    error = np.linalg.norm(x - x_ref, axis=-1).max(axis=0)  # (n,) at the flown samples
    dt = float(res.t[1] - res.t[0])
    sag = np.sqrt(p.dim) * float(p.a_max.max()) * (1 + LIMIT_TOL) * dt ** 2 / 8
    used = dev + error + sag
    D_plan, D_flown = continuous_pair_min(plan), continuous_pair_min(x)
    n = plan.shape[1]
    for i in range(n):
        for j in range(i + 1, n):
            assert D_flown[i, j] >= D_plan[i, j] - used[i] - used[j] - ROUND
    premise = bool(np.all(used < E))
    if premise:
        i, j = np.triu_indices(n, 1)
        assert np.all(D_flown[i, j] > 2 * r), "collided although the premise held"
        assert res.summary["collisions"] == 0
    return premise


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["rigid", "swap"]),
       n=st.integers(2, 4), K=st.integers(15, 50),
       noise=st.floats(0.0, 0.005), dropout=st.floats(0.0, 0.05),
       gust=st.floats(0.0, GUST_MAX))
def test_a_plan_keeping_r_plus_e_flown_within_the_budget_never_collides(
        seed, kind, n, K, noise, dropout, gust):
    from trajopt.tracking.tracker import Disturbances

    rng = np.random.default_rng(seed)
    plan = (rigid_plan if kind == "rigid" else swap_plan)(rng, n, K)
    r, E = fitted_team(rng, plan)
    dist = Disturbances(noise_std=noise, dropout=dropout, gust_std=gust, seed=seed)
    event(f"premise held: {flown_check(plan, r, E, fly(plan, r, E, dist))}")


#: Seeded draws of the premise-rate check, how many must meet the premise, and their
#: gusts, m/s^2: with the default PID (Kp 0.9/s^2) a steady gust a moves a drone about
#: a / Kp, so 0.01 m/s^2 costs ~1 cm of a 3-9 cm budget (the bundled half-pitch file's
#: 0.15 m/s^2 costs 20-40 cm, far beyond any E here).
RATE_DRAWS = 12
RATE_MIN = 10
RATE_GUST = 0.01


def test_the_premise_holds_for_most_flights_so_the_guarantee_is_not_vacuous():
    """The same check on fixed draws with the camera disturbances of the bundled files
    (3 mm noise, 2 % lost frames) and light gusts: the premise holds for nearly all of
    them, so the guarantee above is exercised, not skipped."""
    from trajopt.tracking.tracker import Disturbances

    held = 0
    for seed in range(RATE_DRAWS):
        rng = np.random.default_rng(seed)
        plan = (rigid_plan if seed % 2 else swap_plan)(rng, 2 + seed % 3, 30)
        r, E = fitted_team(rng, plan)
        dist = Disturbances(noise_std=0.003, dropout=0.02, gust_std=RATE_GUST, seed=seed)
        held += flown_check(plan, r, E, fly(plan, r, E, dist))
    assert held >= RATE_MIN, f"premise held in {held} of {RATE_DRAWS} flights"


def test_the_closed_form_pair_distance_knows_its_answers():
    """Head-on at 1 m/step, offset 0.3 m: closest 0.3 m between samples; a pair moving
    together keeps its distance; a crossing passes at the closed-form distance."""
    x = np.zeros((2, 2, 2))
    x[:, 0] = [[-1.0, 0.0], [1.0, 0.0]]
    x[:, 1] = [[1.0, 0.3], [-1.0, 0.3]]
    assert continuous_pair_min(x)[0, 1] == pytest.approx(0.3)
    y = x.copy()
    y[:, 1] = x[:, 0] + [0.0, 0.5]
    assert continuous_pair_min(y)[0, 1] == pytest.approx(0.5)
    z = np.zeros((2, 2, 2))
    z[:, 0] = [[0.0, 0.0], [2.0, 0.0]]
    z[:, 1] = [[1.0, -1.0], [1.0, 1.0]]  # relative motion (-1, 1) -> (1, -1) via (0, 0)
    assert continuous_pair_min(z)[0, 1] == pytest.approx(0.0, abs=1e-12)


#: Two drones on straight parallel legs ``gap`` metres apart (r* = 0.2 m, E = 0.1 m).
PARALLEL_FILE = """
family = "tracking"
[team]
radius = 0.2
safety = 0.1
safety_meaning = "{meaning}"
[[agents]]
name = "a"
start = [0, 0]
[[agents]]
name = "b"
start = [0, {gap}]
[plan]
source = "waypoints"
waypoints = {{{{ a = [[2, 0]], b = [[2, {gap}]] }}}}
[sim]
settle_time = 1.0
"""
#: The legs 1 m apart: 0.4 m clear of the kept radii sum 0.6 m.
DETECTION_FILE = PARALLEL_FILE.format(meaning="{meaning}", gap=1)


@pytest.mark.parametrize("meaning", ["margin", "detection"])
def test_the_budget_counts_e_only_where_the_plan_promises_it(write_problem, meaning):
    """Two drones fly straight parallel legs 1 m apart (reference = plan, deviation 0):
    with E a kept margin, the reference keeps 1 - 2 (r* + E) = 0.4 m of its kept radii and
    E = 0.1 m is left for tracking; with E the thesis's detection width the kept radius is
    r* (0.6 m kept) and nothing is promised beyond it."""
    r = trajopt.solve(write_problem(DETECTION_FILE.format(meaning=meaning), meaning))
    s = r.summary
    assert s["retime_path_deviation"] == pytest.approx(0.0, abs=1e-12)
    kept, width = (0.3, 0.1) if meaning == "margin" else (0.2, 0.0)
    assert s["reference_min_safety_clearance"] == pytest.approx(1.0 - 2 * kept, abs=1e-9)
    assert s["reference_min_clearance"] == pytest.approx(0.6, abs=1e-9)
    assert s["tracking_budget"] == pytest.approx(width, abs=1e-12)


# -- the flight's verdict: E is a margin the flight may spend -------------------------------

#: The legs 0.62 m apart: 0.02 m outside r* + E.
TIGHT_FILE = PARALLEL_FILE.format(meaning="{meaning}", gap=0.62)


def _flown_toward_b(r, offset: float):
    """The run ``r`` judged again as if drone a had flown its reference shifted ``offset``
    metres toward b on every sample but the first and last (goals still reached)."""
    import dataclasses

    from trajopt.metrics import evaluate

    x = np.array(r.arrays["x_ref"], float)
    x[1:-1, 0, 1] += offset
    flown = dataclasses.replace(r, x=x, summary={})
    return evaluate(flown), x


@pytest.mark.parametrize("offset, status", [(0.0, "reached"), (0.05, "reached"),
                                            (0.099, "reached"), (0.15, "unsafe")])
def test_a_flight_may_spend_its_margin_but_not_more(write_problem, offset, status):
    """Two drones fly parallel legs 0.62 m apart, 0.02 m outside r* + E (0.6 m): drone a
    flown up to E = 0.1 m off its reference enters the safety radii (0.62 - offset < 0.6)
    without contact, which is what E is for: ``reached``. Beyond E (0.15 m: 0.47 m apart,
    still no contact at 0.4 m) the flight broke the budget: ``unsafe``, naming the drone."""
    r = trajopt.solve(write_problem(TIGHT_FILE.format(meaning="margin")))
    assert r.summary["status"] == "reached"
    s, x = _flown_toward_b(r, offset)
    gap = float(np.linalg.norm(x[:, 0] - x[:, 1], axis=-1).min())
    assert gap == pytest.approx(0.62 - offset, abs=1e-9) and gap > 0.4  # never a contact
    assert s["collisions"] == 0
    assert s["status"] == status, s["message"]
    if offset > 0.02:
        assert s["min_safety_clearance"] < 0  # the safety radii were entered
    if status == "unsafe":
        assert "a flew 0.15 m off its reference, over its tracking budget of 0.1 m" \
            in s["message"]


def test_a_detection_width_promises_no_tracking_budget(write_problem):
    """Where E is the thesis's detection width the plan promises r* only: a flight 0.15 m
    off its reference without contact is ``reached`` (only a contact would fail it)."""
    r = trajopt.solve(write_problem(TIGHT_FILE.format(meaning="detection")))
    s, _ = _flown_toward_b(r, 0.15)
    assert s["collisions"] == 0 and s["status"] == "reached", s["message"]


def test_a_flight_that_touches_is_collided_not_unsafe(write_problem):
    r = trajopt.solve(write_problem(TIGHT_FILE.format(meaning="margin")))
    s, _ = _flown_toward_b(r, 0.3)  # 0.32 m apart < 2 r* = 0.4 m
    assert s["collisions"] > 0 and s["status"] == "collided"


@pytest.mark.parametrize("meaning, safety, budget", [("margin", 0.1, 0.025),
                                                     ("margin", 0.0, None),
                                                     ("detection", 0.1, None)])
def test_the_deviation_budget_is_a_share_of_the_promised_margin(write_problem, meaning,
                                                                safety, budget):
    """E/4 where E is a kept margin; where the plan promises nothing beyond r* (E = 0, or
    E a detection width) the best-effort bound, not a zero budget that would cut the
    reference into rest-to-rest pieces at every sample (review M2)."""
    from trajopt.families.tracking import BEST_EFFORT_DEVIATION

    text = TIGHT_FILE.format(meaning=meaning).replace("safety = 0.1", f"safety = {safety}")
    r = trajopt.solve(write_problem(text))
    expected = BEST_EFFORT_DEVIATION if budget is None else budget
    np.testing.assert_allclose(r.problem.deviation_budgets, expected, rtol=1e-12)
    assert np.all(r.arrays["ref_deviation"] <= expected + DEVIATION_TOL)
