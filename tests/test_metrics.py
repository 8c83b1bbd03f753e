"""The metrics judge continuous segments, not only samples."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from trajopt.metrics.positions import clearance_fields, pair_clearances, step_violation
from trajopt.models.geometry import min_norm_on_segments, segments_obstacle_distance
from trajopt.models.problem import BoxObstacle, PolygonObstacle, SphereObstacle

coords = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(arrays(float, (2, 3), elements=coords))
def test_min_norm_on_segment_matches_dense_sampling(d):
    s = np.linspace(0, 1, 4001)[:, None]
    dense = np.linalg.norm(d[0] + s * (d[1] - d[0]), axis=1).min()
    exact = float(min_norm_on_segments(d[0], d[1]))
    assert exact <= dense + 1e-12
    # the samples are 1/4000 of the segment apart: sampling overestimates by at most that
    assert exact >= dense - np.linalg.norm(d[1] - d[0]) / 4000 - 1e-9


def test_crossing_between_samples_is_caught():
    # two vehicles swap places through each other between two samples: at the samples
    # they are 2 m apart, mid-interval they coincide.
    x = np.array([[[-1.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]]])
    f = clearance_fields(x, np.array([0.1, 0.1]), np.array([0.2, 0.2]), ())
    assert f["min_clearance"] == pytest.approx(-0.2)
    assert f["collisions"] == 1
    assert f["min_safety_clearance"] == pytest.approx(-0.4)
    # sampled only at the ends, it looks safe
    c, pairs = pair_clearances(x[:1], np.array([0.1, 0.1]))
    assert c.min() > 0 and pairs.tolist() == [[0, 1]]


def test_obstacle_distances():
    a = np.array([[-2.0, 0.0], [-2.0, 3.0]])
    b = np.array([[2.0, 0.0], [2.0, 3.0]])
    circle = SphereObstacle(name="c", center=np.zeros(2), radius=1.0)
    assert segments_obstacle_distance(a, b, circle).tolist() == pytest.approx([0.0, 2.0])
    square = PolygonObstacle(name="s", vertices=np.array([[-1, -1], [1, -1], [1, 1], [-1, 1.]]))
    assert segments_obstacle_distance(a, b, square).tolist() == pytest.approx([0.0, 2.0])
    box = BoxObstacle(name="b", lo=np.array([-1, -1, -1.]), hi=np.array([1, 1, 1.]))
    a3 = np.array([[-2.0, 0.0, 3.0], [-2.0, 2.0, 2.0]])
    b3 = np.array([[2.0, 0.0, 3.0], [2.0, 2.0, 2.0]])
    got = segments_obstacle_distance(a3, b3, box)
    assert got.tolist() == pytest.approx([2.0, np.sqrt(2)], abs=1e-9)


def test_obstacle_collision_counts_and_step_violation():
    x = np.array([[[-2.0, 0.0]], [[0.0, 0.0]], [[2.0, 0.0]]])
    circle = SphereObstacle(name="c", center=np.array([0.0, 0.35]), radius=0.3)
    f = clearance_fields(x, np.array([0.1]), np.array([0.3]), (circle,))
    assert f["collisions"] == 2  # both intervals pass within r* of the circle at (0, 0)
    assert f["min_clearance"] == pytest.approx(0.35 - 0.3 - 0.1)
    assert f["min_safety_clearance"] == pytest.approx(0.35 - 0.3 - 0.3)
    far = SphereObstacle(name="c", center=np.array([0.0, 0.5]), radius=0.3)
    assert clearance_fields(x, np.array([0.1]), np.array([0.3]), (far,))["collisions"] == 0
    assert step_violation(x, np.array([1.5])) == pytest.approx(0.5)
    assert step_violation(x, np.array([2.0])) == 0.0
