"""Exact obstacle geometry (trajopt.maths.obstacles): convex polytopes, oriented boxes, walls with
windows, and the judge's use of them -- against independent checks.

The independent checks: a point's distance to a polytope by a generic constrained solver
(SLSQP projection onto ``A y <= c``, not the feature enumeration under test); a segment's
distance by dense sampling of the segment (its distance function is 1-Lipschitz along the
segment, so the dense minimum is within half a sample spacing of the exact one); the box
distance by the closed-form clip of a point, on the dense samples.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from trajopt.core.errors import ProblemError
from trajopt.io.loader import parse_data
from trajopt.maths import obstacles as O
from trajopt.models.geometry import (
    nearest_point,
    point_obstacle_distance,
    segments_obstacle_distance,
)
from trajopt.models.problem import BoxObstacle


def load_text(text: str):
    """A problem from TOML text."""
    import tomllib

    return parse_data(tomllib.loads(text), "test.toml")


SETTINGS = settings(max_examples=25, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def _project(p: np.ndarray, poly: O.ConvexObstacle) -> float:
    """Independent distance from ``p`` to ``A y <= c``: SLSQP projection."""
    A, c = poly.normals, poly.offsets
    if (A @ p - c <= 0).all():
        return 0.0
    r = minimize(lambda y: float(np.sum((y - p) ** 2)), poly.center, jac=lambda y: 2 * (y - p),
                 constraints=[{"type": "ineq", "fun": lambda y: c - A @ y,
                               "jac": lambda y: -A}],
                 method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
    return float(np.sqrt(max(r.fun, 0.0)))


@st.composite
def polytopes(draw: st.DrawFn) -> O.ConvexObstacle:
    d = draw(st.sampled_from([2, 3]))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["points", "box"]))
    if kind == "box":
        if d == 2:
            R = O.rotation_2d(rng.uniform(0, 2 * np.pi))
        else:
            R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        return O.oriented_box("b", rng.normal(size=d), rng.uniform(0.1, 2.0, size=d), R)
    pts = rng.normal(size=(int(rng.integers(d + 2, 12)), d)) * rng.uniform(0.3, 2.0, size=d)
    return O.from_vertices("p", pts)


@SETTINGS
@given(poly=polytopes(), seed=st.integers(0, 2**31 - 1))
def test_point_distance_matches_a_generic_projection(poly, seed):
    rng = np.random.default_rng(seed)
    P = poly.center + rng.normal(size=(4, poly.dim)) * 2.5
    dist, near = O.point_nearest(P, poly)
    for p, dd, q in zip(P, dist, near, strict=True):
        assert dd == pytest.approx(_project(p, poly), abs=1e-6)
        assert (poly.normals @ q - poly.offsets <= 1e-9).all()  # a point of the polytope
        assert np.linalg.norm(p - q) == pytest.approx(dd, abs=1e-12)


@SETTINGS
@given(poly=polytopes(), seed=st.integers(0, 2**31 - 1))
def test_segment_distance_matches_dense_samples(poly, seed):
    rng = np.random.default_rng(seed)
    a = poly.center + rng.normal(size=(6, poly.dim)) * 2.5
    b = a + rng.normal(size=(6, poly.dim)) * rng.choice([0.0, 0.5, 3.0], size=(6, 1))
    dist, p, q = O.segment_nearest(a, b, poly)
    s = np.linspace(0.0, 1.0, 2001)
    for k in range(len(a)):
        dense = O.point_nearest(a[k] + s[:, None] * (b[k] - a[k]), poly)[0].min()
        half = 0.5 * np.linalg.norm(b[k] - a[k]) / 2000
        assert dense - 1e-9 <= dist[k] + half + 1e-9
        assert dist[k] <= dense + 1e-9
        assert np.linalg.norm(p[k] - q[k]) == pytest.approx(dist[k], abs=1e-9)


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), d=st.sampled_from([2, 3]))
def test_box_segment_distance_closed_form_against_dense_clip(seed, d):
    rng = np.random.default_rng(seed)
    lo = rng.normal(size=(8, d))
    hi = lo + rng.uniform(0.05, 2.0, size=(8, d))
    a = rng.normal(size=(8, d)) * 2
    b = a + rng.normal(size=(8, d)) * rng.choice([0.0, 1e-9, 1.0, 4.0], size=(8, 1))
    exact = O.segment_box_distance(a, b, lo, hi)
    s = np.linspace(0.0, 1.0, 4001)[:, None, None]
    pts = a[None] + s * (b - a)[None]
    dense = np.linalg.norm(pts - np.clip(pts, lo[None], hi[None]), axis=-1).min(axis=0)
    half = 0.5 * np.linalg.norm(b - a, axis=1) / 4000
    assert (exact <= dense + 1e-12).all()
    assert (exact >= dense - half - 1e-12).all()
    # the same boxes as polytopes: a second exact method
    for k in range(8):
        poly = O.box_polytope(BoxObstacle(name="b", lo=lo[k], hi=hi[k]))
        assert O.segment_nearest(a[k:k + 1], b[k:k + 1], poly)[0][0] == pytest.approx(
            exact[k], abs=1e-12)


def test_halfspaces_and_vertices_give_the_same_polytope():
    cube = O.from_halfspaces("c", np.vstack([np.eye(3), -np.eye(3)]), np.ones(6))
    assert len(cube.vertices) == 8
    ref = O.oriented_box("b", np.zeros(3), np.ones(3), np.eye(3))
    P = np.random.default_rng(3).normal(size=(50, 3)) * 3
    np.testing.assert_allclose(O.point_nearest(P, cube)[0], O.point_nearest(P, ref)[0],
                               atol=1e-12)


def test_rotated_square_corner_distance_is_exact():
    # a unit square turned 45 deg about the origin: its corner at (sqrt(2)/2, 0)
    sq = O.oriented_box("s", np.zeros(2), np.full(2, 0.5), O.rotation_2d(np.pi / 4))
    corner = np.sqrt(0.5)
    d = point_obstacle_distance(np.array([2.0, 0.0]), sq)
    assert d == pytest.approx(2.0 - corner, abs=1e-12)
    seg = segments_obstacle_distance(np.array([[2.0, -1.0]]), np.array([[2.0, 1.0]]), sq)
    assert seg[0] == pytest.approx(2.0 - corner, abs=1e-12)
    q, dq = nearest_point(np.array([2.0, 0.0]), sq)
    np.testing.assert_allclose(q, [corner, 0.0], atol=1e-12)


@pytest.mark.parametrize("d", [2, 3])
def test_wall_boxes_cover_the_wall_minus_its_windows(d):
    lo, hi = np.zeros(d), np.full(d, 10.0)
    lo[0], hi[0] = 4.9, 5.1
    rng = np.random.default_rng(d)
    wins = []
    for c in ([3.0] * (d - 1), [7.0] * (d - 1)):
        wl, wh = np.zeros(d), np.zeros(d)
        wl[1:], wh[1:] = np.array(c) - 0.5, np.array(c) + 0.5
        wins.append((wl, wh))
    boxes = O.wall_boxes(lo, hi, wins)
    P = rng.uniform(lo, hi, size=(20000, d))
    in_window = np.zeros(len(P), bool)
    for wl, wh in wins:
        in_window |= ((P[:, 1:] > wl[1:]) & (P[:, 1:] < wh[1:])).all(axis=1)
    count = sum(((P >= bl) & (P <= bh)).all(axis=1).astype(int) for bl, bh in boxes)
    assert (count[~in_window] >= 1).all()
    assert (count[in_window] == 0).all()
    vol = sum(np.prod(bh - bl) for bl, bh in boxes)
    assert vol == pytest.approx(np.prod(hi - lo) - sum(np.prod((wh - wl)[1:]) * 0.2
                                                       for wl, wh in wins))


BASE = """
family = "positions"
[team]
radius = 0.1
[graph]
topology = "complete"
[[agents]]
start = [0.0, 0.0, 0.0]
goal = [4.0, 0.0, 0.0]
"""


def test_file_obstacle_kinds_parse():
    p = load_text(BASE + """
[[obstacles]]
type = "oriented_box"
center = [2.0, 2.0, 0.0]
size = [1.0, 0.5, 0.5]
quaternion = [0.0, 0.0, 0.3826834323650898, 0.9238795325112867]
[[obstacles]]
type = "polyhedron"
vertices = [[2, -2, 0], [3, -2, 0], [2, -1, 0], [2, -2, 1]]
[[obstacles]]
type = "polyhedron"
normals = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
offsets = [6, -5, 1, 1, 1, 1]
[[obstacles]]
type = "wall"
name = "w"
lo = [1.9, -3, -3]
hi = [2.1, -2.5, 3]
windows = [{ lo = [0, -2.9, 0], hi = [0, -2.6, 1] }]
""")
    kinds = [type(o).__name__ for o in p.obstacles]
    assert kinds[:3] == ["ConvexObstacle"] * 3
    assert all(k == "BoxObstacle" for k in kinds[3:]) and len(kinds) > 4
    assert p.obstacles[3].name.startswith("w[")


@pytest.mark.parametrize("body, field", [
    ('type = "polyhedron"\nvertices = [[0, 5, 0], [1, 5, 0], [2, 5, 0], [3, 5, 0]]',
     "vertices"),
    ('type = "polyhedron"\nnormals = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0]]\n'
     'offsets = [1, 1, 1, 1]', "normals"),
    ('type = "oriented_box"\ncenter = [0, 5, 0]\nsize = [1, -1, 1]', "size"),
    ('type = "wall"\nlo = [0, 5, 0]\nhi = [1, 4, 1]', "hi"),
])
def test_bad_obstacles_name_the_field(body, field):
    with pytest.raises(ProblemError) as e:
        load_text(BASE + "[[obstacles]]\n" + body + "\n")
    assert field in str(e.value)


def test_judge_counts_a_corner_cut_of_an_oriented_box():
    """The judge (metrics) measures segments against the exact geometry: a segment that
    clips the rotated box's corner, with both samples clear of its bounding box's faces'
    planes, is a collision."""
    from trajopt.metrics import evaluate
    from trajopt.metrics.positions import obstacle_clearances
    from trajopt.models.result import Outcome, Result

    p = load_text(BASE.replace("0.1", "0.05") + """
[[obstacles]]
type = "oriented_box"
center = [2.0, 1.0, 0.0]
size = [1.0, 1.0, 1.0]
quaternion = [0.0, 0.0, 0.3826834323650898, 0.9238795325112867]
""")
    corner = 1.0 - np.sqrt(0.5)  # lowest point of the turned box, y
    x = np.array([[[1.0, corner - 0.03, 0.0]], [[3.0, corner - 0.03, 0.0]]])
    c = obstacle_clearances(x, np.array([0.05]), p.obstacles)
    assert c[0, 0, 0] == pytest.approx(0.03 - 0.05, abs=1e-12)
    r = Result(problem=p, method="consensus", outcome=Outcome.CONVERGED,
                       t=np.array([0.0, 0.1]), x=x, targets=x[-1], radii=p.radii,
                       safety_radii=p.safety_radii, solve_wall_s=0.0, stats={})
    assert evaluate(r)["collisions"] == 1
