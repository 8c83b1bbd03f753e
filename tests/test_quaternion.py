"""Quaternion core against scipy.spatial.transform.Rotation and the thesis's formulas."""

from __future__ import annotations

import casadi as ca
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from trajopt.maths import quaternion as qt
from trajopt.maths import quaternion_casadi as qc

finite = st.floats(-1.0, 1.0, allow_nan=False)
raw4 = arrays(float, 4, elements=finite).filter(lambda v: np.linalg.norm(v) > 0.1)
raw3 = arrays(float, 3, elements=st.floats(-3.0, 3.0, allow_nan=False))


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def same_attitude(p: np.ndarray, q: np.ndarray, tol: float = 1e-9) -> bool:
    return min(np.abs(p - q).max(), np.abs(p + q).max()) < tol


@given(raw4, raw4)
def test_multiply_composes_like_scipy(a, b):
    p, q = unit(a), unit(b)
    expect = (Rotation.from_quat(p) * Rotation.from_quat(q)).as_quat()
    assert same_attitude(qt.multiply(p, q), expect)


@given(raw4, raw3)
def test_rotation_matrix_is_transpose_of_scipy_and_rotate_matches(a, v):
    q = unit(a)
    R = Rotation.from_quat(q)
    np.testing.assert_allclose(qt.rotation_matrix(q), R.as_matrix().T, atol=1e-12)
    np.testing.assert_allclose(qt.rotate(q, v), R.apply(v), atol=1e-12)
    np.testing.assert_allclose(qt.rotate_inverse(q, v), R.inv().apply(v), atol=1e-12)


@given(raw4)
def test_rotation_matrix_is_spec_item_1_formula_not_the_typo(a):
    q = unit(a)
    qb, q4 = q[:3], q[3]
    spec = (q4**2 - qb @ qb) * np.eye(3) + 2 * np.outer(qb, qb) - 2 * q4 * qt.skew(qb)
    typo = ((2 * q4) ** 2 - 1) * np.eye(3) + 2 * np.outer(qb, qb) - 2 * q4 * qt.skew(qb)
    A = qt.rotation_matrix(q)
    np.testing.assert_allclose(A, spec, atol=1e-12)
    np.testing.assert_allclose(A @ A.T, np.eye(3), atol=1e-12)
    # the typo differs on the diagonal only; where that difference exceeds allclose's
    # tolerance (atol 1e-8 + rtol 1e-5 for entries <= 1), the typo must be told apart
    if abs(q4**2 - (qb @ qb) - (4 * q4**2 - 1)) > 1e-4:
        assert not np.allclose(A, typo)


@given(raw4)
def test_camera_vector_is_thesis_4_4_6(a):
    q1, q2, q3, q4 = unit(a)
    expect = [2 * q1**2 + 2 * q4**2 - 1, 2 * q1 * q2 + 2 * q3 * q4, 2 * q1 * q3 - 2 * q2 * q4]
    np.testing.assert_allclose(qt.camera_vector(unit(a)), expect, atol=1e-12)


@given(raw4, raw4)
def test_difference_is_thesis_Q_matrix_and_relative_rotation(a, b):
    p, q = unit(a), unit(b)
    d = qt.difference(p, q)
    np.testing.assert_allclose(qt.q_matrix(q) @ p, d, atol=1e-12)
    np.testing.assert_allclose(qt.multiply(q, d), p, atol=1e-12)
    expect = (Rotation.from_quat(q).inv() * Rotation.from_quat(p)).as_quat()
    assert same_attitude(d, expect)
    assert same_attitude(qt.difference(p, p), qt.IDENTITY)


@given(raw4, raw3)
def test_omega_pi_and_kinematics(a, w):
    q = unit(a)
    np.testing.assert_allclose(qt.omega_matrix(w) @ q, qt.pi_matrix(q) @ w, atol=1e-12)
    np.testing.assert_allclose(qt.omega_matrix(w) @ q, qt.multiply(q, np.r_[w, 0.0]),
                               atol=1e-12)
    # q̇ = ½ q ⊗ w: a small exact body-rate step agrees with scipy to first order
    dt = 1e-6
    exact = (Rotation.from_quat(q) * Rotation.from_rotvec(w * dt)).as_quat()
    euler = q + 0.5 * dt * qt.omega_matrix(w) @ q
    assert same_attitude(euler, exact, tol=1e-10)
    assert same_attitude(qt.propagate(q, w, 0.3),
                         (Rotation.from_quat(q) * Rotation.from_rotvec(w * 0.3)).as_quat())


@given(raw3, st.floats(0.0, 3.1))
def test_axis_angle_round_trip(axis, angle):
    if np.linalg.norm(axis) < 1e-3:
        return
    q = qt.from_axis_angle(axis, angle)
    np.testing.assert_allclose(q, Rotation.from_rotvec(unit(axis) * angle).as_quat(),
                               atol=1e-12)
    ax, an = qt.to_axis_angle(q)
    assert abs(an - angle) < 1e-7
    if angle > 1e-3:
        np.testing.assert_allclose(ax, unit(axis), atol=1e-6)
    assert abs(qt.angle_between(q, qt.IDENTITY) - angle) < 1e-6


def test_scalar_order_conversion_of_thesis_4_5_3_offsets():
    printed = np.array([[1, 0, 0, 0], [0.9659, 0, 0, 0.2588]])
    q = qt.from_scalar_first(printed)
    np.testing.assert_allclose(q[1], [0, 0, 0.2588, 0.9659])
    np.testing.assert_allclose(qt.to_scalar_first(q), printed)
    _, angle = qt.to_axis_angle(q[1])
    assert abs(np.degrees(angle) - 30) < 0.01


def test_arithmetic_mean_is_thesis_4_5_1_final():
    q0 = np.array([[0.6882, 0.0340, 0.5727, 0.4441], [0.7146, -0.3404, -0.3689, -0.4872],
                   [0.3149, -0.4823, -0.6478, 0.4986], [-0.5384, -0.3602, 0.2889, 0.7049]])
    np.testing.assert_allclose(qt.arithmetic_mean(q0), [0.5837, -0.5687, -0.0768, 0.5744],
                               atol=1e-4)


@settings(max_examples=50)
@given(arrays(float, (5, 4), elements=finite), st.lists(st.booleans(), min_size=5,
                                                         max_size=5))
def test_sign_aware_mean_ignores_signs(raw, flips):
    if np.any(np.linalg.norm(raw, axis=1) < 0.1):
        return
    qs = raw / np.linalg.norm(raw, axis=1, keepdims=True)
    vals = np.linalg.eigvalsh(qs.T @ qs)
    if vals[-1] - vals[-2] < 1e-3:  # no unique principal axis
        return
    m = qt.sign_aware_mean(qs)
    flipped = np.where(np.array(flips)[:, None], -qs, qs)
    assert same_attitude(qt.sign_aware_mean(flipped), m, tol=1e-8)
    assert abs(np.linalg.norm(m) - 1) < 1e-12


def test_sign_aware_mean_equals_arithmetic_for_clustered_inputs():
    rng = np.random.default_rng(1)
    base = unit(np.array([0.2, -0.4, 0.1, 0.9]))
    qs = np.array([unit(base + 0.1 * rng.normal(size=4)) for _ in range(6)])
    np.testing.assert_allclose(qt.sign_aware_mean(qs), qt.arithmetic_mean(qs), atol=1e-12)
    qs[2] *= -1  # the thesis mean is fooled by a flipped sign, the default is not
    assert not same_attitude(qt.arithmetic_mean(qs), qt.sign_aware_mean(qs), tol=1e-3)


@given(raw4, raw4, raw3)
@settings(max_examples=30)
def test_casadi_twins_agree_with_numpy(a, b, w):
    p, q = unit(a), unit(b)
    v = np.array([0.3, -0.2, 0.9])

    def num(expr):
        return np.array(ca.DM(expr)).squeeze()

    np.testing.assert_allclose(num(qc.multiply(p, q)), qt.multiply(p, q), atol=1e-12)
    np.testing.assert_allclose(num(qc.conjugate(p)), qt.conjugate(p), atol=1e-12)
    np.testing.assert_allclose(num(qc.difference(p, q)), qt.difference(p, q), atol=1e-12)
    np.testing.assert_allclose(num(qc.rotation_matrix(q)), qt.rotation_matrix(q), atol=1e-12)
    np.testing.assert_allclose(num(qc.rotate(q, v)), qt.rotate(q, v), atol=1e-12)
    np.testing.assert_allclose(num(qc.camera_vector(q)), qt.camera_vector(q), atol=1e-12)
    np.testing.assert_allclose(num(qc.omega_matrix(w)), qt.omega_matrix(w), atol=1e-12)
    np.testing.assert_allclose(num(qc.pi_matrix(q)), qt.pi_matrix(q), atol=1e-12)
    np.testing.assert_allclose(num(qc.skew(v)), qt.skew(v), atol=1e-12)
    # the NLP's kinematics residual vanishes exactly at the normalised Euler step
    q_next = unit(q + 0.05 * qt.pi_matrix(q) @ w)
    assert np.abs(num(qc.kinematics_residual(q, q_next, w, 0.1))).max() < 1e-12
    assert np.abs(num(qc.kinematics_residual(q, p, w, 0.1))).max() > 0 or same_attitude(p, q_next)


def test_zero_quaternion_is_rejected():
    import pytest

    with pytest.raises(ValueError):
        qt.normalize(np.zeros(4))
    with pytest.raises(ValueError):
        qt.from_axis_angle(np.zeros(3), 1.0)


def test_sign_aware_mean_with_an_input_orthogonal_to_the_principal_axis():
    """An input at 90 deg (in R^4) from the principal axis belongs to neither hemisphere;
    the mean must still not depend on the signs of the inputs."""
    qs = np.array([[0, 0, 0, 1.0], [0.1, 0, 0, 0.995], [0, 0.1, 0, 0.995],
                   [0, 0, 0.1, 0.995], [1.0, 0, 0, 0]])
    qs = qs / np.linalg.norm(qs, axis=1, keepdims=True)
    m = qt.sign_aware_mean(qs)
    for flips in ([1, 1, 1, 1, -1], [-1, 1, -1, 1, 1], [-1, -1, -1, -1, -1]):
        assert same_attitude(qt.sign_aware_mean(qs * np.array(flips)[:, None]), m, tol=1e-12)
