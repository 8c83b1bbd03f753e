"""Retiming with toppra: closed-form durations, the limits check, joint team timing."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.tracking.fit import thin_path
from trajopt.tracking.retime import (
    LIMIT_TOL,
    check_limits,
    limit_ratios,
    retime,
    retime_result,
)

DT = 1 / 30


def trapezoid_duration(length: float, direction: np.ndarray, v_max: np.ndarray,
                       a_max: np.ndarray) -> float:
    """Rest-to-rest time along a straight segment with per-axis limits (closed form).

    Along unit direction u the path speed is bounded by min_a v_a/|u_a| and the path
    acceleration by min_a a_a/|u_a|: bang-coast-bang, or bang-bang when too short.
    """
    u = np.abs(direction) / np.linalg.norm(direction)
    nz = u > 0
    v = float(np.min(v_max[nz] / u[nz]))
    a = float(np.min(a_max[nz] / u[nz]))
    if length >= v * v / a:
        return length / v + v / a
    return 2 * math.sqrt(length / a)


@pytest.mark.parametrize("length", [0.2, 1.0, 3.0, 7.5])
@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.6, 0.8), (-1.0, 1.0), (0.3, -2.0)])
def test_straight_segment_duration_matches_closed_form(length, direction):
    v_max, a_max = np.array([1.0, 0.8]), np.array([0.5, 0.7])
    u = np.asarray(direction) / np.linalg.norm(direction)
    path = np.array([[0.1, -0.2], [0.1, -0.2] + length * u])
    traj = retime(path, v_max, a_max, margin=0.0)
    assert traj.duration == pytest.approx(trapezoid_duration(length, u, v_max, a_max),
                                          rel=2e-3)
    assert traj.pieces == 1
    np.testing.assert_allclose(traj(traj.duration), path[-1:], atol=1e-9)


def test_limits_hold_on_output_samples_of_waypoint_polyline():
    wp = np.array([[-0.44362, 0.00027], [-0.44362, 1.57303], [-2.57429, 1.57303],
                   [-2.61834, -1.63512], [-0.44362, -1.63512], [-0.44362, 0.00027]])
    traj = retime(wp, 1.0, 0.5)
    check = check_limits(traj, DT)
    assert check.ok and check.samples > 1000
    # the limits are reached, not merely respected: the path is time-optimal
    assert check.max_velocity_ratio > 0.98 and check.max_accel_ratio > 0.98
    # rest-to-rest at each of the five corners, and every waypoint is passed at its time
    assert traj.pieces == 5
    np.testing.assert_allclose(traj(traj.sample_times)[:, 0], wp, atol=1e-9)
    np.testing.assert_allclose(traj(traj.sample_times, 1), 0.0, atol=1e-9)


def test_check_detects_violations():
    traj = retime(np.array([[0.0, 0.0], [3.0, 1.0]]), 1.0, 0.5)
    assert check_limits(traj, DT).ok
    traj.v_max = traj.v_max * 0.5  # judge the same timing against halved limits
    bad = check_limits(traj, DT)
    assert not bad.ok and bad.max_velocity_ratio == pytest.approx(1.98, rel=1e-3)
    v = np.array([[0.5, -1.2]])
    assert limit_ratios(v, v, [1.0, 1.0], [2.0, 0.6]) == pytest.approx((1.2, 2.0))


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-3, 3)] * 3), min_size=2, max_size=8),
       st.floats(0.3, 2.0), st.floats(0.2, 2.0))
def test_random_polylines_respect_limits_and_visit_samples(points, v, a):
    path = np.array(points)
    traj = retime(path, v, a)
    check = check_limits(traj, DT)
    assert check.max_velocity_ratio <= 1 + LIMIT_TOL
    assert check.max_accel_ratio <= 1 + LIMIT_TOL
    np.testing.assert_allclose(traj(traj.sample_times)[:, 0], path, atol=1e-7)
    assert np.all(np.diff(traj.sample_times) >= 0)
    np.testing.assert_allclose(traj(0.0, 1), 0.0, atol=1e-12)
    np.testing.assert_allclose(traj(traj.duration + 1.0, 1), 0.0, atol=1e-12)


def test_team_is_retimed_jointly_on_a_consensus_plan():
    plan = trajopt.solve("rendezvous_10")
    traj = retime_result(plan, 1.0, 0.5)
    assert check_limits(traj, DT).ok
    # one path parameter: every plan sample of every vehicle is reached at the same time
    np.testing.assert_allclose(traj(traj.sample_times), plan.x, atol=1e-7)
    # rendezvous with team saturation moves every vehicle on a straight line: the joint
    # path is straight, so the retimed vehicles stay on their segments at every time
    t = np.linspace(0, traj.duration, 97)
    x = traj(t)
    a, b = plan.x[0], plan.x[-1]
    cross = (x[..., 0] - a[:, 0]) * (b[:, 1] - a[:, 1]) - (x[..., 1] - a[:, 1]) * (
        b[:, 0] - a[:, 0])
    assert np.abs(cross).max() < 1e-6
    # the slowest vehicle sets the pace: some vehicle's axis is at the velocity limit
    assert check_limits(traj).max_velocity_ratio > 0.98


def test_stationary_path_has_zero_duration():
    traj = retime(np.repeat([[[1.0, 2.0], [3.0, 4.0]]], 5, axis=0))
    assert traj.duration == 0.0 and traj.pieces == 0
    np.testing.assert_allclose(traj(np.array([0.0, 5.0])), [[[1, 2], [3, 4]]] * 2)
    np.testing.assert_allclose(traj(1.0, 2), 0.0)
    assert check_limits(traj).ok


def test_duplicate_samples_are_merged():
    path = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    traj = retime(path, 1.0, 0.5)
    assert traj.sample_times[0] == traj.sample_times[1] == 0.0
    assert traj.sample_times[2] == traj.sample_times[3]
    # collinear: one piece that does not stop at x = 1, so faster than two stops
    assert traj.pieces == 1
    assert traj.duration == pytest.approx(trapezoid_duration(2.0, np.array([1.0, 0]),
                                                             np.ones(2) * 0.99,
                                                             np.ones(2) * 0.495), rel=2e-3)


def test_sphere_result_is_retimed_in_metres():
    unit = np.array([[[1.0, 0, 0]], [[0.0, 1, 0]]]) * np.ones((2, 1, 3))
    unit = np.stack([np.array([np.cos(s), np.sin(s), 0.0]) for s in np.linspace(0, 0.5, 40)]
                    )[:, None, :]
    fake = SimpleNamespace(x=unit, problem=SimpleNamespace(family="sphere",
                                                           scales=np.array([100.0])))
    traj = retime_result(fake, 1.0, 0.5)
    np.testing.assert_allclose(traj.end[0], 100.0 * unit[-1, 0], atol=1e-9)
    # a 50 m arc at <= 1 m/s per axis takes at least 50 / sqrt(2) s
    assert traj.duration > 50 / math.sqrt(2)
    with pytest.raises(ValueError, match="scale"):
        retime_result(SimpleNamespace(x=unit, problem=SimpleNamespace(family="sphere")))


@pytest.mark.parametrize("bad", [
    dict(path=np.array([[0.0, np.nan], [1.0, 1.0]])),
    dict(path=np.zeros((3,))),
    dict(path=np.array([[0.0, 0.0], [1.0, 1.0]]), v_max=-1.0),
    dict(path=np.array([[0.0, 0.0], [1.0, 1.0]]), a_max=[1.0, 0.0]),
    dict(path=np.array([[0.0, 0.0], [1.0, 1.0]]), margin=1.0),
])
def test_bad_input_is_rejected(bad):
    with pytest.raises(ValueError):
        retime(**bad)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(st.floats(0.0, 0.2), min_size=2, max_size=2))
def test_simplification_keeps_every_sample_within_tolerance(seed, eps):
    """Per vehicle (two vehicles of 2 axes), every dropped sample lies within that
    vehicle's tolerance of the kept chord at the joint projection, and the reported
    deviation is the largest such offset."""
    rng = np.random.default_rng(seed)
    P = np.cumsum(rng.normal(size=(60, 4)) * 0.05, axis=0)  # a jittery joint path
    tol = np.array(eps)
    kept, dev = thin_path(P, 2, 2, tol)
    assert kept[0] == 0 and kept[-1] == len(P) - 1 and np.all(np.diff(kept) > 0)
    worst = np.zeros(2)
    for i, j in zip(kept[:-1], kept[1:], strict=True):
        c = P[j] - P[i]
        for k in range(i + 1, j):
            lam = np.clip((P[k] - P[i]) @ c / (c @ c), 0, 1)
            off = np.linalg.norm((P[k] - P[i] - lam * c).reshape(2, 2), axis=1)
            assert np.all(off <= tol + 1e-12)
            worst = np.maximum(worst, off)
    np.testing.assert_allclose(dev, worst, atol=1e-12)


def test_simplification_removes_jitter_of_a_per_step_plan():
    t = np.linspace(0, 1, 400)
    path = np.stack([3 * t, 0.003 * np.sin(200 * t)], axis=1)  # 3 mm zig-zag on a line
    exact = retime(path, 1.0, 0.5)
    thin = retime(path, 1.0, 0.5, simplify=0.01)
    assert thin.pieces == 1 and thin.path_deviation <= 0.01
    assert thin.duration == pytest.approx(trapezoid_duration(3.0, np.array([1.0, 0]),
                                                             np.full(2, 0.99),
                                                             np.full(2, 0.495)), rel=2e-3)
    assert exact.duration > 2 * thin.duration
