"""Attitudes family (thesis chapter 4): cones, consensus SDP, Q-CAC programs, experiments."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from oracles import thesis

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.formulations import attitudes_cones as cones
from trajopt.formulations import attitudes_consensus as ac
from trajopt.formulations import attitudes_qcac as aq
from trajopt.io.loader import load, parse_data
from trajopt.maths import qcac
from trajopt.maths import quaternion as qt
from trajopt.metrics import evaluate
from trajopt.models import dynamics as dyn
from trajopt.models.result import Outcome, Result

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"

raw = arrays(float, 4, elements=st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.1)
raw3 = arrays(float, 3, elements=st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.1)


def unit(v):
    return np.asarray(v, float) / np.linalg.norm(v)


# -- SPEC item 3: the keep-out matrix ---------------------------------------------------
@given(raw, raw3, raw3, st.floats(0.05, 3.0))
def test_cone_matrix_equals_the_constraint_value(q, c, y, theta):
    q, c, y = unit(q), unit(c), unit(y)
    At = qcac.attitude_cone_matrix(c, y, theta)
    assert abs(q @ At @ q - (qt.rotate(q, c) @ y - np.cos(theta))) < 1e-12
    np.testing.assert_allclose(np.linalg.eigvalsh(At), np.array([-1, -1, 1, 1]) -
                               np.cos(theta), atol=1e-10)


def test_thesis_printed_cone_matrix_is_wrong_in_our_convention():
    rng = np.random.default_rng(3)
    c, y, theta = unit(rng.normal(size=3)), unit(rng.normal(size=3)), 0.5
    printed = qcac.attitude_cone_matrix(c, y, theta)
    printed[:3, 3] = printed[3, :3] = -np.cross(c, y)  # the thesis's b
    printed[3, 3] = c @ y  # the thesis's d, without "- cos(theta)"
    q = unit(rng.normal(size=4))
    assert abs(q @ printed @ q - (qt.rotate(q, c) @ y - np.cos(theta))) > 1e-3


@settings(max_examples=60)
@given(raw, raw3, raw3, st.floats(0.05, 3.0), st.floats(0.0, 0.3), st.floats(0.01, 1.0))
def test_lmi_and_soc_forms_agree_and_imply_the_cone(q, c, y, theta, grow, mu_margin):
    q0, c, y = unit(q), unit(c), unit(y)
    q = q0 * (1 + grow)  # |q| >= 1, as the unnormalised Euler step
    At = qcac.attitude_cone_matrix(c, y, theta)
    mu = qcac.attitude_cone_shift(theta, mu_margin)
    lmi, soc = qcac.attitude_cone_lmi_holds(q, At, mu), qcac.attitude_cone_soc_holds(q, At, mu)
    value = q @ (mu * np.eye(4) + At) @ q - mu
    if abs(value) > 1e-7:
        assert lmi == soc == (value <= 0)
    if soc and value < -1e-9:
        assert qt.rotate(q0, c) @ y - np.cos(theta) <= 1e-9  # the normalised q is safe


# -- 4.4.3: obstacle vectors -----------------------------------------------------------
def test_ray_sphere_entry_closed_forms():
    centre = np.array([0.0, 0.0, -3.0])
    y = cones.ray_sphere_entry(np.zeros(3), [0, 0, -1], centre, 1.0)
    np.testing.assert_allclose(y, [0, 0, 1])  # enters at the top, facing the source
    assert cones.ray_sphere_entry(np.zeros(3), [0, 0, 1], centre, 1.0) is None  # behind
    assert cones.ray_sphere_entry(np.zeros(3), [1, 0, -1.5], centre, 1.0) is None  # misses
    # grazing ray at impact parameter b enters at asin(b / r) from the top
    b = 0.6
    d = unit([b, 0, -np.sqrt(9 - b * b)])
    y = cones.ray_sphere_entry(np.zeros(3), d, centre, 1.0)
    assert abs(np.linalg.norm(y) - 1) < 1e-12
    assert np.all(np.abs(np.cross(np.zeros(3) - centre - y, d)) < 1) and y[2] > 0


# -- 4.4.1: the consensus SDP -----------------------------------------------------------
Q0_451 = qt.normalize(np.array([[0.6882, 0.0340, 0.5727, 0.4441],
                                [0.7146, -0.3404, -0.3689, -0.4872],
                                [0.3149, -0.4823, -0.6478, 0.4986],
                                [-0.5384, -0.3602, 0.2889, 0.7049]]))


def _run_consensus(L, q0, mode, mean, steps=250):
    law = ac.ConsensusLaw(L, np.zeros(len(q0)), np.zeros_like(q0), 1.0, mean)
    p = q0.copy()
    for _ in range(steps):
        y = law.drive(p)
        lam, _ = ac.synthesise(p, law, 1.0, mode)
        for i in range(len(p)):
            ev = np.linalg.eigvalsh(lam[i])
            assert ev.min() > -1e-7 and ev.max() < 1 + 1e-7  # 0 <= Λ^i <= I
            if mode == "norm_constraint":
                assert abs(p[i] @ lam[i] @ y[i]) < 1e-7  # (4.4.2)
        p, _ = ac.step(p, law, 0.1, 1.0, mode)
    return p


@pytest.mark.parametrize("topology,mode", [("complete", "normalize"),
                                           ("complete", "norm_constraint"),
                                           ("cycle", "normalize"), ("path", "norm_constraint")])
def test_consensus_sdp_reaches_the_normalised_mean_on_connected_graphs(mode, topology):
    n = 4
    A = {"complete": np.ones((n, n)) - np.eye(n),
         "cycle": np.roll(np.eye(n), 1, 1) + np.roll(np.eye(n), -1, 1),
         "path": np.diag(np.ones(n - 1), 1) + np.diag(np.ones(n - 1), -1)}[topology]
    L = np.diag(A.sum(1)) - A
    mean = qt.arithmetic_mean(Q0_451)
    p = _run_consensus(L, Q0_451, mode, mean, steps=100 if topology == "complete" else 260)
    assert ac.consensus_error(p) < 1e-3
    # renormalising keeps the mean's direction to first order in the step only
    tol = 2e-3 if mode == "norm_constraint" else 6e-3
    for row in p:
        assert qt.angle_between(row, mean) < tol


def test_leader_follower_consensus_goes_to_the_leader_goal():
    text = (PROBLEMS / "att_4_5_1_rendezvous.toml").read_text()
    text = text.replace('topology = "complete"', 'edges = [[1, 0], [2, 1], [3, 2]]')
    text = text.replace('protocol = "rendezvous"', 'protocol = "leader_follower"')
    text = text.replace('q0 = [0.6882, 0.0340, 0.5727, 0.4441]',
                        'q0 = [0.6882, 0.0340, 0.5727, 0.4441]\ngoal = [0, 0, 0.6, 0.8]')
    import tomllib

    p = parse_data(tomllib.loads(text), "lf.toml")
    law, p0 = ac.law_for(p)
    x = p0
    for _ in range(400):
        x, _ = ac.step(x, law, 0.2, 0.5, "normalize")
    for row in x:
        assert qt.angle_between(row, [0, 0, 0.6, 0.8]) < 1e-3


# -- 4.4.4: one Q-CAC program ------------------------------------------------------------
@pytest.mark.parametrize("form", ["soc", "lmi"])
def test_qcac_program_obeys_dynamics_bounds_and_cone(form):
    J = np.array([1.2, 1.0, 0.8])
    q1, w = qt.normalize(np.array([0.1, 0.2, 0.0, 1.0])), np.array([0.02, -0.05, 0.03])
    goal = qt.from_axis_angle([0, 0, 1], 2.0)
    cam = np.array([1.0, 0.0, 0.0])
    # an obstacle just ahead of the camera's path towards the goal's camera direction
    obstacle = unit(qt.rotate(q1, cam) + 0.3 * qt.rotate(goal, cam))
    cone = aq.Cone(camera=cam, obstacle=obstacle, angle=np.radians(10))
    prog = aq.program(J, q1, w, goal, [cone], 0.2, 0.1, 0.1, 0.05, form)
    sol, z = aq.solve(prog)
    assert sol.status.ok
    F, y = dyn.dynamics_constraint(J, q1, w, 0.2)
    np.testing.assert_allclose(F @ np.concatenate([z["tau"], z["w"], z["q"]]), y, atol=1e-7)
    assert np.abs(z["w"]).max() <= 0.1 + 1e-7 and np.abs(z["tau"]).max() <= 0.1 + 1e-7
    assert qt.rotate(qt.normalize(z["q"]), cam) @ obstacle <= np.cos(cone.angle) + 1e-7
    if form == "lmi":
        _, z_soc = aq.solve(aq.program(J, q1, w, goal, [cone], 0.2, 0.1, 0.1, 0.05, "soc"))
        np.testing.assert_allclose(z["q"], z_soc["q"], atol=1e-5)


# -- experiments 4.5.1-4.5.6 under both methods -------------------------------------------
@functools.cache
def solved(name: str, method: str) -> Result:
    return trajopt.solve(PROBLEMS / f"{name}.toml", method)


METHODS = ["relax", "nlp"]
CONE_EXPERIMENTS = ["att_4_5_2_avoid_same_frame", "att_4_5_4_dynamic_avoidance",
                    "att_4_5_5_consensus_plumes", "att_4_5_6_formation_plumes"]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name,key", [("att_4_5_1_rendezvous", "4.5.1_attitude_rendezvous"),
                                      ("att_4_5_5_consensus_plumes",
                                       "4.5.5_consensus_with_plume_avoidance")])
def test_rendezvous_ends_at_the_thesis_final(name, key, method):
    r = solved(name, method)
    assert r.summary["status"] == "reached", r.summary
    published = np.array(thesis(key)["published_final"])
    for q in r.q[-1]:
        assert np.abs(qt.canonical(q) * np.sign(published[3]) - published).max() < 0.01
    assert np.abs(np.linalg.norm(r.q, axis=-1) - 1).max() < 1e-9


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["att_4_5_3_formation_same_frame",
                                  "att_4_5_6_formation_plumes"])
def test_formations_are_30_degrees_apart_about_z(name, method):
    r = solved(name, method)
    assert r.summary["status"] == "reached", r.summary
    q = r.q[-1]
    for i in range(len(q) - 1):
        axis, angle = qt.to_axis_angle(qt.multiply(q[i + 1], qt.conjugate(q[i])))
        assert abs(np.degrees(angle) - 30) < 1.0
        assert abs(abs(axis[2]) - 1) < 1e-3
        # the cameras share a latitude (figure 4.9)
        assert abs(qt.camera_vector(q[i])[2] - qt.camera_vector(q[i + 1])[2]) < 0.02


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", CONE_EXPERIMENTS)
def test_no_cone_is_violated(name, method):
    r = solved(name, method)
    s = r.summary
    assert s["status"] in ("reached", "stalled"), s
    assert s["min_cone_margin_deg"] is not None and s["min_cone_margin_deg"] >= 0
    assert s["max_rate"] <= r.problem.rate_limits.max() * (1 + 1e-6) + 1e-9


@pytest.mark.parametrize("method", METHODS)
def test_4_5_4_cones_beat_the_desired_attitude(method):
    r = solved("att_4_5_4_dynamic_avoidance", method)
    goals = r.problem.goals
    if method == "relax":  # decentralised: SC1 ignores SC2 (the joint NLP may not)
        assert qt.angle_between(r.q[-1, 0], goals[0]) < np.radians(2)  # SC1 gets there
    assert qt.angle_between(r.q[-1, 1], goals[1]) > np.radians(5)  # SC2 is held off
    assert r.summary["status"] == "stalled"


@pytest.mark.parametrize("method", METHODS)
def test_4_5_2_settles_about_60_degrees_apart(method):
    r = solved("att_4_5_2_avoid_same_frame", method)
    sep = np.degrees(qt.angle_between(r.q[-1, 0], r.q[-1, 1]))
    assert 60 - 1e-6 <= sep < 64


def test_norm_constraint_mode_also_reaches_the_mean():
    r = trajopt.solve(PROBLEMS / "att_4_5_1_rendezvous.toml", "relax", mode="norm_constraint",
                      cone_form="lmi")
    assert r.summary["status"] == "reached"
    assert r.summary["goal_error_max"] < np.radians(0.25)


def test_sign_aware_default_ignores_a_flipped_start():
    p = load(PROBLEMS / "att_4_5_1_rendezvous.toml")
    import dataclasses

    sa = dataclasses.replace(p, average="sign_aware")
    flipped = list(sa.spacecraft)
    flipped[1] = dataclasses.replace(flipped[1], q0=-flipped[1].q0)
    sb = dataclasses.replace(sa, spacecraft=tuple(flipped))
    ta, tb = sa.targets(), sb.targets()
    assert all(qt.angle_between(a, b) < 1e-12 for a, b in zip(ta, tb, strict=True))
    thesis = p.targets()  # the arithmetic mean is fooled by the flip
    fooled = dataclasses.replace(p, spacecraft=tuple(flipped)).targets()
    assert qt.angle_between(thesis[0], fooled[0]) > 0.1


# -- metrics and loader ------------------------------------------------------------------
def test_metrics_report_a_violation_as_collided():
    p = load(PROBLEMS / "att_4_5_5_consensus_plumes.toml")
    # point SC2's camera straight at SC1's plume: SC1's thruster fires along +x at SC2
    q = p.q0.copy()
    q[0] = qt.from_axis_angle([0, 0, 1], np.pi)  # SC1 thruster (-x body) -> +x inertial
    q[1] = qt.from_axis_angle([0, 0, 1], np.pi)  # SC2 camera (+x body) -> -x, at SC1
    r = Result(problem=p, method="test", outcome=Outcome.CONVERGED, t=np.zeros(1),
               q=q[None])
    s = evaluate(r)
    assert s["min_cone_margin_deg"] == pytest.approx(-30.0, abs=1e-6)
    assert s["status"] == "collided"


@pytest.mark.parametrize("edit,field", [
    (("q0 = [0.6882, 0.0340, 0.5727, 0.4441]", "q0 = [0.6882, 0.0340, 0.5727, 0.9]"), "q0"),
    (('protocol = "rendezvous"', 'protocol = "formation"'), "protocol"),
    (('average = "arithmetic"', 'average = "arithmetic"\nbogus = 1'), "bogus"),
    (('protocol = "rendezvous"', 'protocol = "leaderless"'), "goal"),
    # no rigid body has J3 > J1 + J2 (the triangle inequality of principal moments)
    (("inertia = [1.2, 1.0, 0.8]", "inertia = [3.0, 1.0, 0.8]"), "inertia"),
    (("inertia = [1.2, 1.0, 0.8]", "inertia = [1.0, 1.0, -1.0]"), "inertia"),
])
def test_bad_files_raise_problem_errors_naming_the_field(edit, field):
    import tomllib

    text = (PROBLEMS / "att_4_5_1_rendezvous.toml").read_text().replace(*edit)
    with pytest.raises(ProblemError) as e:
        parse_data(tomllib.loads(text), "bad.toml")
    assert field in str(e.value)


@pytest.mark.parametrize("inertia", [[1.0, 1.0, 2.0], [0.8, 1.0, 1.2], [1e-3, 1e-3, 1e-3]])
def test_a_flat_plate_and_any_rigid_body_inertia_loads(inertia):
    """The rigid-body test admits its edge: J3 = J1 + J2 (a flat plate) loads."""
    import tomllib

    text = (PROBLEMS / "att_4_5_1_rendezvous.toml").read_text().replace(
        "inertia = [1.2, 1.0, 0.8]", f"inertia = {inertia}")
    p = parse_data(tomllib.loads(text), "plate.toml")
    np.testing.assert_allclose(p.inertias[0], inertia)


def test_every_attitude_problem_loads_with_scalar_last_unit_quaternions():
    for f in sorted(PROBLEMS.glob("att_*.toml")):
        p = load(f)
        assert p.family == "attitudes" and p.q0.shape == (p.n, 4)
        np.testing.assert_allclose(np.linalg.norm(p.q0, axis=1), 1, atol=1e-12)
    p = load(PROBLEMS / "att_4_5_3_formation_same_frame.toml")  # printed scalar-first
    np.testing.assert_allclose(p.offsets[1], qt.normalize([0, 0, 0.2588, 0.9659]))
    np.testing.assert_allclose(p.q0[0], qt.normalize([0.6882, 0.0340, 0.5727, 0.4441]))
