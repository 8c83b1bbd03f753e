"""Issue 17: generated attitude teams, the judge's own cone geometry, load-time cone checks,
relax's continuous plume cones and fallback chain, the NLP's refusal of cone-crossing plans.

Seeds used here are below 100 (the benchmark reports seeds from 1000)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.families.attitudes.teams import random_attitudes, ring_positions, team_cones
from trajopt.formulations import attitudes_cones as planner
from trajopt.formulations import attitudes_plumes as pl
from trajopt.io.loader import parse_data
from trajopt.maths import keep_out as judge
from trajopt.maths import quaternion as qt
from trajopt.planners import attitudes_nlp
from trajopt.planners import attitudes_relax as relax


def ring(n: int, keep: float = 45.0, seed: int = 0, **extra):
    return parse_data({"family": "attitudes", "name": f"ring{n}",
                       "generate": {"kind": "ring_team", "n": n, "keep_out": keep,
                                    "seed": seed, **extra}}, "ring.toml")


def general(rng: np.random.Generator, n: int):
    """A random non-ring team: random positions, 1-2 cameras, 1-2 thrusters, an inertial
    keep-out and a camera-camera constraint (every cone kind the judge knows)."""
    sc = []
    for i in range(n):
        cams = [list(qt.normalize(rng.normal(size=3))) for _ in range(rng.integers(1, 3))]
        thr = [{"direction": list(qt.normalize(rng.normal(size=3))),
                "keep_out": float(rng.uniform(10, 60))} for _ in range(rng.integers(1, 3))]
        sc.append({"name": f"A{i}", "q0": [0, 0, 0, 1], "cameras": cams, "thrusters": thr,
                   "position": list(rng.uniform(-3, 3, size=3)),
                   "sphere_radius": float(rng.uniform(0.5, 1.5))})
    sc[0]["avoid_cameras"] = [{"spacecraft": "A1", "angle": 20.0}]
    sc[1]["avoid_attitudes"] = [{"spacecraft": "A0", "angle": 30.0}]
    for _ in range(200):  # starts the loader accepts (outside every cone)
        for s, q in zip(sc, random_attitudes(rng, n), strict=True):
            s["q0"] = list(q)
        try:
            return parse_data({"family": "attitudes", "spacecraft": sc,
                               "keep_out": [{"vector": [0, 0, 1], "angle": 15.0}],
                               "graph": {"topology": "complete"}})
        except ProblemError:
            continue
    raise AssertionError("no admissible start drawn")


# -- item 2: planner and judge agree, from independent code -----------------------------
@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 6))
def test_judge_and_planner_cones_agree_on_random_configurations(seed, n):
    rng = np.random.default_rng(seed)
    p = general(rng, n)
    q = random_attitudes(rng, n)[None].repeat(8, axis=0)
    q[1:] = [random_attitudes(rng, n) for _ in range(7)]
    a = planner.geometry(p).margins(q)
    b = judge.margins(judge.cones_of(p), q)
    assert a.shape == b.shape
    np.testing.assert_array_equal(np.isinf(a), np.isinf(b))
    np.testing.assert_allclose(a[np.isfinite(a)], b[np.isfinite(b)], atol=1e-9)



@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 5))
def test_the_planners_motion_check_agrees_with_the_judges(seed, n):
    """The NLP certifies its plan between knots with the planners' own slerp check
    (formulations.attitudes_cones.min_margin_on_motion), never the judge's: on random
    motions both find the same smallest margin (to the sub-step's resolution) and, where
    the smallest is clear of the others, the same cone."""
    rng = np.random.default_rng(seed)
    p = general(rng, n)
    q = np.stack([random_attitudes(rng, n) for _ in range(4)])
    got, where = planner.min_margin_on_motion(p, q)
    ref, ref_where = judge.min_margin_on_motion(judge.cones_of(p), q)
    if not np.isfinite(ref):
        assert not np.isfinite(got)
        return
    # both sample the motion at most 0.2 deg apart: a margin changes by at most that much
    assert got == pytest.approx(ref, abs=np.radians(0.2) + 1e-9)
    if where != ref_where:  # a near tie: the planner's cone is as close on the judge's motion
        per_cone = judge.margins(judge.cones_of(p), judge.slerp_frames(q)).min(axis=0)
        assert per_cone[where] == pytest.approx(ref, abs=np.radians(0.2) + 1e-9)


def test_judge_plume_closed_forms():
    # j at the origin, i at 3 m along x, radius 1; camera of i along body x
    c = judge.Cones(kind=np.array([0]), i=np.array([1]), j=np.array([0]),
                    camera=np.array([[1.0, 0, 0]]), source=np.array([[1.0, 0, 0]]),
                    origin=np.zeros((1, 3)), centre=np.array([[3.0, 0, 0]]),
                    radius=np.array([1.0]), angle=np.array([np.radians(30)]))
    ident = np.array([0, 0, 0, 1.0])
    face = qt.from_axis_angle([0, 0, 1], np.pi)  # i's camera looks back at j
    # head-on plume: the obstacle vector is -x, the camera +x: 180 deg - 30 deg
    assert judge.margins(c, np.array([ident, ident]))[0] == pytest.approx(np.radians(150))
    assert judge.margins(c, np.array([ident, face]))[0] == pytest.approx(np.radians(-30))
    # a plume turned 90 deg misses; turned 180 deg the sphere is behind: inactive
    for turn in (np.pi / 2, np.pi):
        qj = qt.from_axis_angle([0, 0, 1], turn)
        assert np.isinf(judge.margins(c, np.array([qj, face]))[0])
    # a ray at impact parameter b enters at acos(b / r) from the grazing point: the
    # camera pointing at j (-x) is asin(b / r) from the entry point
    b = 0.6
    qj = qt.from_axis_angle([0, 0, 1], np.arcsin(b / 3))
    got = judge.margins(c, np.array([qj, face]))[0] + np.radians(30)
    assert got == pytest.approx(np.arcsin(b) - np.arcsin(b / 3), abs=1e-9) or \
        got == pytest.approx(np.arcsin(b) + np.arcsin(b / 3), abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.01, 0.5))
def test_slerp_frames_bound_the_rotation_per_substep(seed, step):
    rng = np.random.default_rng(seed)
    q = np.array([random_attitudes(rng, 3) for _ in range(4)])
    f = judge.slerp_frames(q, step)
    turn = 2 * np.arccos(np.clip(np.abs(np.einsum("kia,kia->ki", f[:-1], f[1:])), 0, 1))
    assert turn.max() <= step + 1e-9
    # every sample is one of the frames (same attitude, either sign)
    for k in range(len(q)):
        d = np.abs(np.einsum("fia,ia->fi", f, q[k])).min(axis=1)
        assert d.max() > 1 - 1e-12


def test_judge_sees_a_cone_crossed_between_samples():
    # an inertial keep-out straight between two samples 40 deg apart either side of it
    c = judge.Cones(kind=np.array([2]), i=np.array([0]), j=np.array([0]),
                    camera=np.array([[1.0, 0, 0]]), source=np.array([[1.0, 0, 0]]),
                    origin=np.zeros((1, 3)), centre=np.zeros((1, 3)), radius=np.ones(1),
                    angle=np.array([np.radians(10)]))
    a, b = qt.from_axis_angle([0, 0, 1], -np.radians(20)), qt.from_axis_angle(
        [0, 0, 1], np.radians(20))
    samples = np.array([[a], [b]])
    assert judge.margins(c, samples).min() == pytest.approx(np.radians(10))
    best, k = judge.min_margin_on_motion(c, samples)
    assert best == pytest.approx(-np.radians(10), abs=np.radians(0.2)) and k == 0


# -- the generator ----------------------------------------------------------------------
def test_ring_team_is_deterministic_admissible_and_recorded():
    a, b, c = ring(6, seed=3), ring(6, seed=3), ring(6, seed=4)
    np.testing.assert_array_equal(a.q0, b.q0)
    assert np.abs(a.q0 - c.q0).max() > 1e-3
    np.testing.assert_allclose(a.positions, ring_positions(6, 3.0))
    assert "ring_team" in a.description and "seed = 3" in a.description
    assert a.protocol == "rendezvous" and a.average == "sign_aware"
    cones = team_cones(a.positions, 1.0, np.radians(45))
    assert len(a.cones) == len(cones) == 30
    m = judge.margins(cones, np.stack([a.q0, a.targets()]))
    assert m.min() >= np.radians(5) - 1e-9  # the default clearance, start and target
    assert a.rate_limits[0] == pytest.approx(np.radians(6)) and a.torque_limits[0] == 0.1


def test_ring_team_units_follow_the_file():
    p = parse_data({"family": "attitudes", "units": {"angle": "rad", "length": "cm"},
                    "generate": {"kind": "ring_team", "n": 4, "keep_out": 0.5,
                                 "ring_radius": 400, "seed": 1}})
    assert p.cones[0].angle == pytest.approx(0.5)
    assert np.linalg.norm(p.positions[0]) == pytest.approx(4.0)


@pytest.mark.parametrize("gen,field", [({"n": 20, "ring_radius": 2.0}, "ring_radius"),
                                       ({"n": 4, "keep_out": 95}, "keep_out"),
                                       ({"n": 1}, "n"), ({"n": 4, "bogus": 1}, "bogus")])
def test_ring_team_rejects_bad_parameters(gen, field):
    with pytest.raises(ProblemError) as e:
        parse_data({"family": "attitudes", "generate": {"kind": "ring_team", **gen}},
                   "team.toml")
    assert "team.toml" in str(e.value) and field in str(e.value)


# -- item 4: check rejects starts inside cones ------------------------------------------
def _two(q1, goal=None, keep=None):
    sc = [{"name": "A", "q0": [0, 0, 0, 1], "position": [0, 0, 0], "cameras": [[1, 0, 0]],
           "thrusters": [{"direction": [1, 0, 0], "keep_out": 30}]},
          {"name": "B", "q0": list(q1), "position": [3, 0, 0], "cameras": [[1, 0, 0]],
           "thrusters": [{"direction": [-1, 0, 0], "keep_out": 30}]}]
    if goal is not None:
        sc[0]["goal"] = goal
        sc[1]["goal"] = [0, 0, 0, 1]
    doc = {"family": "attitudes", "spacecraft": sc, "graph": {"topology": "complete"}}
    if keep:
        doc["keep_out"] = keep
        doc["consensus"] = {"protocol": "independent"}
    return parse_data(doc, "two.toml")


def test_check_rejects_a_start_inside_a_plume_cone():
    face = qt.from_axis_angle([0, 0, 1], np.pi + np.radians(10))  # B looks at A's plume
    with pytest.raises(ProblemError) as e:
        _two(face)
    msg = str(e.value)
    assert "two.toml" in msg and "spacecraft[1].q0" in msg and "plume" in msg
    assert "20 deg inside" in msg
    _two(qt.from_axis_angle([0, 0, 1], np.pi + np.radians(31)))  # just outside: accepted


def test_check_rejects_a_goal_inside_an_inertial_keep_out():
    keep = [{"vector": [0, 1, 0], "angle": 20}]
    goal = list(qt.from_axis_angle([0, 0, 1], np.radians(80)))  # camera 10 deg from +y
    with pytest.raises(ProblemError) as e:
        _two(qt.from_axis_angle([0, 0, 1], np.radians(90) + np.pi), goal, keep)
    assert "spacecraft[0].goal" in str(e.value) and "never be reached" in str(e.value)


def test_the_thesis_files_still_load():
    for name in ("att_4_5_4_dynamic_avoidance", "att_4_5_5_consensus_plumes"):
        trajopt.load(name)  # 4.5.4's goal lies in a plume on purpose: not rejected


# -- item 1: continuous plume cones, the owner's bounds, braking --------------------------
@settings(max_examples=40, deadline=None)
@given(st.floats(0.2, 4.0), st.floats(-1.0, 1.0), st.floats(1.05, 2.0))
def test_extended_obstacle_is_continuous_at_grazing_and_the_entry_inside(dist, side, zone):
    origin, centre, r = np.zeros(3), np.array([dist + 1.5, 0, 0]), 1.0
    graze = np.arcsin(r / np.linalg.norm(centre))
    for a in (graze * (1 - 1e-7), graze * (1 + 1e-7)):
        d = np.array([np.cos(a), np.sin(a) * side, np.sin(a) * np.sqrt(1 - side ** 2)])
        y, wt = pl.extended_obstacle(origin, centre, r, d, zone)
        assert abs(np.linalg.norm(y) - 1) < 1e-9
        ref = planner.ray_sphere_entry(origin, d, centre, r) if a < graze else None
        if ref is not None:
            np.testing.assert_allclose(y, ref, atol=1e-9)
            assert wt == 1.0
        else:
            assert wt == pytest.approx(1.0, abs=1e-5)
    # the two sides meet at the tangent point
    d1 = np.array([np.cos(graze * (1 - 1e-9)), np.sin(graze * (1 - 1e-9)), 0])
    d2 = np.array([np.cos(graze * (1 + 1e-9)), np.sin(graze * (1 + 1e-9)), 0])
    y1, _ = pl.extended_obstacle(origin, centre, r, d1, zone)
    y2, _ = pl.extended_obstacle(origin, centre, r, d2, zone)
    assert np.linalg.norm(y1 - y2) < 1e-3


def test_plume_field_equals_the_plain_functions():
    p = ring(6, seed=3)
    f = pl.PlumeField(p)
    rng = np.random.default_rng(0)
    seen = 0
    for _ in range(60):
        q = random_attitudes(rng, 6)
        f.update(q, 1.5)
        for i in range(6):
            a, b = pl.camera_cones(p, q, i, 1.5), f.camera_cones(i)
            assert [c for c, *_ in a] == [c for c, *_ in b]
            for x, y in zip(a, b, strict=True):
                np.testing.assert_allclose(x[1], y[1], atol=1e-12)
            extra = rng.uniform(0, 0.05, 6)
            a = pl.thruster_bounds(p, q, i, 1.5, extra, 0.01)
            b = f.thruster_bounds(i, extra, 0.01)
            assert [c for c, *_ in a] == [c for c, *_ in b]
            for x, y in zip(a, b, strict=True):
                np.testing.assert_allclose(x[1], y[1], atol=1e-7)
                assert x[2] == pytest.approx(y[2], abs=1e-7)
            seen += len(a)
    assert seen > 20


def test_owner_bound_forbids_turning_the_plume_onto_the_camera():
    # j at the origin fires along +x towards i (3 m away, camera looking back at j):
    # the bound must exclude the head-on direction and allow turning away
    origin, centre = np.zeros(3), np.array([3.0, 0, 0])
    cam = np.array([-1.0, 0, 0])
    d0 = qt.normalize(np.array([np.cos(0.3), np.sin(0.3), 0]))  # enters near the rim
    v, cphi = pl.thruster_bound(origin, centre, 1.0, d0, cam, np.radians(30), 1.5, 0.0)
    head_on = np.array([1.0, 0, 0])
    away = qt.normalize(np.array([np.cos(0.6), np.sin(0.6), 0]))
    assert head_on @ v > cphi and away @ v <= cphi and d0 @ v <= cphi + 1e-12


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3), st.floats(0.05, 0.5))
def test_braking_torque_respects_the_bound_and_slows(w, torque):
    J, w = np.array([1.2, 1.0, 0.8]), np.array(w)
    tau = relax._brake(J, w, 0.2, torque)
    assert np.abs(tau).max() <= torque + 1e-12
    from trajopt.models import dynamics as dyn
    assert np.linalg.norm(dyn.step_rate(J, w, tau, 0.2)) <= np.linalg.norm(w) + 1e-12


@pytest.mark.parametrize("seed", [1, 2])
def test_relax_on_random_teams_never_enters_a_cone(seed):
    p = ring(4, 45, seed)
    r = trajopt.solve(p, "relax")
    s = r.summary
    assert s["status"] in ("reached", "stalled", "infeasible"), s["message"]
    if s["status"] == "infeasible":
        assert "no admissible manoeuvre" in s["message"]
    assert s["min_cone_margin_deg"] is None or s["min_cone_margin_deg"] >= -1e-6
    assert set(r.stats["fallback_steps"]) == {*relax.FALLBACKS, "brake"}
    assert sum(r.stats["fallback_steps"].values()) == r.stats["steps"] * p.n or \
        s["status"] == "infeasible"


# -- item 3: the NLP never returns a cone-crossing plan as converged ------------------------
def _through_keep_out():
    # one spacecraft turns 60 deg about z; an inertial keep-out sits on its way
    goal = qt.from_axis_angle([0, 0, 1], np.radians(60))
    return parse_data({"family": "attitudes", "spacecraft": [
        {"name": "A", "q0": [0, 0, 0, 1], "goal": list(goal), "cameras": [[1, 0, 0]]}],
        "keep_out": [{"vector": [np.cos(np.radians(30)), np.sin(np.radians(30)), 0],
                      "angle": 8}],
        "team": {"max_rate": 6, "max_torque": 0.1, "inertia": [1.2, 1, 0.8]},
        "consensus": {"protocol": "independent", "dt": 0.2, "max_steps": 300}})


def test_nlp_refuses_a_plan_through_a_cone(monkeypatch):
    from trajopt.formulations import attitudes_nlp as fn
    p = _through_keep_out()
    monkeypatch.setattr(fn, "active_pairs", lambda *a, **k: set())  # knots see no cone
    r = trajopt.solve(p, "nlp", knots=12, outer_iterations=1, guess="slerp")
    assert r.summary["status"] in ("error", "infeasible")
    assert "cone" in r.summary["message"] or "Ipopt" in r.summary["message"]
    r2 = trajopt.solve(p, "nlp", knots=12, outer_iterations=4, guess="slerp")
    if r2.summary["status"] == "reached":
        assert r2.summary["min_cone_margin_deg"] >= -1e-4


def _sweep_onto_the_rim():
    """The issue's failure in miniature: j (3 m along x) turns its plume from +y to -x
    (towards i), entering i's sphere at the grazing point where i's camera looks."""
    rim = np.arccos(1 / 3)  # the tangent point seen from i, from +x
    qi = qt.from_axis_angle([0, 0, 1], rim)
    qj = qt.from_axis_angle([0, 0, 1], -np.pi / 2)
    sc = [{"name": "I", "q0": list(qi), "goal": list(qi), "position": [0, 0, 0],
           "thrusters": [{"direction": [-1, 0, 0], "keep_out": 45}]},
          {"name": "J", "q0": list(qj), "goal": [0, 0, 0, 1], "position": [3, 0, 0],
           "thrusters": [{"direction": [-1, 0, 0], "keep_out": 45}]}]
    return parse_data({"family": "attitudes", "spacecraft": sc,
                       "team": {"cameras": [[1, 0, 0]], "max_rate": 6, "max_torque": 0.1,
                                "inertia": [1.2, 1.0, 0.8]},
                       "consensus": {"protocol": "independent", "dt": 0.2,
                                     "max_steps": 250, "goal_tolerance": 0.5}})


def test_a_cone_that_appears_on_the_camera_is_what_the_owner_prevents():
    p = _sweep_onto_the_rim()
    # the thesis's switch-on cones, camera side only: the cone appears around the camera
    old = trajopt.solve(p, "relax", plume_zone=0.0, plume_sharing="off", backup=False)
    assert old.summary["status"] in ("infeasible", "collided")
    # ... unless the backup check holds the team: braking from every committed state
    # stays clear, so even the switch-on cones are never entered
    held = trajopt.solve(p, "relax", plume_zone=0.0, plume_sharing="off")
    assert held.summary["status"] in ("reached", "stalled"), held.summary["message"]
    assert held.summary["min_cone_margin_deg"] is None or \
        held.summary["min_cone_margin_deg"] >= 0.0
    assert held.stats["commit_rescues"] > 0
    # ramped cones and the owner's duty: nobody enters a cone
    new = trajopt.solve(p, "relax", plume_sharing="on")
    assert new.summary["status"] in ("reached", "stalled"), new.summary["message"]
    assert new.summary["min_cone_margin_deg"] is None or \
        new.summary["min_cone_margin_deg"] >= -1e-6


# --- issue 11: the NLP stays safe between its knots -----------------------------------

def _past_a_keep_out(az: float = 60.0):
    """Three spacecraft (the docs' team block); A turns 120 deg about z past a 25 deg
    inertial keep-out at azimuth ``az``, B and C hold."""
    goal = qt.from_axis_angle([0, 0, 1], np.radians(120))
    v = np.array([np.cos(np.radians(az)), np.sin(np.radians(az)), 0.3])
    sc = [{"name": "A", "q0": [0, 0, 0, 1], "goal": list(goal), "position": [0, 0, 0]},
          {"name": "B", "q0": [0, 0, 0, 1], "goal": [0, 0, 0, 1], "position": [0, 0, 5]},
          {"name": "C", "q0": list(goal), "goal": list(goal), "position": [0, 0, -5]}]
    return parse_data({"family": "attitudes", "spacecraft": sc,
                       "keep_out": [{"vector": list(v / np.linalg.norm(v)), "angle": 25}],
                       "team": {"cameras": [[1, 0, 0]], "max_rate": 6, "max_torque": 0.1,
                                "inertia": [1.2, 1.0, 0.8]},
                       "consensus": {"protocol": "independent", "dt": 0.2,
                                     "max_steps": 400}})


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.05, 3.0))
def test_knot_margin_bounds_the_sweep_between_knots(seed, h):
    """Every point of a segment of the NLP's kinematics (slerp about w_k) has its body
    vector within (h/2)|w_k x v| of one end: the bound the knot margin rests on."""
    rng = np.random.default_rng(seed)
    q0 = qt.normalize(rng.normal(size=4))
    w = rng.uniform(-1, 1, size=3) * np.radians(rng.uniform(0.1, 30))
    q1 = qt.normalize(qt.multiply(q0, np.r_[h / 2 * w, 1.0]))
    v = qt.normalize(rng.normal(size=3))
    frames = judge.slerp_frames(np.stack([q0, q1])[:, None], max_step=np.radians(0.05))
    c = np.array([qt.rotate(f[0], v) for f in frames])
    to_ends = np.arccos(np.clip(c @ np.stack([c[0], c[-1]]).T, -1, 1)).min(axis=1)
    assert to_ends.max() <= h / 2 * np.linalg.norm(np.cross(w, v)) + 1e-9


def test_nlp_plans_are_safe_between_knots():
    """Knots alone let the camera clip the cone between knots (the plan is refused as
    error); with the knot margin the first solve is already safe on the dense slerp."""
    for az in (50.0, 70.0):
        p = _past_a_keep_out(az)
        cones = judge.cones_of(p)
        bare = trajopt.solve(p, "nlp", knot_margin=False, margin_deg=0.0,
                             outer_iterations=1, guess="slerp")
        assert judge.margins(cones, bare.q).min() > -1e-5  # the knots are outside
        assert judge.min_margin_on_motion(cones, bare.q)[0] < -np.radians(0.01)
        assert bare.summary["status"] == "error" and "between knots" in bare.summary["message"]
        safe = trajopt.solve(p, "nlp", margin_deg=0.0, outer_iterations=1, guess="slerp")
        assert safe.summary["status"] == "reached", safe.summary["message"]
        dense = judge.min_margin_on_motion(cones, safe.q, max_step=np.radians(0.05))[0]
        assert dense >= 0.0
        assert safe.summary["min_cone_margin_deg"] >= 0.0


def test_a_geometry_subset_is_the_full_geometry_bit_for_bit():
    rng = np.random.default_rng(7)
    for p in (ring(6, 45.0, seed=3), general(rng, 4)):
        geo = planner.geometry(p)
        q = qt.normalize(rng.normal(size=(5, 3, p.n, 4)))
        full = geo.margins(q)
        for i in range(p.n):
            rows = np.flatnonzero(geo.i == i)
            np.testing.assert_array_equal(geo.subset(rows).margins(q), full[..., rows])


def test_relax_checks_the_committed_motion_finer_than_the_judge():
    """A 0.1 deg keep-out crossed between the old 4 check points of a 2 deg turn is seen."""
    v = [np.cos(np.radians(0.25)), np.sin(np.radians(0.25)), 0.0]
    p = parse_data({"family": "attitudes", "spacecraft": [
        {"name": "A", "q0": [0, 0, 0, 1], "goal": [0, 0, 0, 1], "cameras": [[1, 0, 0]]}],
        "keep_out": [{"vector": v, "angle": 0.1}],
        "consensus": {"protocol": "independent"}})
    geo = planner.geometry(p)
    a = np.array([[0, 0, 0, 1.0]])
    b = qt.from_axis_angle([0, 0, 1], np.radians(2.0))[None]
    assert geo.margins(relax._motion(a, b, parts=4)).min() > 0  # the old check: clear
    assert geo.margins(relax._motion(a, b)).min() < 0
    assert judge.min_margin_on_motion(judge.cones_of(p), np.stack([a, b]))[0] < 0


# --- issue 17 item 3: the NLP reaches random teams -------------------------------------

def _plume_g(p, cone, q):
    """The NLP's plume constraint (no margin) at team attitudes ``q`` (n, 4)."""
    import casadi as ca

    from trajopt.formulations import attitudes_nlp as fn
    X = ca.SX.sym("x", 4 * p.n)
    Q = [[X[4 * i:4 * i + 4]] for i in range(p.n)]
    return float(ca.Function("g", [X], [fn.cone_expr(p, cone, Q, 0, 0.0)])(q.ravel()))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_nlp_plume_constraint_is_the_cone_where_the_ray_meets_and_slack_far_off(seed):
    """Where the thruster ray meets the sphere (outside the thin grazing rim, where the
    entry root is made C1) the NLP's plume constraint is the judge's cone exactly (cos of
    the angle to the entry point minus cos of the keep-out); where it misses a sphere
    ``inflate`` (1.5) times larger it holds whatever the camera does (a ray that misses is
    no cone: relax's cone-free plans must be feasible for it)."""
    from trajopt.formulations import attitudes_nlp as fn
    rng = np.random.default_rng(seed)
    p = ring(4, 45, 0)
    inflate = attitudes_nlp.DEFAULTS["inflate"]
    cone = p.cones[int(rng.integers(len(p.cones)))]
    hits = misses = 0
    for q in random_attitudes(rng, 200).reshape(50, 4, 4):
        g = _plume_g(p, cone, q)
        y = planner.obstacle_vector(p, cone, q)
        core = planner.obstacle_vector(p, cone, q, np.sqrt(1 - fn.GRAZE))
        if y is not None and core is not None:  # meets inside the rim: exact
            cam = qt.rotate(q[cone.i], p.spacecraft[cone.i].cameras[cone.camera])
            assert g == pytest.approx(cam @ y - np.cos(cone.angle), abs=1e-6)
            hits += 1
        elif planner.obstacle_vector(p, cone, q, inflate) is None:
            assert g <= 1e-12
            misses += 1
    assert fn.MISS_GAIN * ((inflate**2 - 1) - fn.MISS_BAND) ** 2 >= 2.0  # slack beyond
    assert hits + misses > 0


def test_nlp_entry_root_is_exact_off_grazing_and_once_differentiable_across_it():
    """The ray's half-chord ``sqrt(raw)`` in the NLP: exact for ``raw >= GRAZE r²``, 0 at
    and below ``-GRAZE r²``, continuous with a continuous, bounded slope in between (the
    exact root's slope is unbounded at grazing and its clipped form has a kink at 0: the
    cause of Ipopt's iteration-limit failures on random teams, issue 17)."""
    import casadi as ca

    from trajopt.formulations import attitudes_nlp as fn
    r2 = 2.3**2
    dl = fn.GRAZE * r2
    x = ca.SX.sym("raw")
    e = fn._entry_root(x, r2)
    f = ca.Function("f", [x], [e, ca.gradient(e, x)])
    raw = np.linspace(-3 * dl, 3 * dl, 6001)
    val, slope = (np.array(v).ravel() for v in f(raw[None, :]))
    hi, lo = raw > dl * (1 + 1e-9), raw <= -dl
    np.testing.assert_allclose(val[hi], np.sqrt(raw[hi]), rtol=1e-12)
    np.testing.assert_allclose(slope[hi], 0.5 / np.sqrt(raw[hi]), rtol=1e-9)
    assert np.all(val[lo] == 0) and np.all(slope[lo] == 0)
    step = raw[1] - raw[0]
    assert np.abs(np.diff(val)).max() <= slope.max() * step * (1 + 1e-9)  # continuous
    assert np.abs(np.diff(slope)).max() < 0.01 * slope.max()  # no jump in the slope
    assert slope.max() <= 1.0 / np.sqrt(dl) and np.all(slope >= 0)  # bounded, monotone


def test_guess_from_attitudes_meets_the_dynamics():
    """Rates and torques of the warm start are those the program's kinematics and Euler
    equations need: on a slow smooth motion (no clipping) every equality holds."""
    import casadi as ca

    from trajopt.formulations import attitudes_nlp as fn
    p = ring(3, 30, 1)
    lay = fn.Layout(n=p.n, N=20)
    h = 1.5
    axis = qt.normalize(np.array([0.3, -0.5, 0.8]))
    u = np.r_[0.0, np.linspace(0, 1, lay.N)]  # knot 1 = knot 0: the start is at rest
    s = u**2 * (3 - 2 * u)
    q = np.stack([[qt.multiply(p.q0[i], qt.from_axis_angle(axis, 0.3 * si))
                   for i in range(p.n)] for si in s])
    x = fn.guess_from_attitudes(p, lay, h, q)
    nlp, lbg, ubg = fn.build(p, lay, h, set(), 0.0, fn.Weights())
    g = np.array(ca.Function("g", [nlp["x"]], [nlp["g"]])(x)).ravel()
    rows = lay.n * lay.N * 7
    assert len(g) == rows and np.abs(g).max() < 1e-9
    lbx, ubx = fn.bounds(p, lay)
    assert np.all(x >= lbx - 1e-12) and np.all(x <= ubx + 1e-12)


def test_segment_margins_are_the_motion_check_per_segment():
    rng = np.random.default_rng(7)
    p = ring(5, 30, 2)
    q = np.stack([random_attitudes(rng, p.n) for _ in range(4)])
    seg = planner.segment_margins(p, q)
    assert seg.shape == (3, len(p.cones))
    best, where = planner.min_margin_on_motion(p, q)
    assert seg.min() == best and seg[:, where].min() == best
    for k in range(3):
        assert seg[k].min() == planner.min_margin_on_motion(p, q[k:k + 2])[0]


def test_nlp_admits_a_start_inside_its_conservative_cone_and_fades_the_allowance():
    """Tuning seed 17 (6 at 45 deg): the start lies in the fading slack of a plume whose
    ray misses the sphere (no cone for the judge), so the program's cone was violated at
    knot 1, where ``q_1 = q_0`` from rest: infeasible from every guess. With the start's
    allowance the team at rest at its start meets every knot-1 bound, and the allowance is
    gone after ``START_KNOTS`` knots."""
    import casadi as ca

    from trajopt.formulations import attitudes_nlp as fn
    p = ring(6, 45, 17)
    assert judge.min_margin_on_motion(judge.cones_of(p), np.stack([p.q0, p.q0]))[0] > 0
    lay = fn.Layout(n=p.n, N=10)
    h, margin = 1.5, np.radians(1.0)
    unbanded = fn.unbanded_cones(p, margin)
    allow = fn.start_allowance(p, h, margin, unbanded)
    assert allow and all(v > 0 for v in allow.values())
    pairs = {(c, k) for c in allow for k in range(1, lay.N + 1)}
    x = np.zeros(lay.size)  # at rest at the start: the dynamics hold
    for i in range(p.n):
        x[lay.q[i]] = p.q0[i]
    for allowed, ok in ((allow, True), ({}, False)):
        nlp, lbg, ubg = fn.build(p, lay, h, pairs, margin, fn.Weights(), True, {},
                                 unbanded, allowed)
        g = np.array(ca.Function("g", [nlp["x"]], [nlp["g"]])(x)).ravel()
        dyn = lay.n * lay.N * 7
        assert np.abs(g[:dyn]).max() < 1e-12
        rows = [(c, k) for c, k in sorted(pairs) for _ in fn.knot_sweeps(k, lay.N)]
        knot1 = np.array([k == 1 for _, k in rows])
        assert bool(np.all(g[dyn:][knot1] <= ubg[dyn:][knot1])) == ok
        late = np.array([k > fn.START_KNOTS for _, k in rows])
        assert np.all(ubg[dyn:][late] == 0.0)


@pytest.mark.parametrize("seed", [0, 1, pytest.param(17, marks=pytest.mark.slow)])
def test_nlp_reaches_random_teams_of_six_outside_every_cone(seed):
    """Tuning seeds where the NLP used to end at Ipopt's iteration limit (0, 1; and from
    the relax guess, before the C1 entry root) or infeasible at knot 1 (17, before the
    start's allowance) (issue 17): reached, and the judge's continuous margin is not
    negative."""
    r = trajopt.solve(ring(6, 45, seed), "nlp")
    s = r.summary
    assert s["status"] == "reached", s["message"]
    assert s["min_cone_margin_deg"] is None or s["min_cone_margin_deg"] >= 0.0
    assert r.stats["guess"] in ("slerp", "relax")


def test_nlp_without_rounds_returns_a_plan_through_a_cone_as_error():
    """One round and no cone imposed: Ipopt converges through a plume cone of a random
    team; the planner's own check refuses it."""
    from trajopt.formulations import attitudes_nlp as fn
    p = ring(6, 45, 0)
    import unittest.mock as mock
    with mock.patch.object(fn, "active_pairs", lambda *a, **k: set()):
        r = trajopt.solve(p, "nlp", outer_iterations=1, guess="slerp")
    assert r.summary["status"] == "error", r.summary
    assert "enters the plume cone" in r.summary["message"]
    assert r.summary["min_cone_margin_deg"] < 0.0


@pytest.mark.parametrize("key,value", [("mu_globalization", "filter"),
                                       ("mu_strategy", "probing"), ("guess", "straight")])
def test_nlp_unknown_choice_options_name_the_field_and_the_choices(key, value):
    with pytest.raises(ProblemError) as e:
        trajopt.solve(ring(3, 30, 1), "nlp", **{key: value})
    assert f"method.nlp.{key}" in str(e.value) and "one of:" in str(e.value)


def test_nlp_hands_its_barrier_globalization_to_ipopt_only():
    """The option reaches Ipopt as ``adaptive_mu_globalization`` (prefixed, so another
    NLP backend skips it)."""
    import unittest.mock as mock

    from trajopt.planners import attitudes_nlp as an
    seen = []
    real = an.nlp_backend

    class Spy:
        def __init__(self, backend):
            self.backend = backend

        def build(self, nlp, opts):
            seen.append(dict(opts))
            return self.backend.build(nlp, opts)

    with mock.patch.object(an, "nlp_backend", lambda *a, **k: Spy(real(*a, **k))):
        trajopt.solve(ring(3, 30, 1), "nlp", mu_globalization="never-monotone-mode",
                      outer_iterations=1, max_iter=5)
    assert seen and all(o["ipopt.adaptive_mu_globalization"] == "never-monotone-mode"
                        for o in seen)


def test_relax_check_sees_a_plume_cone_entered_just_after_it_switches_on():
    """A recorded step of relax before the fix (tuning team of 20 at 30 deg, seed 62,
    steps 82 -> 83; tests/data/grazing_entry_ring20_s62.npz): a plume ray first grazes
    the camera owner's sphere between two check points 0.1 deg apart, and its entry
    point swings onto the camera. The plain point check sees it clear; the check with
    the switch located and refined sees the cone entered, as the judge's dense check
    does (about -0.53 deg)."""
    from pathlib import Path

    with np.load(Path(__file__).with_name("data") / "grazing_entry_ring20_s62.npz") as f:
        a, b = f["a"], f["b"]
    p = ring(20, 30, 62)
    geo = planner.geometry(p)
    plain = geo.margins(np.concatenate([a[None], relax._motion(a, b)])).min()
    refined = relax._motion_margins(geo, a, b)
    judged = judge.min_margin_on_motion(judge.cones_of(p), np.stack([a, b]))[0]
    assert plain > 0 and judged < -np.radians(0.4)
    assert refined.min() < -np.radians(0.4)
    assert int(np.argmin(refined)) == int(np.argmin(geo.margins(
        np.concatenate([a[None], relax._motion(a, b, parts=4000)])).min(axis=0)))


def test_relax_refined_check_equals_the_point_check_where_nothing_switches():
    """Where no cone switches on or off along a motion, the refined check is the point
    check, bit for bit; where one does, it is never less strict."""
    rng = np.random.default_rng(5)
    p = ring(6, 45, 3)
    geo = planner.geometry(p)
    switched = 0
    for _ in range(60):
        a = random_attitudes(rng, p.n)
        b = qt.normalize(a + 0.05 * rng.normal(size=a.shape))
        m = geo.margins(np.concatenate([a[None], relax._motion(a, b)]))
        got = relax._motion_margins(geo, a, b)
        flips = (np.isfinite(m[1:]) != np.isfinite(m[:-1])).any(axis=0)
        np.testing.assert_array_equal(got[~flips], m.min(axis=0)[~flips])
        assert np.all(got <= m.min(axis=0))
        switched += int(flips.any())
    assert switched > 0
