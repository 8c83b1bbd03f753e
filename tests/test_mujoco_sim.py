"""Plans flown in MuJoCo (issue 30): quadrotor teams and free rigid bodies.

Each physics test would fail if the engine model, the controller or the wiring were wrong:
hover thrust equals the engine's weight, a small step follows the closed form of the
linearised cascade (PID -> geometric attitude loop -> motor lag -> rigid body), a free
body conserves its angular momentum and a body-frame torque spins it up as the closed form
says, and two drones driven into each other touch in the engine and the run is
``collided``. The tests that need MuJoCo skip, with the reason, where it is not installed
(``pip install -e ".[sim]"``).
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest
from scipy import signal

import trajopt
from trajopt.cli import main
from trajopt.core.errors import ProblemError, SolverNotFound
from trajopt.maths import quaternion as qt
from trajopt.tracking import geometric as geo
from trajopt.tracking.airframes import AIRFRAMES, FLIGHT_ALTITUDE, GRAVITY, Airframe
from trajopt.tracking.mujoco_sim import available
from trajopt.tracking.tracker import PID, PIDLoop, simulate

needs_mujoco = pytest.mark.skipif(not available(),
                                  reason="MuJoCo is not installed (pip install -e '.[sim]')")
FRAMES = [pytest.param(a, id=a.name) for a in AIRFRAMES.values()]
DT = 1 / 30
#: A step small enough that the PID stays below its command limit (the derivative kick
#: is Kd * step / dt = 0.3 m/s^2 < 1 m/s^2) and the body tilts by well under a degree.
STEP = 0.01
#: The closed form's inner loop is continuous, the engine's is sampled every ~2 ms: the
#: zero-order hold delays the torques by ~1 ms against attitude time constants >= 0.1 s
#: (about 1 % of the response's rate); small-angle errors are ~1e-5. Measured: 0.13 %.
STEP_TOL = 0.01


# --- numpy only: the inner loop's algebra ---------------------------------------------------

@pytest.mark.parametrize("frame", FRAMES)
def test_allocation_maps_hover_to_weight_and_mixer_inverts_it(frame: Airframe):
    A = frame.allocation()
    hover = np.full(4, frame.weight / 4)
    assert np.allclose(A @ hover, [frame.weight, 0, 0, 0], atol=1e-15)
    rng = np.random.default_rng(0)
    f = rng.uniform(0.2, 0.8, (5, 4)) * frame.max_rotor_thrust  # inside the range
    ft = f @ A.T
    cmd, sat = geo.mix(ft[:, 0], ft[:, 1:], frame)
    assert np.allclose(cmd, f, rtol=1e-12) and not sat.any()
    cmd, sat = geo.mix(np.array([10 * frame.weight]), np.zeros((1, 3)), frame)
    assert np.allclose(cmd, frame.max_rotor_thrust) and sat.all()


@pytest.mark.parametrize("frame", FRAMES)
def test_geometric_controller_at_hover_and_a_tilt(frame: Airframe):
    """Level at hover: thrust m g, no torque; tilted by theta about y with zero rates and
    a_d = g e3: thrust m g cos(theta) and a restoring torque -J_y w_a^2 sin(theta)."""
    f, M = geo.attitude_control(np.array([[0, 0, GRAVITY]]), np.eye(3)[None],
                                np.zeros((1, 3)), frame)
    assert f[0] == pytest.approx(frame.weight, rel=1e-14) and np.abs(M).max() < 1e-15
    th = 0.1
    R = np.array([[[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0,
                                                                math.cos(th)]]])
    f, M = geo.attitude_control(np.array([[0, 0, GRAVITY]]), R, np.zeros((1, 3)), frame)
    assert f[0] == pytest.approx(frame.weight * math.cos(th), rel=1e-12)
    wa = frame.attitude_frequency
    assert M[0] == pytest.approx([0, -frame.inertia[1] * wa ** 2 * math.sin(th), 0],
                                 abs=1e-15)


def test_motor_lag_is_the_exact_first_order_step():
    frame = AIRFRAMES["crazyflie21"]
    tau, h = frame.motor_time_constant, 0.01
    out = geo.motor_step(np.zeros((1, 4)), np.ones((1, 4)), h, frame)
    assert out == pytest.approx(np.full((1, 4), 1 - math.exp(-h / tau)), rel=1e-14)


def test_crazyflie_figures_are_foersters():
    cf = AIRFRAMES["crazyflie21"]
    # Förster's thrust map at full PWM: 0.1597 N per rotor, thrust-to-weight 2.41
    assert cf.max_rotor_thrust == pytest.approx(0.1597, abs=1e-4)
    assert cf.thrust_to_weight == pytest.approx(2.41, abs=0.01)


# --- the engine -------------------------------------------------------------------------------

def _fly(x_ref: np.ndarray, frame: Airframe, radii: np.ndarray | None = None, **kw):
    from trajopt.tracking.mujoco_sim import fly

    n = x_ref.shape[1]
    return fly(x_ref, DT, PID(), frame, np.full(n, 0.1) if radii is None else radii, **kw)


@needs_mujoco
@pytest.mark.parametrize("frame", FRAMES)
def test_hover_thrust_equals_the_engines_weight(frame: Airframe):
    import mujoco

    from trajopt.tracking.mujoco_sim import model_xml

    K = 151
    x_ref = np.zeros((K, 1, 2))
    fl = _fly(x_ref, frame)
    m = mujoco.MjModel.from_xml_string(model_xml(np.array([[0, 0, 0.5]]), np.array([0.1]),
                                                 (), 2, frame, 0.002))
    weight = float(m.body_mass[1]) * -float(m.opt.gravity[2])
    assert fl.rotor_thrust[-30:].sum(axis=-1) == pytest.approx(weight, rel=1e-9)
    assert np.abs(fl.x[:, 0] - [0, 0, FLIGHT_ALTITUDE]).max() < 1e-9
    assert np.abs(qt.angle_between(fl.q[:, 0], np.array([0, 0, 0, 1.0]))).max() < 1e-9
    assert fl.rotor_saturation_fraction == 0 and not fl.contacts


def _closed_form_step(frame: Airframe, K: int) -> np.ndarray:
    """The sampled PID on the ZOH discretisation of the linearised cascade
    (:func:`trajopt.tracking.geometric.lateral_transfer`), step STEP at sample 1."""
    num, den = geo.lateral_transfer(frame)
    A, B, C, _, _ = signal.cont2discrete(signal.tf2ss(num, den), DT, method="zoh")
    z = np.zeros(A.shape[0])
    loop = PIDLoop(PID(), DT, 1, 1)
    out = np.empty(K)
    for k in range(K):
        out[k] = (C @ z)[0]
        u, _ = loop.command(np.array([[(STEP if k else 0.0) - out[k]]]))
        z = A @ z + B[:, 0] * u[0, 0]
    return out


@needs_mujoco
@pytest.mark.parametrize("frame", FRAMES)
def test_step_response_follows_the_closed_form_of_the_cascade(frame: Airframe):
    K = 361
    x_ref = np.zeros((K, 1, 2))
    x_ref[1:, 0, 0] = STEP
    fl = _fly(x_ref, frame)
    model = _closed_form_step(frame, K)
    assert np.abs(fl.x[:, 0, 0] - model).max() < STEP_TOL * STEP
    overshoot = fl.x[:, 0, 0].max() / STEP - 1
    assert overshoot == pytest.approx(model.max() / STEP - 1, abs=STEP_TOL)
    # the inner loop's lag only adds overshoot to the double integrator's (A.4.3)
    di = simulate(x_ref, DT, PID()).x[:, 0, 0]
    assert overshoot > di.max() / STEP - 1
    assert np.abs(fl.x[:, 0, 1]).max() < 1e-9  # nothing leaks into y


@needs_mujoco
def test_free_body_conserves_angular_momentum_and_torque_spins_it_up():
    from trajopt.tracking.mujoco_bodies import fly_torques

    J = np.array([[1.2, 1.0, 0.8]])
    K = 201
    t = np.linspace(0.0, 20.0, K)
    fl = fly_torques(t, np.array([[0, 0, 0, 1.0]]), np.array([[0.3, 1.0, 0.2]]),
                     np.zeros((K, 1, 3)), J)
    L = fl.momentum[:, 0]
    # RK4 at 0.01 s: the global error is ~ (|w| h)^4 per unit time, ~1e-8 over 20 s
    assert np.abs(L - L[0]).max() < 1e-6 * np.linalg.norm(L[0])
    energy = 0.5 * np.sum(J * fl.w[:, 0] ** 2, axis=-1)
    assert np.abs(energy - energy[0]).max() < 1e-6 * energy[0]
    assert np.abs(fl.w[:, 0] - fl.w[0, 0]).max() > 0.1  # it tumbles: the test is not idle
    # a constant body torque about the principal x axis from rest: w = tau t / J_x, and
    # the rotation angle tau t^2 / (2 J_x), about x
    tau = 0.05
    fl = fly_torques(t, np.array([[0, 0, 0, 1.0]]), np.zeros((1, 3)),
                     np.tile([tau, 0, 0], (K, 1, 1)), J)
    assert fl.w[:, 0, 0] == pytest.approx(tau * t / J[0, 0], rel=1e-9, abs=1e-12)
    angle = tau * t ** 2 / (2 * J[0, 0])
    expect = np.c_[np.sin(angle / 2), np.zeros((K, 2)), np.cos(angle / 2)]
    sign = np.sign(np.sum(fl.q[:, 0] * expect, axis=-1))[:, None]  # q and -q: one attitude
    assert np.abs(fl.q[:, 0] - sign * expect).max() < 1e-9


HEAD_ON = """
family = "tracking"
[team]
radius = 0.1
safety = 0.05
[[agents]]
name = "a"
start = [0.0, 0.0]
[[agents]]
name = "b"
start = [2.0, {y}]
[plan]
source = "waypoints"
waypoints = {{ a = [[2.0, 0.0]], b = [[0.0, {y}]] }}
[sim]
engine = "{engine}"
airframe = "crazyflie21"
settle_time = 2.0
"""


@needs_mujoco
def test_two_drones_driven_into_each_other_touch_in_the_engine_and_collide(write_problem):
    p = trajopt.load(write_problem(HEAD_ON.format(y=0.0, engine="mujoco")))
    s = trajopt.solve(p, "pid").summary
    assert s["engine"] == "mujoco" and s["status"] == "collided"
    assert s["sim_contacts"] >= 1 and "drone0 - drone1" in s["message"]
    assert s["min_clearance"] < 0
    # the same file 2 r* + 0.1 m apart sideways: they pass, the engine records nothing
    p = trajopt.load(write_problem(HEAD_ON.format(y=0.3, engine="mujoco"), "apart"))
    s = trajopt.solve(p, "pid").summary
    assert s["sim_contacts"] == 0 and s["status"] != "collided" and s["min_clearance"] > 0


@needs_mujoco
def test_track_cli_flies_a_waypoints_file_and_an_attitudes_plan(capsys):
    # the rigid body lags its reference by more than the 0.1 m its E leaves for tracking
    # (no contact): the flight broke its margin's promise, 'unsafe', exit 1
    assert main(["track", "track_a61_waypoints", "--sim", "mujoco", "--json"]) == 1
    s = json.loads(capsys.readouterr().out)
    assert s["engine"] == "mujoco" and s["sim_airframe"] == "ardrone2"
    assert s["status"] == "unsafe" and s["sim_contacts"] == 0
    assert s["tracking_max_error"] > s["tracking_budget"] and "tracking budget" in s["message"]
    assert s["sim_real_time_factor"] > 0 and s["tracking_rmse"] > 0
    # the flown end is 0.33 deg from the target (tolerance 0.25 deg): 'stalled', exit 1
    assert main(["track", "att_4_5_1_rendezvous", "--sim", "mujoco", "--json"]) in (0, 1)
    s = json.loads(capsys.readouterr().out)
    assert s["method"] == "relax-mujoco" and s["engine"] == "mujoco"
    assert s["status"] in ("reached", "stalled") and s["max_violation"] == 0
    assert 0 < s["sim_drift_max_deg"] < 5.0  # the relax planner's Euler model, per step
    assert s["consensus_error_deg"] < 1.0


def test_track_an_attitudes_file_without_the_engine_is_a_clear_error(capsys):
    assert main(["track", "att_4_5_1_rendezvous"]) == 2
    err = capsys.readouterr().err
    assert "--sim" in err and "mujoco" in err and "Traceback" not in err


def test_missing_mujoco_is_solver_not_found_naming_the_extra(monkeypatch, write_problem):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco now raises ImportError
    p = trajopt.load(write_problem(HEAD_ON.format(y=0.0, engine="mujoco")))
    with pytest.raises(SolverNotFound, match=r"\[sim\]"):
        trajopt.solve(p, "pid")
    with pytest.raises(SolverNotFound, match=r"\[sim\]"):
        trajopt.solve(trajopt.load("track_a61_waypoints"), "pid", sim="mujoco")


def test_bad_engine_or_airframe_names_the_field(write_problem):
    with pytest.raises(ProblemError, match="engine"):
        trajopt.load(write_problem(HEAD_ON.format(y=0.0, engine="bullet")))
    with pytest.raises(ProblemError, match="airframe"):
        trajopt.solve(trajopt.load("track_a61_waypoints"), "pid", airframe="x500")


@needs_mujoco
def test_recording_shows_the_flown_bodies_with_their_attitude(tmp_path, write_problem):
    from trajopt.record import record_results
    from trajopt.record.read import read_recording

    p = trajopt.load(write_problem(HEAD_ON.format(y=0.3, engine="mujoco")))
    r = trajopt.solve(p, "pid")
    record_results([r], path=tmp_path / "f.rrd")
    data = read_recording(tmp_path / "f.rrd")
    body = data["/pid/vehicles/1/body"]
    _, quat = body.values("Transform3D:quaternion")
    q = np.array(quat).reshape(len(r.t), 4)
    sign = np.sign(np.sum(q * r.arrays["body_q"][:, 1], axis=-1))[:, None]
    assert np.abs(q - sign * r.arrays["body_q"][:, 1]).max() < 1e-6  # float32 storage
    _, trans = body.values("Transform3D:translation")
    np.testing.assert_allclose(np.array(trans).reshape(len(r.t), 3)[:, :2], r.x[:, 1],
                               rtol=2e-6, atol=1e-6)
    assert "Boxes3D:half_sizes" in data["/pid/vehicles/1/body/hull"].static
    assert "/pid/vehicles/1/reference" in data  # beside the reference


@needs_mujoco
def test_a_non_convex_polygon_is_its_own_shape_in_the_engine():
    """An L-shaped obstacle: a drone in its notch (inside the convex hull, outside the
    polygon) touches nothing; driven into the polygon's arm it touches the obstacle."""
    from trajopt.models.problem import PolygonObstacle

    ell = PolygonObstacle(name="ell", vertices=np.array(
        [[0, 0], [2, 0], [2, 0.5], [0.5, 0.5], [0.5, 2], [0, 2]], float))
    K = 151
    notch = np.tile([1.5, 1.5], (K, 1, 1))
    fl = _fly(notch, AIRFRAMES["crazyflie21"], obstacles=(ell,))
    assert not fl.contacts
    into = notch.copy()
    into[:, 0, 1] = np.linspace(1.5, 0.3, K)  # ends 0.2 m inside the arm's top edge
    fl = _fly(into, AIRFRAMES["crazyflie21"], obstacles=(ell,))
    assert fl.contacts and set(fl.contacts[0][1:]) == {"drone0", "obstacle ell"}


TWO_SPACECRAFT = """
family = "attitudes"
units = { angle = "deg", length = "m", time = "s" }
[team]
max_rate = 30.0
max_torque = 0.1
[graph]
topology = "complete"
[consensus]
protocol = "rendezvous"
dt = 0.2
max_steps = 50
[[spacecraft]]
name = "A"
q0 = [0.6882, 0.0340, 0.5727, 0.4441]
inertia = [1.2, 1.0, 0.8]
w0 = [2.0, -1.0, 0.5]
[[spacecraft]]
name = "B"
q0 = [0.7146, -0.3404, -0.3689, -0.4872]
inertia = [0.5, 1.4, 1.1]
w0 = [-0.5, 0.0, 3.0]
"""


@needs_mujoco
def test_a_plan_of_the_engines_own_motion_flies_with_no_drift(write_problem):
    """A 'plan' that is itself an engine flight of random torques (each spacecraft its own
    inertia and w0) flies back exactly: fly_plan hands every body its own inertia, start
    and torques, and the judge's drift is ~0; the same torques on swapped inertias drift."""
    from dataclasses import replace

    from trajopt.metrics import evaluate
    from trajopt.models.result import Outcome, Result
    from trajopt.tracking.mujoco_bodies import fly_plan, fly_torques

    p = trajopt.load(write_problem(TWO_SPACECRAFT))
    K = 41
    t = np.arange(K) * p.dt
    tau = np.random.default_rng(3).uniform(-0.05, 0.05, (K, 2, 3))
    made = fly_torques(t, p.q0, p.w0, tau, p.inertias, p.positions)
    plan = Result(problem=p, method="made", outcome=Outcome.CONVERGED, t=t, q=made.q,
                  stats={"steps": K - 1}, arrays={"w": made.w, "tau": tau})
    s = evaluate(fly_plan(plan))
    assert s["engine"] == "mujoco" and s["method"] == "made-mujoco"
    # the judge's angle is 2 acos(|q . q'|), which resolves ~3e-8 rad (2e-6 deg) near 0
    assert s["sim_drift_max_deg"] < 1e-4
    swapped = replace(plan, q=fly_torques(t, p.q0, p.w0, tau, p.inertias[::-1],
                                          p.positions).q)
    assert evaluate(fly_plan(swapped))["sim_drift_max_deg"] > 1.0


@needs_mujoco
def test_an_inertia_no_rigid_body_has_is_a_clear_error(write_problem, capsys):
    path = write_problem(TWO_SPACECRAFT.replace("[0.5, 1.4, 1.1]", "[0.5, 2.0, 1.1]"))
    assert main(["track", str(path), "--sim", "mujoco"]) == 2
    err = capsys.readouterr().err
    assert "spacecraft[1].inertia" in err and "Traceback" not in err


@needs_mujoco
def test_an_attitudes_recording_holds_the_plan_beside_the_flight(tmp_path, capsys):
    from trajopt.record.read import read_recording

    out = tmp_path / "a.rrd"
    assert main(["track", "att_4_5_5_consensus_plumes", "--sim", "mujoco", "--record",
                 str(out)]) in (0, 1)
    assert f"recording: {out}" in capsys.readouterr().out
    data = read_recording(out)
    assert "/relax/spacecraft/0" in data and "/relax-mujoco/spacecraft/0" in data
