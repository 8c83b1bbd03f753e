"""Conflict detection, classification and responses (trajopt.maths.conflicts) on constructed
configurations."""

from __future__ import annotations

import numpy as np
import pytest

from trajopt.maths import conflicts as cf
from trajopt.maths import qcac


def unit(a):
    a = np.asarray(a, float)
    return a / np.linalg.norm(a)


def test_detect_uses_sum_of_safety_radii_and_margin():
    x = np.array([[0.0, 0], [0.39, 0], [2.0, 0]])
    r = np.array([0.2, 0.2, 0.2])
    assert [(i, j) for i, j, _ in cf.detect(x, r)] == [(0, 1)]
    assert cf.detect(x, r, margin=1.3)[-1][:2] == (1, 2)
    assert cf.detect(x[:1], r[:1]) == []


def test_line_intersection_2d_point_and_parallel():
    p = cf.line_intersection_2d(np.zeros(2), unit([1, 1]), np.array([2.0, 0]), unit([-1, 1]))
    assert np.allclose(p, [1, 1])
    assert cf.line_intersection_2d(np.zeros(2), unit([1, 0]), np.array([0, 1.0]),
                                   unit([-1, 0])) is None


def test_plane_intersection_3d_lies_in_both_vertical_planes():
    xi, vi = np.array([0.0, 0, 0]), unit([1, 1, 0.3])
    xj, vj = np.array([2.0, 0, 1]), unit([-1, 1, -0.2])
    point, direction = cf.plane_intersection_3d(xi, vi, xj, vj)
    assert np.allclose(direction, [0, 0, 1])
    for x, v in ((xi, vi), (xj, vj)):
        normal = unit(np.cross(v, [0, 0, 1]))
        for s in (0.0, 3.0):  # two points of the line are in the plane
            assert abs((point + s * direction - x) @ normal) < 1e-12
    # the thesis's in-front test: distance from the tip x + v to l^ij below that from x
    for x, v in ((xi, vi), (xj, vj)):
        dx = cf.point_line_distance(x, point, direction)
        dv = cf.point_line_distance(x + 0.1 * v, point, direction)
        assert dv <= dx and cf.in_front(x, v, point)
    assert cf.plane_intersection_3d(xi, [0, 0, 1.0], xj, vj) is None


@pytest.mark.parametrize("d", [2, 3])
def test_classify_head_on_cross_path_simple(d):
    def emb(a):
        return np.array(list(a) + [0.5] * (d - 2), float)

    def mv(a):
        return np.r_[unit(a), [0.0] * (d - 2)]

    xi, xj = emb([0, 0]), emb([0.3, 0])
    assert cf.classify(xi, mv([1, 0]), xj, mv([-1, 0])) == cf.Conflict.HEAD_ON
    # opposite but separating is not head-on
    assert cf.classify(xi, mv([-1, 0]), xj, mv([1, 0])) == cf.Conflict.SIMPLE
    # both heading "up" towards a common point in front: cross-path

    assert cf.classify(xi, mv([1, 2]), xj, mv([-1, 2])) == cf.Conflict.CROSS_PATH
    # opposite sides of L^ij: simple
    assert cf.classify(xi, mv([1, 2]), xj, mv([-1, -0.5])) == cf.Conflict.SIMPLE
    # exactly opposite on parallel lines and approaching: head-on (SPEC item 5)
    assert cf.classify(xi, mv([1, 2]), xj, mv([-1, -2])) == cf.Conflict.HEAD_ON
    # a vehicle that does not move is a static obstacle
    assert cf.classify(xi, None, xj, mv([-1, 0])) == cf.Conflict.SIMPLE


def test_left_right_covers_the_whole_circle():
    """SPEC item 6: tan^-1 would confuse opposite quadrants; the cross product does not."""
    xi, vi = np.zeros(2), unit([-1, -1])  # heading into the third quadrant
    assert cf.is_left(xi, vi, np.array([1.0, -1.0]))
    assert not cf.is_left(xi, vi, np.array([-1.0, 1.0]))
    assert cf.is_left(np.zeros(2), np.array([1.0, 0]), np.array([0.0, 1]))


def test_evasive_rotation_turns_head_on_into_simple():
    xi, xj = np.zeros(2), np.array([0.3, 0])
    vi, vj = cf.evasive_rotation(np.array([1.0, 0])), cf.evasive_rotation(np.array([-1.0, 0]))
    assert np.isclose(np.linalg.norm(vi), 1) and np.isclose(vi @ [1, 0], np.cos(cf.PSI))
    w = unit(xj - xi)
    # now on opposite sides of L^ij (a simple configuration for Q-CAC) ...
    assert cf.cross2(w, vi) > 0 > cf.cross2(w, vj)
    # ... so the smallest rotations turn them apart instead of into each other
    ni, nj = qcac.smallest_rotation(vi, w, np.pi / 2), qcac.smallest_rotation(vj, -w, np.pi / 2)
    assert np.allclose(ni, [0, 1]) and np.allclose(nj, [0, -1])
    v3 = cf.evasive_rotation(np.array([1.0, 0, 0]))
    assert np.isclose(v3[2], 0) and v3[1] > 0
    assert np.isclose(np.linalg.norm(cf.evasive_rotation(np.array([0, 0, 1.0]))), 1)


def test_swap_moves_the_smaller_angle_past_the_line():
    xi, xj = np.zeros(2), np.array([0.3, 0])
    vi, vj = unit([1, 3]), unit([-1, 1])  # j points more at i: theta_j < theta_i
    w = unit(xj - xi)
    assert cf.swap_mover(vi, w, vj, -w) == 1
    avs, counts = cf.resolve(np.stack([xi, xj]), [vi, vj], [(0, 1)], np.pi / 2)
    assert counts["cross_path"] == 1
    assert avs[0].kinds == ["vehicle"] and avs[1].kinds == ["vehicle", "swap"]
    # the mover's admissible direction is on the far side of L^ij: the pair is now simple
    new_j = qcac.best_direction_2d(vj, np.array(avs[1].ws), np.array(avs[1].phis))
    new_i = qcac.best_direction_2d(vi, np.array(avs[0].ws), np.array(avs[0].phis))
    assert np.sign(cf.cross2(w, new_j)) != np.sign(cf.cross2(w, new_i))


def test_three_way_cross_path_uses_counter_clockwise_rule():
    ang = 0.3 + 2 * np.pi * np.arange(3) / 3
    x = 0.19 * np.stack([np.cos(ang), np.sin(ang)], 1)
    v = [unit(-x[k] + 0.05 * np.array([np.sin(ang[k]), -np.cos(ang[k])])) for k in range(3)]
    pairs = [(0, 1), (0, 2), (1, 2)]
    avs, counts = cf.resolve(x, v, pairs, np.pi / 2)
    assert counts["cross_path"] == 3
    for k in range(3):
        assert avs[k].kinds.count("swap") == 1  # each vehicle yields once, to its left one
        js = [j for j in range(3) if j != k]
        left = js[cf.left_bounding(x[k], v[k], [x[j] for j in js])]
        assert cf.signed_angle(v[k], x[left] - x[k]) >= cf.signed_angle(
            v[k], x[[j for j in js if j != left][0]] - x[k])
        d = qcac.best_direction_2d(avs[k].v, np.array(avs[k].ws), np.array(avs[k].phis))
        assert d is not None
        assert qcac.feasible(d, np.array(avs[k].ws), np.array(avs[k].phis), 1e-8)


def test_same_altitude_3d_cross_path_gets_horizontal_swap():
    xi, xj = np.array([0.0, 0, 1]), np.array([0.3, 0, 1])
    vi, vj = np.r_[unit([1, 3]), 0], np.r_[unit([-1, 1]), 0]
    avs, counts = cf.resolve(np.stack([xi, xj]), [vi, vj], [(0, 1)], np.pi / 2)
    assert counts["cross_path"] == 1
    n = avs[1].ws[avs[1].kinds.index("swap")]
    assert np.isclose(n[2], 0) and n @ vj > 0  # horizontal normal on the mover's side
