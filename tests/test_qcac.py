"""Q-CAC constraint forms (trajopt.maths.qcac) and the per-step program (formulations.qcac_step)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trajopt.backends import backends, solve_conic
from trajopt.formulations.positions_qcac import choose_direction, decode, tangent_program
from trajopt.maths import qcac

CONIC = [pytest.param(s, marks=pytest.mark.skipif(
    s not in {b.name for b in backends("conic", ["soc"])}, reason=f"{s} not installed"))
    for s in ("superscs", "clarabel")]


def unit(a):
    a = np.asarray(a, float)
    return a / np.linalg.norm(a)


vec3 = st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(
    lambda a: np.linalg.norm(a) > 1e-3)
angle = st.floats(0.05, np.pi)
mus = st.floats(1.01, 5.0)


def test_m_and_r_are_inverse_and_root_of_shifted():
    for d in (2, 3):
        S = qcac.shifted_matrix(d, 1.7)
        assert np.allclose(qcac.m_matrix(d, 1.7) @ S, np.eye(2 * d))
        R = qcac.soc_factor(d, 1.7)
        assert np.allclose(R @ R, S) and np.allclose(R, R.T)
        assert np.linalg.eigvalsh(S).min() > 0
    with pytest.raises(ValueError):
        qcac.shifted_matrix(2, 1.0)


@settings(max_examples=200, deadline=None)
@given(vec3, vec3, angle, mus)
def test_lmi_soc_angle_agree_on_unit_vectors(v, w, phi, mu):
    v, w = unit(v), unit(w)
    a = qcac.angle_value(v, w, phi)
    if abs(a) < 1e-7:
        return  # on the boundary, tolerances decide
    holds = a < 0
    assert qcac.lmi_holds(v, w, phi, mu) == holds
    assert qcac.soc_holds(v, w, phi, mu) == holds
    assert (qcac.shifted_value(v, w, phi, mu) < 0) == holds


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=6, max_size=6), angle, mus)
def test_lmi_and_soc_have_the_same_feasible_set_off_the_sphere(bv, phi, mu):
    v, w = np.array(bv[:3]), np.array(bv[3:])
    margin = qcac.shifted_value(v, w, phi, mu)
    if abs(margin) < 1e-6:
        return
    assert qcac.lmi_holds(v, w, phi, mu) == (margin < 0) == qcac.soc_holds(v, w, phi, mu)


@settings(max_examples=300, deadline=None)
@given(vec3, vec3, vec3, st.floats(np.pi / 2, np.pi), mus, st.floats(0, 3))
def test_tangent_plane_point_meeting_shifted_constraint_normalises_feasibly(a, t, w, phi, mu,
                                                                           s):
    """SPEC item 4: a^T v = 1 and (3.4.8) imply (3.4.4) for v/|v| (for mu > 1)."""
    a, w = unit(a), unit(w)
    t = np.asarray(t) - (np.asarray(t) @ a) * a
    v = a + s * t
    if qcac.shifted_value(v, w, phi, mu) <= 0:
        assert qcac.angle_value(unit(v), w, phi) <= 1e-12


@settings(max_examples=200, deadline=None)
@given(vec3, vec3, angle)
def test_smallest_rotation_is_the_nearest_feasible_direction(v, w, phi):
    v, w = unit(v), unit(w)
    r = qcac.smallest_rotation(v, w, phi)
    assert np.isclose(np.linalg.norm(r), 1)
    assert qcac.angle_value(r, w, phi) <= 1e-9
    # no feasible direction is closer to v than r (sampled check)
    rng = np.random.default_rng(0)
    cand = rng.normal(size=(4000, 3))
    cand /= np.linalg.norm(cand, axis=1, keepdims=True)
    feas = cand[cand @ w <= np.cos(phi)]
    if len(feas):
        assert (feas @ v).max() <= r @ v + 1e-9
    if qcac.angle_value(v, w, phi) > 1e-9:
        assert np.isclose(r @ w, np.cos(phi))
        assert abs(np.linalg.det(np.stack([v, w, r]))) < 1e-9  # in the plane of v, w


def test_smallest_rotation_2d_and_head_on_fallback():
    r = qcac.smallest_rotation(np.array([1.0, 0]), np.array([1.0, 0]), np.pi / 2,
                               fallback=np.array([0.0, 1]))
    assert np.allclose(r, [0, 1])
    far = qcac.smallest_rotation(unit([1, 0.2]), np.array([1.0, 0]), np.pi / 2, far_side=True)
    assert np.allclose(far, [0, -1])


def test_best_direction_2d_matches_dense_search():
    rng = np.random.default_rng(3)
    grid = np.linspace(-np.pi, np.pi, 200001)
    dirs = np.stack([np.cos(grid), np.sin(grid)], 1)
    for _ in range(60):
        m = rng.integers(1, 4)
        ws = rng.normal(size=(m, 2))
        ws /= np.linalg.norm(ws, axis=1, keepdims=True)
        phis = rng.uniform(np.pi / 2, 0.8 * np.pi, m)
        v = unit(rng.normal(size=2))
        got = qcac.best_direction_2d(v, ws, phis)
        ok = (dirs @ ws.T <= np.cos(phis)).all(axis=1)
        if not ok.any():
            assert got is None
            continue
        assert got is not None and qcac.feasible(got, ws, phis, 1e-8)
        assert got @ v >= (dirs[ok] @ v).max() - 1e-6
        ccw = qcac.best_direction_2d(v, ws, phis, sense=1)
        assert qcac.feasible(ccw, ws, phis, 1e-8)


@pytest.mark.parametrize("solver", CONIC)
def test_closed_form_is_the_conic_solution_on_random_single_cones(solver):
    """The closed form is a fixed point of the thesis's program: anchored at it, the
    mu-shifted tangent-plane program (3.4.9) returns it again (KKT), in 2D and 3D."""
    rng = np.random.default_rng(7)
    for d in (2, 3):
        for _ in range(15):
            v, w = unit(rng.normal(size=d)), unit(rng.normal(size=d))
            phi = rng.uniform(np.pi / 2, 0.9 * np.pi)
            if v @ w <= np.cos(phi):
                continue
            r = qcac.smallest_rotation(v, w, phi)
            sol = solve_conic(tangent_program(v, r, [w], [phi]), solver)
            assert sol.status.ok
            assert np.allclose(decode(sol.x), r, atol=2e-4), (d, v, w, phi)


@pytest.mark.parametrize("solver", CONIC)
def test_conic_step_is_feasible_and_soc_equals_lmi(solver):
    rng = np.random.default_rng(11)
    for _ in range(15):
        v = unit(rng.normal(size=3))
        ws = np.array([unit(v + 0.6 * rng.normal(size=3)) for _ in range(3)])
        phis = np.full(3, np.pi / 2)
        a = unit(-ws.sum(axis=0))
        sol = solve_conic(tangent_program(v, a, ws, phis, form="soc"), solver)
        if not sol.status.ok:
            continue
        got = decode(sol.x)
        assert qcac.feasible(got, ws, phis, 1e-6)
        lmi = solve_conic(tangent_program(v, a, ws, phis, form="lmi"), "clarabel")
        assert np.allclose(decode(lmi.x), got, atol=1e-4)


def test_choose_direction_paths():
    v = np.array([1.0, 0, 0])
    free = choose_direction(v, [np.array([-1.0, 0, 0])], [np.pi / 2])
    assert free.how == "free"
    one = choose_direction(v, [unit([1, 1, 0])], [np.pi / 2])
    assert one.how == "closed_form" and np.allclose(one.v, unit([1, -1, 0]))
    ws = [unit([1, 1, 0.2]), unit([1, -1, 0.2])]
    both = choose_direction(v, ws, [np.pi / 2] * 2, solver="clarabel")
    assert both.v is not None and qcac.feasible(both.v, np.array(ws), np.full(2, np.pi / 2),
                                                1e-6)
    conic = choose_direction(v, ws, [np.pi / 2] * 2, solver="clarabel", fast_path=False)
    assert conic.how == "conic" and conic.conic_solves >= 1
    assert qcac.feasible(conic.v, np.array(ws), np.full(2, np.pi / 2), 1e-6)
    boxed = [np.array(e, float) for e in ([1, 0], [-1, 0], [0, 1], [0, -1])]
    assert choose_direction(np.array([1.0, 0.1]), boxed, [2.0] * 4).v is None


@pytest.mark.parametrize("solver", CONIC)
def test_quadratic_objectives_are_solved_exactly(solver):
    """min c/2 x^2 - x has x = 1/c; casadi 3.8's SuperSCS interface gets ``h`` wrong, so
    the adapter moves the quadratic into an SOC epigraph (this test fails without it)."""
    from trajopt.backends import ConicProgram

    for c in (0.5, 1.0, 2.0, 4.0, 8.0):
        p = ConicProgram(P=[[c]], q=[-1.0], A=[[1.0]], b=[100.0], cones=[("nonneg", 1)])
        sol = solve_conic(p, solver)
        assert sol.status.ok and np.isclose(sol.x[0], 1 / c, rtol=1e-5)
        assert np.isclose(sol.objective, -0.5 / c, rtol=1e-5)


def _fibonacci_sphere(m):
    k = np.arange(m) + 0.5
    z = 1 - 2 * k / m
    az = np.pi * (1 + 5 ** 0.5) * k
    return np.stack([np.sqrt(1 - z ** 2) * np.cos(az), np.sqrt(1 - z ** 2) * np.sin(az), z], 1)


def test_best_direction_3d_matches_dense_search_and_beats_the_conic_step():
    """The 3D closed form (single-cone rotations and pairwise boundary intersections) is
    feasible, at least as near to v as any of 100k feasible sphere points (to the grid's
    resolution), None only when none is feasible, and never worse than the thesis's
    tangent-plane program (whose normalised answer is feasible, so it is a lower bound)."""
    from trajopt.formulations.positions_qcac import best_direction_3d

    rng = np.random.default_rng(5)
    dirs = _fibonacci_sphere(100_000)
    seen = {"none": 0, "vertex": 0}
    for _ in range(40):
        m = int(rng.integers(2, 6))
        v = unit(rng.normal(size=3))
        ws = np.array([unit(v + 0.9 * rng.normal(size=3)) for _ in range(m)])
        phis = rng.uniform(np.pi / 2, 0.7 * np.pi, m)
        got = best_direction_3d(v, ws, phis)
        ok = (dirs @ ws.T <= np.cos(phis)).all(axis=1)
        if got is None:
            assert not ok.any()
            seen["none"] += 1
            continue
        assert np.isclose(np.linalg.norm(got), 1) and qcac.feasible(got, ws, phis, 1e-9)
        if ok.any():
            assert got @ v >= (dirs[ok] @ v).max() - 1e-4
        active = int((np.abs(ws @ got - np.cos(phis)) < 1e-6).sum())
        seen["vertex"] += active >= 2
        conic = choose_direction(v, ws, phis, fast_path=False, solver="clarabel")
        if conic.v is not None:
            assert got @ v >= conic.v @ v - 1e-7
    assert seen["none"] > 0 and seen["vertex"] > 5  # both branches were exercised


def test_choose_direction_takes_the_3d_closed_form():
    v = np.array([1.0, 0, 0])
    ws = [unit([1, 1, 0.2]), unit([1, -1, 0.2])]
    both = choose_direction(v, ws, [np.pi / 2] * 2)
    assert both.how == "closed_form_3d" and both.conic_solves == 0
    # no single-cone answer meets both half-spaces: the nearest admissible direction is
    # where their boundaries meet, along w1 x w2, which is (0.4, 0, -2) up to scale
    assert np.allclose(both.v, unit([1, 0, -5]))
    assert qcac.feasible(both.v, np.array(ws), np.full(2, np.pi / 2), 1e-9)


def test_single_rotations_are_the_one_cone_closed_forms():
    """The vectorised single-cone answers equal smallest_rotation cone by cone, with the
    perpendicular fallback for a cone (anti)parallel to v, in 2D and 3D."""
    from trajopt.formulations.positions_qcac import single_rotations

    rng = np.random.default_rng(9)
    for d in (2, 3):
        for _ in range(40):
            v = unit(rng.normal(size=d))
            ws = [unit(rng.normal(size=d)) for _ in range(4)] + [v.copy(), -v]
            ws = np.array(ws)
            phis = rng.uniform(np.pi / 2, 0.9 * np.pi, len(ws))
            got = single_rotations(v, ws, phis)
            want = [qcac.smallest_rotation(v, w, p, fallback=qcac.perpendicular(w))
                    for w, p in zip(ws, phis, strict=True)]
            np.testing.assert_allclose(got, want, atol=1e-12)
