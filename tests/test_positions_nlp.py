"""Method ``nlp`` of the positions family and ``trajopt compare``.

Oracles: the NumPy objective of the resampled trajectory against CasADi's evaluation of the
program at any stride; the segment guards (one moving vehicle, and two vehicles moving up to
a stride of steps each) against the closed-form closest approach of the metrics; Ipopt's
infeasibility on a horizon too short to arrive; every bundled positions problem judged
collision-free by the same metrics code as the relaxation (the UAV tour in full, legs in
order); the NLP warm-started from ``relax`` never ending worse in its own objective than the
relaxation's trajectory.
"""

from __future__ import annotations

import json
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.cli import main
from trajopt.core.errors import ProblemError
from trajopt.families.positions import consensus_targets
from trajopt.formulations.positions_nlp import (
    HorizonNLP,
    Scales,
    Weights,
    convex_pieces,
    guaranteed_margin,
    objective,
    resample,
    separations,
    subsample,
)
from trajopt.io.bundled import bundled_problems, describe
from trajopt.metrics.positions import leg_visits, pair_clearances
from trajopt.models.geometry import min_norm_on_segments
from trajopt.models.problem import BoxObstacle, PolygonObstacle, SphereObstacle
from trajopt.planners import positions_nlp as nlp_method
from trajopt.planners.positions_nlp import ALL_PAIRS_MAX

HAS_RELAX = "relax" in trajopt.methods("positions")
#: the bundled positions problems whose program holds every pair (the 100-vehicle crowds
#: get candidate pairs: test_a_crowd_gets_candidate_pairs_and_keeps_the_safety_radii)
POSITIONS = [n for n, p in bundled_problems().items() if describe(p)[0] == "positions"
             and trajopt.load(n).n <= ALL_PAIRS_MAX]
#: Fast problems solved in full with the default options.
FULL = ["head_on_2", "cross_path_2d_3", "cross_path_2d_4",
        pytest.param("cross_path_3d_2", marks=pytest.mark.slow),  # 3D: cross_path_3d_* fast
        "formation_wedge_lf", "rendezvous_10"]
#: Tolerances: objective agreement (relative), metric clearance slack (m).
TOL = {"objective": 1e-9, "clearance": 1e-7}

HEAD_ON_FAR = """
family = "positions"
[team]
radius = 0.1
safety = 0.1
[graph]
topology = "complete"
[[agents]]
start = [0, 0]
goal = [{goal}, 0]
[[agents]]
start = [{goal}, 0]
goal = [0, 0]
"""


def _team(n: int = 3, d: int = 2, seed: int = 0) -> tuple[np.ndarray, np.ndarray,
                                                            np.ndarray]:
    rng = np.random.default_rng(seed)
    starts = rng.uniform(-3, 3, (n, d))
    targets = rng.uniform(-3, 3, (n, d))
    return starts, targets, np.full(n, 0.05)


@pytest.mark.parametrize("stride", [1, 2, 7])
@pytest.mark.parametrize("terminal", ["equality", "cost"])
def test_numpy_objective_is_the_programs(terminal, stride):
    """At any stride the program's cost of some knots is the fine objective of the knots
    resampled onto the dt grid, and its step rows are |Delta|^2 / (stride s)^2."""
    starts, targets, s = _team()
    sc = Scales.of(starts, targets, s)
    w = Weights(length=0.3, effort=0.2, time=0.7)
    nlp = HorizonNLP(N=8, targets=targets, scales=sc, weights=w, seps=[], guards=[],
                     terminal=terminal, stride=stride)
    knots = np.random.default_rng(1).uniform(-3, 3, (9, 3, 2))
    knots[0] = starts
    if terminal == "equality":
        knots[-1] = targets  # where the program's x_N is fixed, V vanishes
    f = ca.Function("f", [nlp.nlp["x"], nlp.nlp["p"]], [nlp.nlp["f"], nlp.nlp["g"]])
    got, g = f(nlp.pack(knots), starts.ravel())
    fine = resample(knots, stride)
    assert fine.shape[0] == 8 * stride + 1
    assert float(got) == pytest.approx(objective(fine, targets, sc, w), rel=TOL["objective"])
    steps = np.sum(np.diff(knots, axis=0) ** 2, axis=-1) / (stride * s) ** 2  # (N, n)
    np.testing.assert_allclose(np.array(g).ravel(), steps.T.ravel(), rtol=1e-12)
    np.testing.assert_allclose(nlp.decode(nlp.pack(knots), starts), knots)


def test_resample_splits_every_knot_segment_into_equal_parts():
    knots = np.random.default_rng(2).uniform(-1, 1, (6, 3, 3))
    fine = resample(knots, 4)
    np.testing.assert_array_equal(fine[::4], knots)  # the knots themselves are samples
    sub = np.diff(fine, axis=0).reshape(5, 4, 3, 3)  # (segment, part, agent, xyz)
    np.testing.assert_allclose(sub, np.repeat(np.diff(knots, axis=0)[:, None] / 4, 4, 1),
                               atol=1e-15)
    np.testing.assert_array_equal(resample(knots, 1), knots)
    np.testing.assert_array_equal(subsample(fine, 4), knots)
    # a trajectory whose length is no multiple of the stride keeps its last sample
    odd = subsample(fine[:-2], 4)
    np.testing.assert_array_equal(odd[-1], fine[-3])
    assert odd.shape[0] == 6 and np.all(np.diff(np.arange(0, 19, 4)) <= 4)


def test_objective_ignores_padding_after_arrival_and_grows_with_delay():
    starts, targets, s = _team(seed=3)
    sc = Scales.of(starts, targets, s)
    x = nlp_method.straight_guess(starts, targets, s, 200)
    x[-1] = targets
    pad = np.concatenate([x, np.repeat(x[-1:], 30, axis=0)])
    assert objective(pad, targets, sc, Weights()) == pytest.approx(
        objective(x, targets, sc, Weights()), rel=1e-12)
    late = np.concatenate([np.repeat(x[:1], 10, axis=0), x])  # wait 10 steps, then go
    assert objective(late, targets, sc, Weights()) > objective(x, targets, sc, Weights())


@settings(max_examples=200, deadline=None)
@given(st.floats(0.05, 2.0), st.floats(0.01, 0.5), st.floats(0.0, 1.0),
       st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi), st.floats(1.0, 2.0))
def test_knot_radius_guards_the_whole_segment(sigma, ell, frac, a0, da, grow):
    """Both ends outside kappa = sqrt(sigma^2 + (l/2)^2), length <= l => the segment
    stays outside sigma (the worst case is the chord of length l)."""
    kappa = np.sqrt(sigma**2 + (ell / 2) ** 2)
    p = grow * kappa * np.array([np.cos(a0), np.sin(a0)])
    step = frac * ell * np.array([np.cos(a0 + da), np.sin(a0 + da)])
    q = p + step
    if np.linalg.norm(q) < kappa:
        q = q / np.linalg.norm(q) * kappa  # pull the far end onto the knot sphere
        if np.linalg.norm(q - p) > ell:
            return
    assert min_norm_on_segments(p, q) >= sigma * (1 - 1e-12)


def _direction(v) -> np.ndarray:
    v = np.asarray(v, float)
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])


vec3 = st.lists(st.floats(-1, 1), min_size=3, max_size=3)


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 12), st.floats(0.05, 1.0), st.floats(0.005, 0.05),
       st.floats(0.005, 0.05), vec3, vec3, vec3, st.floats(0, 1), st.floats(0, 1),
       st.floats(1.0, 1.5))
def test_pair_guard_holds_on_the_resampled_segments(stride, sigma, si, sj, r0, ui, uj, fi,
                                                    fj, grow):
    """Two vehicles each moving up to stride * s along straight knot segments: both knot
    separations >= kappa = sqrt(sigma^2 + (stride (si + sj)/2)^2) => every segment of the
    resampled trajectory keeps sigma, as the metrics measure it (radii sigma/2 each)."""
    ell = stride * (si + sj)
    (sep,), _ = separations(np.array([[0, 0, 0], [9, 9, 9.0]]), np.array([[9, 9, 0],
                            [0, 0, 9.0]]), np.zeros(2), np.full(2, sigma / 2),
                            np.array([si, sj]), (), stride=stride)
    assert sep.kappa == pytest.approx(np.hypot(sigma, ell / 2)) and sep.ell == pytest.approx(ell)
    kappa = sep.kappa
    xj0 = np.zeros(3)
    xi0 = grow * kappa * _direction(r0)
    dj = fj * stride * sj * _direction(uj)
    di = fi * stride * si * _direction(ui)
    r1 = xi0 + di - (xj0 + dj)
    if np.linalg.norm(r1) < kappa:  # pull the relative end onto the knot sphere
        r1 = kappa * _direction(r1)
        di = r1 + dj - xi0
        if np.linalg.norm(di) > stride * si:
            return
    knots = np.array([[xi0, xj0], [xi0 + di, xj0 + dj]])
    fine = resample(knots, stride)
    assert np.linalg.norm(np.diff(fine, axis=0), axis=-1).max() <= max(si, sj) * (1 + 1e-12)
    clear, _ = pair_clearances(fine, np.full(2, sigma / 2))
    assert clear.min() >= -1e-12 * sigma


def test_pair_guard_is_tight():
    """Ends exactly at kappa on a tangent at distance sigma, both vehicles at full speed in
    opposite directions: the middle sample (even stride) is at sigma exactly, so no smaller
    knot radius would guard the segments."""
    stride, sigma, s = 6, 0.27, 0.0225
    ell = 2 * stride * s
    knots = np.array([[[sigma, -ell / 4], [0, ell / 4]], [[sigma, ell / 4], [0, -ell / 4]]])
    ends = np.linalg.norm(knots[:, 0] - knots[:, 1], axis=-1)
    np.testing.assert_allclose(ends, np.hypot(sigma, ell / 2))
    fine = resample(knots, stride)
    mid = np.linalg.norm(fine[stride // 2, 0] - fine[stride // 2, 1])
    assert mid == pytest.approx(sigma, rel=1e-12)
    clear, _ = pair_clearances(fine, np.full(2, sigma / 2))
    assert clear.min() == pytest.approx(0.0, abs=1e-12)


def test_separations_radii_and_caps():
    starts = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 0.35]])
    targets = np.array([[3.0, 0.0], [0.0, 0.0], [1.0, 3.0]])
    r, safety, s = np.full(3, 0.1), np.full(3, 0.2), np.full(3, 0.05)
    ball = SphereObstacle(name="b", center=np.array([1.5, 1.5]), radius=0.3)
    seps, guards = separations(starts, targets, r, safety, s, (ball,))
    by = {(x.i, x.j): x for x in seps if x.j is not None}
    # far apart at both ends: the inflated radius, and it guarantees the safety sum
    assert by[0, 1].kappa == pytest.approx(np.hypot(0.4, 0.05))
    assert by[0, 1].guaranteed == pytest.approx(0.4)
    # agents 0 and 2 start 0.35 apart: capped at the start distance, which still
    # guarantees more than the physical radii on the segments
    assert by[0, 2].kappa == pytest.approx(0.35)
    assert by[0, 2].guaranteed == pytest.approx(np.sqrt(0.35**2 - 0.05**2))
    assert by[0, 2].guaranteed > by[0, 2].physical
    sph = [x for x in seps if x.j is None]
    assert len(sph) == 3 and not guards
    assert sph[0].kappa == pytest.approx(np.hypot(0.5, 0.025))
    # a stride of 4: the segments are 4x longer, and the caps now eat agent 2's margin
    seps4, _ = separations(starts, targets, r, safety, s, (ball,), stride=4)
    by4 = {(x.i, x.j): x for x in seps4 if x.j is not None}
    assert by4[0, 1].kappa == pytest.approx(np.hypot(0.4, 0.2))
    assert by4[0, 1].guaranteed == pytest.approx(0.4)
    assert [x.kappa for x in seps4 if x.j is None][0] == pytest.approx(np.hypot(0.5, 0.1))
    assert by4[0, 2].guaranteed == pytest.approx(np.sqrt(0.35**2 - 0.2**2))
    assert guaranteed_margin(seps4) == pytest.approx(np.sqrt(0.35**2 - 0.2**2) - 0.2)


def test_convex_pieces_cover_a_nonconvex_polygon_and_a_box():
    import shapely

    L = PolygonObstacle(name="L", vertices=np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2],
                                                     [0, 2.0]]))
    pieces = convex_pieces(L)
    assert len(pieces) > 1
    polys = [shapely.Polygon(v) for v in pieces]
    assert all(abs(q.convex_hull.area - q.area) < 1e-12 for q in polys)
    assert shapely.union_all(polys).symmetric_difference(shapely.Polygon(L.vertices)).area \
        < 1e-12
    box = BoxObstacle(name="b", lo=np.zeros(3), hi=np.array([1.0, 2.0, 3.0]))
    (corners,) = convex_pieces(box)
    assert corners.shape == (8, 3) and {tuple(c) for c in corners} == {
        (x, y, z) for x in (0, 1) for y in (0, 2) for z in (0, 3)}


def test_casadi_sees_the_sparsity():
    """Every constraint row touches at most two knots of two agents (or one hyperplane and
    one segment), so dg/dx has O(rows) non-zeros, not rows x columns."""
    n, d, N = 6, 3, 20
    starts, targets, s = _team(n, d, seed=5)
    box = BoxObstacle(name="b", lo=np.full(d, 10.0), hi=np.full(d, 11.0))
    seps, guards = separations(starts, targets, np.full(n, 0.1), np.full(n, 0.2), s, (box,))
    nlp = HorizonNLP(N=N, targets=targets, scales=Scales.of(starts, targets, s),
                     weights=Weights(), seps=seps, guards=guards)
    sp = ca.jacobian_sparsity(nlp.nlp["g"], nlp.nlp["x"])
    rows, cols, nnz = nlp.jacobian_sparsity()
    assert (rows, cols, nnz) == (sp.size1(), sp.size2(), sp.nnz())
    per_row = np.bincount(np.array(sp.get_triplet()[0]), minlength=rows)
    assert per_row.max() <= 2 * d + 1
    assert nnz <= (2 * d + 1) * rows and nnz / (rows * cols) < 0.01
    hess = ca.hessian(nlp.nlp["f"] + ca.dot(ca.SX.sym("l", rows), nlp.nlp["g"]),
                      nlp.nlp["x"])[0].sparsity()
    assert hess.nnz() / cols**2 < 0.02


def _judged_safe(r: trajopt.Result) -> None:
    s = r.summary
    assert s["collisions"] == 0 and s["max_violation"] == 0.0
    if r.x.shape[1] > 1:  # the segments keep the guaranteed centre distance
        c, _ = pair_clearances(r.x, r.radii)
        assert c.min() >= -TOL["clearance"]


@pytest.mark.parametrize("name", FULL)
def test_full_horizon_reaches_collision_free(name):
    r = trajopt.solve(name, "nlp")
    assert r.summary["status"] == "reached", r.message
    _judged_safe(r)
    margin = r.stats["guaranteed_margin"]
    if margin is not None and margin > 0:  # the safety radii hold on every segment
        assert r.summary["min_safety_clearance"] >= -TOL["clearance"]
    assert r.stats["objective"] == pytest.approx(trajopt.compare(name, ["nlp"])[0]
                                                 .summary["nlp_objective"])


@pytest.mark.parametrize("name", POSITIONS)
def test_every_bundled_problem_short_receding_run_is_safe(name):
    """Small horizons: three receding windows of 8 steps on every bundled problem; the
    answer is judged by the metrics (collision-free, within the step bound)."""
    p = trajopt.load(name)
    short = replace(p, max_steps=24)
    r = trajopt.solve(short, "nlp", receding="on", window=8, commit=8, warm_start="straight")
    assert r.summary["status"] in ("reached", "stalled"), r.message
    assert r.summary["steps"] <= 24
    _judged_safe(r)


@pytest.mark.skipif(not HAS_RELAX, reason="method relax not installed")
@pytest.mark.parametrize("name", ["head_on_2", "cross_path_2d_4", "cross_path_3d_3"])
def test_warm_started_from_relax_never_worse_in_its_objective(name):
    relax, nlp = trajopt.compare(name, ["relax", "nlp"])
    assert nlp.summary["status"] == "reached", nlp.message  # whatever relax's verdict
    assert nlp.stats["warm_start"] == "relax"
    assert nlp.summary["nlp_objective"] <= relax.summary["nlp_objective"] + 1e-9
    _judged_safe(nlp)


def test_horizon_too_short_is_reported_infeasible():
    r = trajopt.solve("head_on_2", "nlp", horizon=20, warm_start="straight")
    assert r.outcome == trajopt.models.result.Outcome.INFEASIBLE
    assert r.summary["status"] == "infeasible" and "Infeasible" in r.message


def test_failed_solve_is_an_error_not_a_success():
    r = trajopt.solve("head_on_2", "nlp", max_iter=2, warm_start="straight")
    assert r.summary["status"] == "error" and "Maximum_Iterations" in r.message


def test_overlapping_targets_are_infeasible_before_solving(write_problem):
    path = write_problem("""
        family = "positions"
        [team]
        radius = 0.1
        [graph]
        topology = "complete"
        [consensus]
        protocol = "rendezvous"
        [[agents]]
        start = [0, 0]
        [[agents]]
        start = [1, 0]
        """)
    r = trajopt.solve(path, "nlp")
    assert r.summary["status"] == "infeasible" and "radii sum" in r.message
    # as a cost, the goals are approached as closely as the knot radius allows:
    # kappa = sqrt(sigma^2 + (l/2)^2), sigma = 0.2 m the radii sum, l = 2 x 0.05 m
    r = trajopt.solve(path, "nlp", terminal="cost", warm_start="straight")
    assert r.summary["collisions"] == 0 and r.summary["status"] == "stalled"
    assert np.linalg.norm(r.x[-1, 0] - r.x[-1, 1]) == pytest.approx(np.hypot(0.2, 0.05),
                                                                    rel=1e-6)


@pytest.mark.parametrize("stride", [1, 3])
def test_receding_horizon_matches_the_goals_and_steps_are_bounded(write_problem, stride):
    path = write_problem(HEAD_ON_FAR.format(goal=6))
    r = trajopt.solve(path, "nlp", receding="on", window=20, commit=5, stride=stride)
    assert r.summary["status"] == "reached", r.message
    assert r.stats["mode"] == "receding" and r.stats["windows"] > 5 // stride
    assert r.stats["stride"] == stride and r.stats["horizon"] == 20 * stride
    _judged_safe(r)


def test_automatic_stride_fits_the_budget_within_the_inflation_limit(monkeypatch):
    """Small problems keep a knot on every step; the UAV tour's legs get the smallest
    stride within the size budget, which keeps the inflation bounded and the margin
    positive; when the budget needs more than that, the stride stops at the limit and the
    program goes receding."""
    p = trajopt.load("head_on_2")
    tg = consensus_targets(p)
    assert nlp_method.auto_stride(p, tg, nlp_method.auto_horizon(p, tg)) == 1
    leg = trajopt.load("uav_three_region_tour").leg(0)
    tg = consensus_targets(leg)
    args = (leg.starts, tg, leg.radii, leg.safety_radii, leg.step_limits, ())
    n_seps = len(separations(*args)[0])
    for steps in (100, 755, 2000):
        S = nlp_method.auto_stride(leg, tg, steps)
        seps = separations(*args, stride=S)[0]
        fits = int(np.ceil(steps / S)) * n_seps <= nlp_method.SIZE_BUDGET
        assert all(x.ell / 2 <= nlp_method.MAX_INFLATION * x.sigma + 1e-15 for x in seps)
        assert guaranteed_margin(seps) > 0
        if fits:  # and the smallest such stride
            assert S == 1 or int(np.ceil(steps / (S - 1))) * n_seps > nlp_method.SIZE_BUDGET
        else:  # capped: one more step per knot would break the inflation limit
            assert (S + 1) * 2 * leg.step_limits[0] / 2 > nlp_method.MAX_INFLATION * 0.27
    assert nlp_method.auto_stride(leg, tg, 100) == 2  # 66 pairs x 50 knots
    assert nlp_method.auto_stride(leg, tg, 2000) == 9  # 0.75 x 0.27 m / 22.5 mm
    monkeypatch.setattr(nlp_method, "SIZE_BUDGET", 66 * 20)
    r = trajopt.solve(replace(trajopt.load("uav_three_region_tour"), max_steps=60), "nlp",
                      window=4, commit=2, warm_start="straight")
    assert r.stats["mode"] == "receding" and r.stats["strides"] == [9]
    assert r.summary["steps"] == 60
    _judged_safe(r)


def _visits(r) -> list[int]:
    """Leg visits judged by the metrics' own rule."""
    return leg_visits(r.x, r.problem.legs, r.problem.goal_tolerance)


@pytest.mark.slow  # ~30 s quiet; the legs are covered fast by the short receding runs
def test_uav_tour_reaches_every_leg_in_order_collision_free():
    """The bundled 12-UAV tour with the default options: a full-horizon program per leg
    with knots several steps apart, resampled onto the dt grid (the step bound r*/2 holds
    on every step, the samples between knots lie on the knot segments)."""
    r = trajopt.solve("uav_three_region_tour", "nlp")
    assert r.summary["status"] == "reached", r.message
    _judged_safe(r)
    v = _visits(r)
    assert min(v) > 0 and v == sorted(v), v
    done = list(r.arrays["leg_done"])
    assert all(a <= b for a, b in zip(v, done, strict=True)) and done[-1] == r.x.shape[0] - 1
    assert r.stats["legs_done"] == 3 and r.stats["mode"] == "full"
    assert all(S > 1 for S in r.stats["strides"]) and r.stats["guaranteed_margin"] > 0
    S, k0 = r.stats["strides"][0], 0  # leg 1 starts at sample 0: constant steps per knot
    steps = np.diff(r.x[k0:done[0] + 1], axis=0)
    whole = (steps.shape[0] // S) * S
    parts = steps[:whole].reshape(-1, S, *steps.shape[1:])
    np.testing.assert_allclose(parts, np.repeat(parts[:, :1], S, axis=1), atol=1e-12)


def test_tour_is_flown_leg_by_leg(write_problem):
    path = write_problem("""
        family = "positions"
        [team]
        radius = 0.1
        safety = 0.05
        [graph]
        topology = "complete"
        [[agents]]
        start = [0, 0]
        waypoints = [[2, 1]]
        goal = [0, 0.5]
        [[agents]]
        start = [2, 0]
        waypoints = [[0, 1]]
        goal = [2, 0.5]
        """)
    r = trajopt.solve(path, "nlp", warm_start="straight")
    assert r.summary["status"] == "reached", r.message
    k = int(r.arrays["leg_done"][0])
    assert np.linalg.norm(r.x[k] - [[2, 1], [0, 1]], axis=1).max() <= r.problem.goal_tolerance
    _judged_safe(r)


@pytest.mark.parametrize("stride", [1, 4])
def test_polygon_guard_keeps_segments_clear(write_problem, stride):
    path = write_problem("""
        family = "positions"
        [team]
        radius = 0.1
        safety = 0.05
        [graph]
        topology = "complete"
        [[agents]]
        start = [0, 0]
        goal = [3, 0]
        [[obstacles]]
        type = "polygon"
        vertices = [[1.2, -0.6], [1.8, -0.6], [1.8, 0.3], [1.5, 0.05], [1.2, 0.3]]
        """)
    r = trajopt.solve(path, "nlp", warm_start="consensus", stride=stride)
    assert r.summary["status"] == "reached", r.message
    assert r.stats["stride"] == stride
    _judged_safe(r)
    assert r.summary["min_safety_clearance"] >= -TOL["clearance"]


def test_bad_options_name_the_field():
    with pytest.raises(trajopt.ProblemError, match="method.nlp.warm_start"):
        trajopt.solve("head_on_2", "nlp", warm_start="magic")
    with pytest.raises(trajopt.ProblemError, match="method.nlp.commit"):
        trajopt.solve("head_on_2", "nlp", window=5, commit=6)
    with pytest.raises(trajopt.ProblemError, match="method.nlp.stride"):
        trajopt.solve("head_on_2", "nlp", stride=-1)


def test_compare_cli_table_and_json(capsys):
    # consensus collides, but it is the avoidance-free baseline: the comparison passes
    # because the avoiding method reached (issue 10; it used to exit 1 on every problem)
    assert main(["compare", "head_on_2", "--methods", "nlp,consensus"]) == 0
    out = capsys.readouterr().out
    assert "nlp_objective" in out and "path gap (%)" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines()[3:] if line.strip()}
    assert rows["nlp"][1] == "reached"
    assert rows["consensus"][1:3] == ["(baseline)", "collided"]
    assert main(["compare", "head_on_2", "--methods", "nlp,consensus", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [d["method"] for d in data] == ["nlp", "consensus"]
    assert all(isinstance(d["nlp_objective"], float) for d in data)
    assert data[0]["path_gap_pct"] == 0.0


def test_consensus_targets_are_the_nlp_goals():
    r = trajopt.solve("rendezvous_10", "nlp", warm_start="straight")
    np.testing.assert_allclose(r.targets, consensus_targets(r.problem))
    assert r.summary["goal_error_max"] <= r.problem.goal_tolerance


def _crowd(n: int, dim: int, kind: str = "antipodal", **extra: object) -> trajopt.Problem:
    from trajopt.io.loader import parse_data

    gen = {"kind": kind, "n": n, "dim": dim, "radius": 0.09, "safety": 0.01,
           "spacing_radii": 3, "speed": 1.0, "max_step": 0.045, **extra}
    return parse_data({"family": "positions", "generate": gen}, "crowd.toml")


@pytest.mark.parametrize(("n", "dim", "kind"), [
    (20, 2, "antipodal"), pytest.param(20, 3, "random_swap", marks=pytest.mark.slow)])
def test_a_crowd_gets_candidate_pairs_and_keeps_the_safety_radii(n, dim, kind):
    """Above ALL_PAIRS_MAX vehicles the program holds only candidate pairs; the judge
    (trajopt.metrics, its own closed form on the continuous segments) finds no entry
    into the safety radii r* + E, and the plan is the NLP's own (no repair)."""
    p = _crowd(n, dim, kind)
    r = trajopt.solve(p, "nlp")
    assert r.stats["mode"] == "candidates" and r.stats["warm_start"] == "scp"
    assert r.summary["status"] == "reached", r.message
    assert r.summary["min_safety_clearance"] >= 0.0
    assert not r.stats["repaired"] and r.stats["collisions_planned"] == 0
    assert 0 < r.stats["pair_rows"] < n * (n - 1) // 2 * r.stats["knots"]
    _judged_safe(r)


def test_active_set_adds_the_pairs_the_program_missed():
    """Two vehicles crossing on one knot segment: without rows, the check names that pair
    on the knots around the crossing; with them, nothing."""
    from trajopt.formulations.positions_nlp import PairRows, pair_rows
    from trajopt.planners.positions_nlp import missed_rows

    knots = np.zeros((7, 3, 2))
    knots[:, 0, 0] = np.linspace(-1, 1, 7)   # agent 0 along x
    knots[:, 1, 1] = np.linspace(-1, 1, 7)   # agent 1 along y: they meet at knot 3
    knots[:, 2] = [5.0, 5.0]                 # agent 2 far away
    sigma = np.full((3, 3), 0.2)
    empty = PairRows(*(np.zeros(0, int),) * 3, *(np.zeros(0),) * 3)
    k, i, j = missed_rows(knots, empty, sigma, 0.05, last=6, width=1)
    assert set(zip(i.tolist(), j.tolist(), strict=True)) == {(0, 1)}
    assert {2, 3, 4} <= set(k.tolist()) and k.min() >= 1 and k.max() <= 6
    x0, tg = knots[0], knots[-1]
    rows = pair_rows(k, i, j, x0, tg, np.full(3, 0.05), np.full(3, 0.1), np.full(3, 0.4))
    assert missed_rows(knots, rows, sigma, 0.05, last=6, width=1)[0].size == 0


@given(st.integers(0, 10**6), st.sampled_from(["equality", "cost"]),
       st.integers(1, 3))
@settings(max_examples=10, deadline=None)
def test_numeric_derivatives_are_casadis(seed, terminal, stride):
    """The candidate program's Jacobian, gradient and Hessian of the Lagrangian, built
    numerically from the quadratic constraints and one agent's objective mapped over the
    team, equal CasADi's symbolic derivatives of the same program at a random point."""
    from trajopt.formulations.positions_nlp import pair_rows

    rng = np.random.default_rng(seed)
    starts, targets, radii = _team(4, 3, seed)
    sphere = SphereObstacle(name="s", center=np.full(3, 0.3), radius=0.3)
    lim = np.full(4, 0.3)
    seps, _ = separations(starts, targets, radii, radii + 0.05, lim, (sphere,),
                          stride=stride, pairs=False)
    rows = pair_rows(rng.integers(1, 7, 6), rng.integers(0, 4, 6), rng.integers(0, 4, 6),
                     starts, targets, radii, radii + 0.05, lim, stride)
    nlp = HorizonNLP(N=6, targets=targets, scales=Scales.of(starts, targets, lim),
                     weights=Weights(), seps=seps, guards=[], stride=stride,
                     terminal=terminal, pairs=rows)
    prog, opts = nlp.derivative_program()
    x, p, f, g = (nlp.nlp[k] for k in ("x", "p", "f", "g"))
    lf, lg = ca.SX.sym("lf"), ca.SX.sym("lg", g.numel())
    ref = ca.Function("ref", [x, p, lf, lg], [
        ca.gradient(f, x), ca.jacobian(g, x),
        ca.triu(ca.hessian(lf * f + ca.dot(lg, g), x)[0])])
    X, P = rng.standard_normal(x.numel()), rng.standard_normal(p.numel())
    LF, LG = 0.7, rng.standard_normal(g.numel())
    want = [np.array(ca.densify(v)) for v in ref(X, P, LF, LG)]
    got = [np.array(ca.densify(opts["grad_f"](X, P)[1])),
           np.array(ca.densify(opts["jac_g"](X, P)[1])),
           np.array(ca.densify(opts["hess_lag"](X, P, LF, LG)))]
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * (1 + np.abs(b).max()))
    fg = ca.Function("fg", [prog["x"], prog["p"]], [prog["f"], prog["g"]])
    np.testing.assert_allclose(np.array(fg(X, P)[1]).ravel(),
                               np.array(ca.Function("g", [x, p], [g])(X, P)).ravel())


def test_pair_rows_are_the_dense_separations():
    """The candidate rows' knot radii are those of the every-pair program (same caps)."""
    from trajopt.formulations.positions_nlp import pair_rows

    starts, targets, radii = _team(5, 2, 3)
    lim = np.full(5, 0.2)
    seps, _ = separations(starts, targets, radii, radii + 0.05, lim, (), stride=2)
    ii, jj = np.triu_indices(5, 1)
    rows = pair_rows(np.ones(ii.size, int), jj, ii, starts, targets, radii, radii + 0.05,
                     lim, 2)
    dense = {(s.i, s.j): (s.kappa, s.guaranteed) for s in seps}
    got = {(int(a), int(b)): (k, g) for a, b, k, g in zip(rows.i, rows.j, rows.kappa,
                                                          rows.guaranteed, strict=True)}
    assert got.keys() == dense.keys()
    for key, (k, g) in got.items():
        assert k == pytest.approx(dense[key][0], rel=1e-12)
        assert g == pytest.approx(dense[key][1], rel=1e-12, abs=1e-15)


def test_a_program_past_the_memory_limit_is_refused_with_a_fix(monkeypatch, capsys):
    """No team-size cap: the memory estimate is the limit, refused before any work and
    recorded by compare instead of stopping it."""
    crowd = "crowd_antipodal_2d_100"
    monkeypatch.setenv("TRAJOPT_MAX_MEMORY_GB", "0.05")
    with pytest.raises(ProblemError, match="TRAJOPT_MAX_MEMORY_GB") as e:
        trajopt.solve(crowd, "nlp")
    assert e.value.field == "method.nlp" and "candidate pairs" in str(e.value)
    assert main(["solve", crowd, "--method", "nlp"]) == 2
    r = trajopt.compare(crowd, ["nlp"])[0]
    assert r.summary["status"] == "error" and r.message.startswith("rejected: ")
