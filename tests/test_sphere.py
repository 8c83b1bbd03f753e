"""The sphere family (thesis chapter 5): loader, SDP step, both methods on every bundled
problem, the 5.6.1 rendezvous target, rigid rotation, air-traffic separation."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
from oracles import thesis
from scipy.spatial.transform import Rotation

import trajopt
from trajopt.backends import solve_conic
from trajopt.core.errors import ProblemError, SolverNotFound
from trajopt.families.sphere import SphereProblem
from trajopt.formulations import sphere_step as fs
from trajopt.io.bundled import bundled_problems, describe
from trajopt.maths import qcac
from trajopt.maths.sphere_geometry import (
    EARTH_RADIUS_M,
    angle,
    latlon_to_unit,
    normalize,
    pairwise_angles,
    slerp,
)
from trajopt.metrics import evaluate
from trajopt.models.result import Outcome, Result
from trajopt.planners import sphere_relax as sr

SPHERE = [n for n, f in bundled_problems().items() if describe(f)[0] == "sphere"]
#: the 10-vehicle formations take ~1 min under Ipopt; the 4-vehicle one covers them fast
SLOW_NLP = {"sphere_formation_t2", "sphere_formation_t4"}


@pytest.fixture(scope="module")
def solved() -> dict[tuple[str, str], Result]:
    return {}


def solve(cache, name, method):
    if (name, method) not in cache:
        cache[(name, method)] = trajopt.solve(name, method)
    return cache[(name, method)]


def test_every_sphere_problem_is_bundled():
    assert {"sphere_rendezvous_t2", "sphere_rendezvous_t3", "sphere_rendezvous_leader",
            "sphere_formation_t2", "sphere_formation_t4", "sphere_formation_4",
            "sphere_no_fly_zones", "atc_frankfurt_sector"} <= set(SPHERE)


@pytest.mark.parametrize("name, method", [(n, m) for n in SPHERE
                                           for m in trajopt.api.check(n).options
                                           if not (m == "nlp" and n in SLOW_NLP)])
def test_bundled_problem_is_reached_without_violation(solved, name, method):
    r = solve(solved, name, method)
    s = r.summary
    assert s["status"] == "reached", s["message"]
    assert s["collisions"] == 0 and s["max_violation"] == 0.0
    assert s["norm_error_max"] < 1e-12
    p = r.problem
    x = r.x
    # invariant re-checked independently on dense great-circle arcs between samples
    sub = slerp(x[:-1, :, None], x[1:, :, None], np.linspace(0, 1, 9)[None, None, :])
    for ob in p.obstacles:
        assert angle(sub, ob.axis).min() >= ob.half_angle - 1e-9
    if p.separation.max() > 0:
        th = angle(sub[:, :, None], sub[:, None, :])
        n = p.n
        mask = ~np.eye(n, dtype=bool)
        assert (th[:, mask] >= p.separation[mask][None, :, None] - 1e-9).all()
    # steps never exceed the bound (the arc margins rely on it)
    if p.rotation is None:
        assert angle(x[:-1], x[1:]).max() <= p.max_step * (1 + 1e-9)


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("TRAJOPT_SLOW"), reason="~1 min each under Ipopt; "
                    "set TRAJOPT_SLOW=1 (the 4-vehicle formation covers the NLP fast)")
@pytest.mark.parametrize("name", sorted(SLOW_NLP))
def test_ten_vehicle_formation_nlp(solved, name):
    r = solve(solved, name, "nlp")
    assert r.summary["status"] == "reached" and r.summary["collisions"] == 0


# -- 5.6.1: the rendezvous reaches its stated consensus point (SPEC item 9) ------------
def test_rendezvous_target_is_the_normalised_mean(solved):
    p = trajopt.load("sphere_rendezvous_t2")
    ref = thesis("5.6.1_sphere_rendezvous")
    x0 = np.array(ref["x0"])
    assert np.allclose(p.starts, normalize(x0))
    published = ref["normalised_mean"]
    assert p.target[0] == pytest.approx(published, abs=6e-5)
    for method in ("relax", "nlp"):
        r = solve(solved, "sphere_rendezvous_t2", method)
        err = angle(r.x[-1], p.target).max()
        assert err <= 1e-3
    # relax meets it by construction, to its stopping tolerance
    assert angle(solve(solved, "sphere_rendezvous_t2", "relax").x[-1], p.target).max() <= 1e-4
    # the thesis's end point is ~20 deg away from it
    thesis_end = normalize(np.array(ref["published_final_thesis"]))
    assert np.degrees(angle(thesis_end, p.target[0])) > 19


def test_norm_constrained_steps_drift_but_lifted_steps_do_not():
    # why the thesis's 5.6.1 drifts: one tangent-plane step (5.4.3) of the consensus
    # moves the normalised mean, while the lifted step (5.4.1)-(5.4.2) keeps w·z fixed
    p = trajopt.load("sphere_rendezvous_t2")
    x = p.starts
    L = p.graph.laplacian
    u, _ = fs.nominal_step(x, p.gain * (L @ x), p.dt, p.max_step)
    moved = normalize(normalize(x + u).mean(axis=0))
    assert angle(moved, p.target[0]) > 1e-4
    z = x - p.dt * p.gain * (L @ x)
    assert angle(normalize(p.consensus_weights @ z), p.target[0]) < 1e-12


def test_topology_3_meets_at_the_leader(solved):
    p = trajopt.load("sphere_rendezvous_t3")
    assert p.target[0] == pytest.approx(p.starts[0])
    r = solve(solved, "sphere_rendezvous_t3", "relax")
    assert np.allclose(r.x[:, 0], p.starts[0])  # the leader never moves
    assert angle(r.x[-1], p.starts[0]).max() <= 1e-4


def test_virtual_leader_rendezvous_uses_the_sdp(solved):
    r = solve(solved, "sphere_rendezvous_leader", "relax")
    assert r.stats["sdp_solves"] == r.stats["steps"] > 0
    assert angle(r.x[-1], r.problem.target).max() <= 1e-4


# -- the per-step SDP ---------------------------------------------------------------------
def _step_data(name="sphere_formation_t2", k=0):
    p = trajopt.load(name)
    x = p.starts
    pairs, pcos, obs = sr.constraints_in_play(p, x)
    return p, fs.StepData(x=x, y=sr.directions(p, x), dt=p.dt, max_step=p.max_step,
                          pairs=pairs, pair_cos=pcos, obstacles=obs)


def test_sdp_has_real_psd_cones_and_meets_the_norm_constraint():
    p, d = _step_data()
    prog = fs.build(d)
    assert prog.cones.count(("psd", 3)) == p.n
    sol = solve_conic(prog, "clarabel")
    assert sol.status.ok
    z = sol.x
    lam = np.array([fs.smat(z[6 * i:6 * i + 6]) for i in range(p.n)])
    assert np.linalg.eigvalsh(lam).min() >= -1e-7  # Λ^i ⪰ 0
    u = -d.dt * np.einsum("nij,nj->ni", lam, d.y)
    assert np.abs(np.einsum("ni,ni->n", d.x, u)).max() <= 1e-7  # (5.4.3)
    assert np.linalg.norm(u, axis=1).max() <= np.tan(p.max_step) + 1e-7
    # Lyapunov decrease of Theorem 5.1: yᵀ Λ y >= 0 for every vehicle
    assert np.einsum("ni,nij,nj->n", d.y, lam, d.y).min() >= -1e-7


@pytest.mark.parametrize("seed", range(20))
def test_rotated_pair_cone_equals_the_lmi(seed):
    # the program's rotated-cone rows accept a step exactly when the LMI (3.4.9) holds
    rng = np.random.default_rng(seed)
    x = normalize(rng.normal(size=(2, 3)))
    beta = float(angle(x[0], x[1])) * rng.uniform(0.5, 0.95)  # the start satisfies it
    d = fs.StepData(x=x, y=rng.normal(size=(2, 3)), dt=0.1, max_step=0.2,
                    pairs=np.array([[0, 1]]), pair_cos=np.array([np.cos(beta)]), obstacles=[])
    prog = fs.build(d)
    for _ in range(20):
        z = rng.normal(size=prog.q.size) * rng.uniform(0.01, 2)
        s = prog.b - prog.A @ z
        assert [k for k, _ in prog.cones] == ["zero", "soc", "soc", "soc", "psd", "psd"]
        off = sum(sz for _, sz in prog.cones[:3])  # rows before the pair cone
        pair = s[off:off + 8]
        in_cone = pair[0] >= np.linalg.norm(pair[1:]) - 1e-9
        lam = [fs.smat(z[6 * i:6 * i + 6]) for i in range(2)]
        v = [x[i] - d.dt * lam[i] @ d.y[i] for i in range(2)]
        lmi = qcac.lmi_holds(v[0], v[1], beta, 2.0, tol=1e-7)
        margin = abs(np.concatenate(v) @ qcac.shifted_matrix(3, 2.0) @ np.concatenate(v)
                     - 2 * (2.0 + np.cos(beta)))
        if margin > 1e-5:
            assert in_cone == lmi


def test_the_hold_step_is_always_feasible_and_safe():
    p, d = _step_data("sphere_no_fly_zones")
    x_next, alpha = sr.safe_fraction(p, d.x, d.x)
    assert alpha == 1.0 and np.allclose(x_next, d.x)


# -- formation and rigid rotation (5.6.1) ------------------------------------------------
def test_formation_then_rigid_rotation_with_the_corrected_matrix(solved):
    r = solve(solved, "sphere_formation_t2", "relax")
    p = r.problem
    steps = p.rotation.steps
    formed = r.x[-steps - 1]
    th = pairwise_angles(formed)
    assert th[~np.eye(p.n, dtype=bool)].min() >= np.radians(20)
    axis = normalize(p.starts.mean(axis=0))
    rot = Rotation.from_rotvec(axis * p.rotation.angle)
    for k in range(1, steps + 1):
        expect = (rot ** k).apply(formed)
        assert np.allclose(r.x[-steps - 1 + k], expect, atol=1e-9)
        assert np.allclose(pairwise_angles(r.x[-steps - 1 + k]), th, atol=1e-9)


def test_formation_shape_has_settled(solved):
    r = solve(solved, "sphere_formation_t4", "relax")
    change = np.abs(pairwise_angles(r.x[-1]) - pairwise_angles(r.x[-2])).max()
    assert change <= sr.SHAPE_TOL
    # the separations are active: the formation is tight, not just anywhere
    th = pairwise_angles(r.x[-1])
    beta_eff = np.radians(20) + r.problem.max_step
    assert np.isclose(th[~np.eye(r.problem.n, dtype=bool)].min(), beta_eff, atol=1e-6)


# -- metrics ---------------------------------------------------------------------------------
def test_metrics_catch_violations_between_samples():
    p = trajopt.load("sphere_no_fly_zones")
    # aircraft 1 jumps across zone 4's axis in one interval: both samples outside
    c = p.obstacles[3].axis
    t = normalize(np.cross(c, [0, 0, 1.0]))
    a, b = normalize(c * np.cos(0.3) + t * np.sin(0.3)), normalize(c * np.cos(0.3) -
                                                                    t * np.sin(0.3))
    x = np.stack([p.starts, p.starts])
    x[0, 0], x[1, 0] = a, b
    r = Result(problem=p, method="test", outcome=Outcome.CONVERGED, t=np.arange(2.0), x=x,
               targets=None)
    s = evaluate(r)
    assert s["status"] == "collided" and s["collisions"] >= 1
    assert s["min_obstacle_margin"] == pytest.approx(-np.radians(10), abs=1e-7)


# -- air traffic (5.5) -------------------------------------------------------------------------
def test_air_traffic_separation_in_km_on_the_real_earth(solved):
    p = trajopt.load("atc_frankfurt_sector")
    assert p.earth and p.n >= 8
    assert p.separation[0, 1] * EARTH_RADIUS_M == pytest.approx(5 * 1852.0)
    assert p.agents[0].scale == pytest.approx(EARTH_RADIUS_M + 35000 * 0.3048)
    for method in ("relax", "nlp"):
        r = solve(solved, "atc_frankfurt_sector", method)
        km = r.summary["min_separation_km"]
        assert km >= 9.26
        # the same number from dense samples of the great-circle arcs
        sub = slerp(r.x[:-1, :, None], r.x[1:, :, None],
                    np.linspace(0, 1, 33)[None, None, :])
        d = angle(sub[:, :, None], sub[:, None, :]) * EARTH_RADIUS_M / 1e3
        d[:, np.eye(p.n, dtype=bool)] = np.inf
        assert km <= d.min() + 1e-6 and km >= d.min() - 0.05
        lat_lon = r.arrays["latlon_deg"]
        assert lat_lon.shape == (r.x.shape[0], p.n, 2)
        assert np.allclose(latlon_to_unit(*np.radians(np.moveaxis(lat_lon[-1], -1, 0))),
                           r.x[-1])
    # without the separation requirement the same flights come within 5 nmi
    free = dataclasses.replace(p, separation=np.zeros_like(p.separation))
    assert trajopt.solve(free).summary["min_separation_km"] < 9.26


# -- loader ------------------------------------------------------------------------------------
BASE = """
family = "sphere"
units = {{ length = "km", angle = "deg" }}
[sphere]
{sphere}
[team]
{team}
[consensus]
{consensus}
[[agents]]
{a1}
[[agents]]
{a2}
{extra}
"""


def _text(**kw):
    d = dict(sphere="radius = 1.0", team="", consensus="", a1="start = [1.0, 0.0, 0.0]",
             a2="start = [0.0, 1.0, 0.0]", extra="")
    d.update(kw)
    return BASE.format(**d)


def test_loader_reads_latlon_altitude_and_units(write_problem):
    p = trajopt.load(write_problem(_text(
        sphere="earth = true", team='separation_distance = "5 nmi"\naltitude = "35000 ft"',
        consensus='protocol = "reconfigure"',
        a1="start_latlon = [50.0, 8.0]\ngoal_latlon = [51.0, 9.0]",
        a2='start_latlon = [40.0, -3.0]\ngoal_latlon = [41.0, -2.0]\naltitude = 11.0')))
    assert isinstance(p, SphereProblem)
    assert p.starts[0] == pytest.approx(latlon_to_unit(np.radians(50), np.radians(8)))
    assert p.agents[0].altitude == pytest.approx(10668.0)
    assert p.agents[1].altitude == pytest.approx(11000.0)
    assert p.separation[0, 1] == pytest.approx(9260.0 / EARTH_RADIUS_M)


@pytest.mark.parametrize("kw, field", [
    (dict(a1="start = [1.0, 0.0, 0.0]\nstart_latlon = [0.0, 0.0]"), "start_latlon"),
    (dict(a1="start = [2.0, 0.0, 0.0]"), "start"),
    (dict(team='separation_distance = "5 parsecs"', sphere="earth = true"),
     "separation_distance"),
    (dict(team="separation = 95.0"), "separation"),
    (dict(a2="start = [0.9962, 0.0872, 0.0]", team="separation = 10.0"), "agents[1].start"),
    (dict(consensus='protocol = "formation"'), "separation"),
    (dict(consensus='protocol = "reconfigure"'), "agents[0]"),
    (dict(consensus='protocol = "formation"', team="separation = 10.0",
          extra="[rotation]\naxis = [0.0, 0.0, 0.0]\nangle = 1.0\nsteps = 3"), "rotation.axis"),
    (dict(extra="[rotation]\naxis = \"mean\"\nangle = 1.0\nsteps = 3"), "rotation"),
    (dict(consensus="max_step = 20.0"), "consensus.max_step"),
    (dict(sphere="earth = true\nradius = 3.0"), "sphere.radius"),
    (dict(a1="start_latlon = [95.0, 0.0]"), "start_latlon"),
    (dict(extra="[[obstacles]]\ncenter = [1.0, 0.0, 0.0]\nhalf_angle = 10.0"),
     "agents[0].start"),
    (dict(extra="[[obstacles]]\ncenter = [0.0, 0.0, 1.0]\nhalf_angle = 100.0"),
     "half_angle"),
    (dict(a1="start = [1.0, 0.0, 0.0]", a2="start = [-1.0, 0.0, 0.0]"), "agents"),
    (dict(consensus="colour = 3"), "consensus.colour"),
])
def test_loader_errors_name_the_field(write_problem, kw, field):
    with pytest.raises(ProblemError) as e:
        trajopt.load(write_problem(_text(**kw)))
    assert field in (e.value.field or ""), str(e.value)


def test_unknown_solver_is_reported():
    with pytest.raises(SolverNotFound):
        trajopt.solve("sphere_formation_4", "relax", solver="nosuchsolver")


def test_compare_runs_every_method_and_reports_a_decline(solved):
    """A formation: relax and nlp reach; scp (reconfigurations only) declines, its result
    an ``error`` saying it was rejected before any work."""
    by = {r.method: r for r in trajopt.compare("sphere_formation_4")}
    assert list(by) == ["relax", "nlp", "scp"]
    assert by["relax"].summary["status"] == by["nlp"].summary["status"] == "reached"
    assert by["scp"].summary["status"] == "error"
    assert by["scp"].message.startswith("rejected: ")


def test_sampling_a_result_stays_on_the_sphere(solved):
    r = solve(solved, "sphere_formation_4", "relax")
    t = np.linspace(r.t[0], r.t[-1], 101)
    y = r(t)
    assert np.abs(np.linalg.norm(y, axis=-1) - 1).max() < 1e-12
    k = 5
    mid = r(0.5 * (r.t[k] + r.t[k + 1]))
    assert np.allclose(mid, slerp(r.x[k], r.x[k + 1], 0.5), atol=1e-12)
