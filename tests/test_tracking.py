"""The PID tracker on the double integrator (appendix A) and the tracking family."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.signal as sig

import trajopt
from trajopt.cli import main
from trajopt.core.errors import ProblemError
from trajopt.families.tracking import TrackingProblem, from_positions
from trajopt.metrics import evaluate
from trajopt.models.result import Outcome, Result
from trajopt.tracking.tracker import (
    DEFAULT_GAINS,
    GAIN_SETS,
    PID,
    Disturbances,
    closed_loop_poles,
    loop_matrix,
    simulate,
    spectral_radius,
    zoh,
)

A42 = dict(kp=0.9, ki=0.2, kd=1.0)  # thesis A.4.2 step-response gains
A61 = dict(kp=0.5, ki=0.5, kd=0.8)  # thesis A.6.1 flight gains
X0_A61 = np.array([-0.44362, 0.00027])
THESIS_RETURN_A61 = np.array([-0.4355, -0.01563])


def step_response(gains: dict, dt: float, T: float, **pid) -> tuple[np.ndarray, np.ndarray]:
    """Simulated unit step of one axis: reference 0 at t = 0, 1 after (times shifted so the
    step is at t = 0)."""
    K = int(round(T / dt)) + 2
    ref = np.ones((K, 1, 1))
    ref[0] = 0.0
    f = simulate(ref, dt, PID(**gains, command_limit=pid.pop("command_limit", np.inf), **pid))
    return f.t[1:] - dt, f.x[1:, 0, 0]


def overshoot_and_settling(t: np.ndarray, y: np.ndarray, band: float = 0.02
                           ) -> tuple[float, float]:
    outside = np.nonzero(np.abs(y - 1.0) > band)[0]
    return float(y.max() - 1.0), float(t[outside[-1] + 1]) if outside.size else 0.0


def test_step_response_matches_closed_loop_model_a43():
    """(A.4.3) with the A.4.2 gains: the whole response, overshoot and 2 % settling time."""
    t, y = step_response(A42, 2e-3, 30.0)
    num, den = [A42["kd"], A42["kp"], A42["ki"]], [1.0, A42["kd"], A42["kp"], A42["ki"]]
    _, y_model = sig.step(sig.lti(num, den), T=t)
    assert np.abs(y - y_model).max() < 2e-3
    os_sim, ts_sim = overshoot_and_settling(t, y)
    os_model, ts_model = overshoot_and_settling(t, y_model)
    assert os_sim == pytest.approx(os_model, abs=2e-3)
    assert os_model == pytest.approx(0.378, abs=2e-3)
    assert ts_sim == pytest.approx(ts_model, abs=0.1)
    # at the AR.Drone's 30 Hz the sampled loop stays close to the model
    t30, y30 = step_response(A42, 1 / 30, 40.0)
    _, ym30 = sig.step(sig.lti(num, den), T=t30)
    assert np.abs(y30 - ym30).max() < 0.05


def test_thesis_flight_gains_are_unstable_on_the_double_integrator():
    """Kp 0.5, Ki 0.5, Kd 0.8 (A.6.1): Routh-Hurwitz fails (Kd Kp = 0.4 < Ki = 0.5); the free
    response grows at the rate of the right-half-plane pole pair."""
    poles = closed_loop_poles(**A61)
    sigma, omega = max((p.real, abs(p.imag)) for p in poles)
    assert sigma == pytest.approx(0.0393, abs=1e-4) and omega == pytest.approx(0.7533, abs=1e-4)
    assert spectral_radius(**A61, dt=1 / 30) > 1 > spectral_radius(**A42, dt=1 / 30)
    # enough drag stabilises it: (Kd + c) Kp > Ki  <=>  c > 0.2
    assert max(closed_loop_poles(**A61, drag=0.25).real) < 0 < max(
        closed_loop_poles(**A61, drag=0.15).real)
    t, y = step_response(A61, 2e-3, 70.0)
    err = y - 1.0
    peaks = [i for i in range(1, len(err) - 1)
             if abs(err[i]) >= abs(err[i - 1]) and abs(err[i]) > abs(err[i + 1])]
    late = [i for i in peaks if t[i] > 30.0]
    ratio = abs(err[late[2]]) / abs(err[late[0]])  # one period apart (|peaks| every half)
    assert ratio == pytest.approx(math.exp(sigma * 2 * math.pi / omega), rel=0.02)


def test_sampled_loop_eigenvalues_approach_exp_of_the_poles():
    dt = 1e-3
    ev = np.linalg.eigvals(loop_matrix(**A42, dt=dt, drag=0.3))
    for p in closed_loop_poles(**A42, drag=0.3):
        assert np.abs(ev - np.exp(p * dt)).min() < 5 * dt * dt * abs(p) + 1e-9


@pytest.mark.parametrize("drag", [0.0, 1e-12, 0.4, 2.0])
def test_zoh_is_the_exact_discretisation(drag):
    dt = 0.05
    A = np.array([[0.0, 1.0], [0.0, -drag]])
    B = np.array([[0.0], [1.0]])
    Ad, Bd, *_ = sig.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    alpha, b1, b2, b3 = zoh(dt, drag)
    np.testing.assert_allclose(Ad, [[1.0, b1], [0.0, alpha]], atol=1e-12)
    np.testing.assert_allclose(Bd[:, 0], [b2, b3], atol=1e-12)
    if drag == 0.0:
        assert (alpha, b1, b2, b3) == (1.0, dt, dt * dt / 2, dt)  # (A.2.2)


def test_saturation_and_anti_windup():
    lim = 0.3
    t, y_aw = step_response(A42, 1 / 30, 60.0, command_limit=lim, anti_windup=True)
    _, y_wu = step_response(A42, 1 / 30, 60.0, command_limit=lim, anti_windup=False)
    ref = np.ones((len(t) + 1, 1, 1))
    ref[0] = 0
    f = simulate(ref, 1 / 30, PID(**A42, command_limit=lim))
    assert np.abs(f.u).max() <= lim + 1e-15 and f.saturated.any()
    assert np.abs(np.diff(f.v[:, 0, 0])).max() <= lim / 30 + 1e-12
    os_aw, ts_aw = overshoot_and_settling(t, y_aw)
    os_wu, ts_wu = overshoot_and_settling(t, y_wu)
    assert os_aw < 0.6 * os_wu and ts_aw < ts_wu


def _hover_flight(seed: int, **dist) -> object:
    ref = np.zeros((600, 2, 2))
    ref[:, 1] = [2.0, 0.0]
    return simulate(ref, 1 / 30, PID(**A42), disturbances=Disturbances(seed=seed, **dist))


def test_disturbances_are_seeded_and_independent_streams():
    kw = dict(noise_std=0.01, dropout=0.1, gust_std=0.2, gust_tau=0.5)
    a, b, c = _hover_flight(7, **kw), _hover_flight(7, **kw), _hover_flight(8, **kw)
    for name in ("x", "y", "u", "gust", "dropped"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.allclose(a.x, c.x)
    # changing the drop-out rate does not change the noise or the gust realisation
    d = _hover_flight(7, **dict(kw, dropout=0.3))
    np.testing.assert_array_equal(a.gust, d.gust)
    kept = ~a.dropped & ~d.dropped
    np.testing.assert_allclose((a.y - a.x)[kept], (d.y - d.x)[kept], atol=1e-15)


def test_dropouts_hold_the_last_measurement_and_noise_has_its_std():
    f = _hover_flight(3, noise_std=0.02, dropout=0.25)
    assert not f.dropped[0].any()
    k, i = np.nonzero(f.dropped)
    np.testing.assert_array_equal(f.y[k, i], f.y[k - 1, i])
    assert f.dropped.mean() == pytest.approx(0.25, abs=0.03)
    fresh = ~f.dropped
    assert (f.y - f.x)[fresh].std() == pytest.approx(0.02, rel=0.05)


def test_downwash_pushes_drones_apart_with_the_stated_magnitude():
    ref = np.zeros((3, 2, 2))
    ref[:, 1] = [1.0, 0.0]
    f = simulate(ref, 0.01, PID(kp=0, ki=0, kd=0),
                 disturbances=Disturbances(proximity_accel=0.3, proximity_range=3.0))
    np.testing.assert_allclose(f.gust[0], [[-0.2, 0.0], [0.2, 0.0]], atol=1e-12)
    assert f.x[-1, 0, 0] < 0 < f.x[-1, 1, 0] - 1.0


def test_feedforward_tracks_a_retimed_path_closely():
    from trajopt.tracking.retime import retime

    traj = retime(np.array([[0.0, 0.0], [2.0, 1.0], [2.5, -1.0]]), 1.0, 0.5)
    t = np.arange(int(traj.duration * 30) + 60) / 30
    x, v, a = traj(t), traj(t, 1), traj(t, 2)
    ff = simulate(x, 1 / 30, PID(**A42, feedforward=True), v_ref=v, a_ref=a)
    fb = simulate(x, 1 / 30, PID(**A42, feedforward=False), v_ref=v, a_ref=a)
    e_ff = np.linalg.norm(ff.x - x, axis=-1).max()
    assert e_ff < 0.01 < np.linalg.norm(fb.x - x, axis=-1).max()


# -- the family, from problem files -------------------------------------------------------

def test_a61_waypoints_return_within_the_thesis_error():
    r = trajopt.solve("track_a61_waypoints")
    s = r.summary
    thesis_err = float(np.linalg.norm(THESIS_RETURN_A61 - X0_A61))  # 1.78 cm
    assert s["status"] == "reached" and s["retime_limits_ok"] and s["closed_loop_stable"]
    assert s["goal_error_max"] < thesis_err
    np.testing.assert_allclose(r.targets[0], X0_A61)
    # the reference passes every waypoint (at rest), and the drone passes near it
    tp = r.arrays["t_plan"]
    waypoints = r.arrays["x_plan"][:, 0]
    idx = np.rint(tp / r.problem.dt).astype(int)
    np.testing.assert_allclose(r(tp)[:, 0], waypoints, atol=s["tracking_max_error"] + 1e-9)
    assert np.abs(r.arrays["x_ref"][idx, 0] - waypoints).max() < 1e-3
    assert s["tracking_max_error"] < 0.05 and s["dropouts"] > 0
    assert r.x.shape == r.arrays["x_ref"].shape == (len(r.t), 1, 2)


def test_flown_not_planned_trajectory_is_judged():
    p = trajopt.load("track_a61_waypoints")
    t = np.arange(4.0)
    ref = np.zeros((4, 2, 2))
    ref[:, 1] = [1.0, 0.0]  # centres 1 m apart, radii 0.33: clear
    flown = ref.copy()
    flown[2, 1] = [0.5, 0.0]  # pushed to 0.5 m: collides
    two = replace(p, agents=p.agents * 2, arena_lo=None, arena_hi=None)
    arrays = dict(x_ref=ref, v_ref=np.zeros_like(ref), a_ref=np.zeros_like(ref),
                  saturated=np.zeros((3, 2, 2), bool), dropped=np.zeros((4, 2), bool))
    r = Result(problem=two, method="pid", outcome=Outcome.CONVERGED, t=t, x=flown,
               targets=ref[-1], radii=two.radii, safety_radii=two.safety_radii, arrays=arrays)
    s = evaluate(r)
    assert s["status"] == "collided" and s["collisions"] == 2
    assert s["reference_min_clearance"] == pytest.approx(1.0 - 0.66)
    assert s["min_clearance"] == pytest.approx(0.5 - 0.66)
    r.x, r.arrays["x_ref"] = ref, flown  # the reverse: a bad plan flown safely is safe
    s = evaluate(r)
    assert s["collisions"] == 0 and s["status"] == "reached"


def test_a62_consensus_plan_flies_through_drone3_and_is_caught():
    p = trajopt.load("track_a62_two_drone")
    assert p.planner is not None and p.obstacles[0].name == "drone3"
    r = trajopt.solve(replace(p, plan_methods=("consensus",)))
    s = r.summary
    assert s["plan_method"] == "consensus" and s["plan_status"] == "collided"
    assert s["status"] == "collided" and s["collisions"] > 0 and s["min_clearance"] < -0.2
    # the follower still arrives next to its leader
    assert s["goal_error_max"] < p.goal_tolerance


def test_a62_relax_plan_is_flown_without_collision():
    r = trajopt.solve("track_a62_two_drone")
    s = r.summary
    installed = trajopt.methods("positions")
    assert s["plan_method"] == next(m for m in r.problem.plan_methods if m in installed)
    assert s["plan_method"] == "relax" and s["plan_status"] == "reached"
    assert s["status"] == "reached" and s["collisions"] == 0
    # the flown clearance to drone 3 and the leader is close to the plan's
    assert s["min_clearance"] > 0.2 and abs(s["min_clearance"] - s[
        "reference_min_clearance"]) < s["tracking_max_error"] + 1e-9
    assert s["retime_limits_ok"] and r.stats["retime_path_deviation"] < 0.05


def test_half_pitch_with_gusts_is_seeded():
    a = trajopt.solve("track_half_pitch_gusts")
    b = trajopt.solve("track_half_pitch_gusts")
    c = trajopt.solve("track_half_pitch_gusts", seed=11)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.stats["seed"] == 3025 and c.stats["seed"] == 11 and not np.allclose(a.x, c.x)
    s = a.summary
    assert s["n_agents"] == 3 and s["retime_limits_ok"] and s["tracking_max_error"] > 0.1
    # the outer drones are pushed outwards by the downwash of the middle one
    d = a.x[-1] - a.targets
    assert d[0, 1] < 0 < d[2, 1]


def test_the_thesis_flight_gains_are_a_named_option_reported_unstable(write_problem):
    p = trajopt.load("track_a61_waypoints")
    r = trajopt.solve(replace(p, pid=PID(**A61), settle_time=2.0))
    assert r.summary["closed_loop_stable"] is False
    assert "unstable" in r.summary["message"]
    f = write_problem('family = "tracking"\n[[agents]]\nstart = [0, 0]\nradius = 0.1\n'
                      '[pid]\ngains = "thesis_flight"\n', "thesis_gains")
    d = trajopt.load(f).pid
    assert (d.kp.tolist(), d.ki.tolist(), d.kd.tolist()) == ([0.5] * 2, [0.5] * 2, [0.8] * 2)
    with pytest.raises(ProblemError, match="gains"):
        trajopt.load(write_problem('family = "tracking"\n[[agents]]\nstart = [0, 0]\n'
                                   'radius = 0.1\n[pid]\ngains = "fast"\n', "bad_gains"))


def test_the_default_gains_are_stable_with_feedforward():
    pid = PID()
    assert (pid.kp, pid.ki, pid.kd) == GAIN_SETS[DEFAULT_GAINS] == (0.9, 0.2, 1.0)
    assert pid.feedforward
    assert pid.kd * pid.kp > pid.ki  # Routh-Hurwitz for s^3 + kd s^2 + kp s + ki


@pytest.mark.parametrize("name", ["cross_path_2d_4", "polygons_2d", "head_on_2"])
def test_track_flies_bundled_positions_plans_without_collision(name):
    # with the thesis's flight gains and no feedforward, cross_path_2d_4 collided 316
    # times; polygons_2d's reference spline cut 0.26 m into an obstacle the plan avoided
    r = trajopt.solve(from_positions(trajopt.load(name)), "pid")
    s = r.summary
    assert s["status"] == "reached" and s["collisions"] == 0, s
    assert s["closed_loop_stable"] and s["reference_min_clearance"] > 0


def test_a_reference_held_to_its_budget_keeps_its_limits():
    """room_windows_1's reference, held to E/4 = 1.25 cm, broke its acceleration limit by
    0.08 % between toppra's grid points (judged collided) until the check looked at 7
    points between them."""
    s = trajopt.solve(from_positions(trajopt.load("room_windows_1")), "pid").summary
    assert s["retime_limits_ok"] and s["retime_max_accel_ratio"] <= 1.0
    assert s["collisions"] == 0 and s["retime_path_deviation"] <= 0.05 / 4 + 1e-9


def test_units_are_converted(write_problem):
    text = """
        family = "tracking"
        units = {{ length = "{u}", time = "{tu}" }}
        [team]
        radius = {r}
        [[agents]]
        start = [0, 0]
        [plan]
        waypoints = {{ agent0 = [[{w}, 0]] }}
        [retime]
        v_max = {v}
        a_max = {a}
        [pid]
        kp = {kp}
        command_limit = {a}
        [sim]
        dt = {dt}
        drag = {c}
    """
    m = trajopt.load(write_problem(text.format(u="m", tu="s", r=0.3, w=2, v=1, a=0.5,
                                               kp=0.9, dt=0.05, c=0.1), "m"))
    mm = trajopt.load(write_problem(text.format(u="mm", tu="ms", r=300, w=2000, v=1,
                                                a=0.5e-3, kp=0.9e-6, dt=50, c=1e-4), "mm"))
    for f in ("v_max", "a_max"):
        np.testing.assert_allclose(getattr(m, f), getattr(mm, f))
    np.testing.assert_allclose(m.pid.kp, mm.pid.kp)
    np.testing.assert_allclose(m.pid.command_limit, mm.pid.command_limit)
    assert (m.dt, m.drag) == pytest.approx((mm.dt, mm.drag))
    np.testing.assert_allclose(m.waypoints[0], mm.waypoints[0])
    d = trajopt.load(write_problem('family = "tracking"\n[[agents]]\nstart = [0, 0]\n'
                                   "radius = 0.1\n", "defaults"))
    assert isinstance(d, TrackingProblem) and d.pid.kp.tolist() == [0.9, 0.9]
    assert d.pid.feedforward
    np.testing.assert_allclose((d.v_max, d.a_max), [[1.0, 1.0], [0.5, 0.5]])


BASE = """
family = "tracking"
[team]
radius = 0.3
[[agents]]
name = "d"
start = [0, 0]
"""


@pytest.mark.parametrize("extra, field", [
    ('[plan]\nwaypoints = { e = [[1, 1]] }', "plan.waypoints.e"),
    ('[plan]\nwaypoints = { d = [[1, 1]] }\n[[obstacles]]\ntype = "sphere"\n'
     'center = [1, 1]\nradius = 0.2', "plan.waypoints.d[0]"),
    ('[arena]\nlo = [1, 1]\nhi = [2, 2]', "agents[0].start"),
    ('[arena]\nlo = [1, 1]\nhi = [0, 2]', "arena.hi"),
    ("[retime]\nv_max = -1", "retime.v_max"),
    ("[retime]\na_max = [1, 2, 3]", "retime.a_max"),
    ("[retime]\ndeviation_share = 0", "retime.deviation_share"),
    ("[retime]\ndeviation_share = 1", "retime.deviation_share"),
    ("[retime]\ndeviation_share = -0.1", "retime.deviation_share"),
    ('[retime]\ndeviation_share = "quarter"', "retime.deviation_share"),
    ("[pid]\nkd = -0.1", "pid.kd"),
    ("[noise]\ndropout = 1.0", "noise.dropout"),
    ("[sim]\nseed = -3", "sim.seed"),
    ("[gusts]\nstdd = 0.1", "gusts.stdd"),
    ('[plan]\nsource = "waypoints"\n[graph]\ntopology = "complete"', "graph"),
    ('[plan]\nsource = "planner"\nmethod = 3\n[graph]\ntopology = "complete"',
     "plan.method"),
])
def test_bad_files_name_the_field(write_problem, extra, field):
    with pytest.raises(ProblemError) as e:
        trajopt.load(write_problem(BASE + extra))
    assert e.value.field == field


def test_cli_track(tmp_path, capsys):
    out = tmp_path / "a61"
    assert main(["track", "track_a61_waypoints", "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["status"] == "reached" and s["family"] == "tracking"
    with np.load(out / "trajectory.npz") as z:
        assert z["x"].shape == z["x_ref"].shape and z["u"].shape[0] == z["x"].shape[0] - 1
    # a positions file is flown with the family defaults (stable A.4.2 gains, feedforward)
    assert main(["track", "rendezvous_10", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["plan_method"] == "consensus" and s["closed_loop_stable"] is True
    assert main(["solve", "track_a61_waypoints", "--json"]) == 0
    capsys.readouterr()
