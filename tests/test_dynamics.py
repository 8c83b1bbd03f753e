"""Rigid-body model (4.3.1)-(4.3.4): closed forms, invariants, CasADi twin."""

from __future__ import annotations

import casadi as ca
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from trajopt.maths import quaternion as qt
from trajopt.models import dynamics as dyn

vec3 = arrays(float, 3, elements=st.floats(-2.0, 2.0, allow_nan=False))
inertia = arrays(float, 3, elements=st.floats(0.1, 5.0, allow_nan=False))


@given(inertia, vec3, vec3)
def test_euler_equations_component_form_and_upsilon(J, w, tau):
    J1, J2, J3 = J
    w1, w2, w3 = w
    expect = [((J2 - J3) * w2 * w3 + tau[0]) / J1, ((J3 - J1) * w3 * w1 + tau[1]) / J2,
              ((J1 - J2) * w1 * w2 + tau[2]) / J3]
    np.testing.assert_allclose(dyn.euler_rate(J, w, tau), expect, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dyn.upsilon(J, w) @ w + tau / J, expect, rtol=1e-12,
                               atol=1e-12)


@given(inertia, vec3)
def test_torque_free_motion_conserves_energy_and_momentum_rate(J, w):
    # d/dt (w^T J w) = 2 w^T (tau - w x Jw) = 0 and d/dt |Jw|^2 = 0 without torque
    wd = dyn.euler_rate(J, w, np.zeros(3))
    assert abs(w @ (J * wd)) < 1e-9 * (1 + np.abs(w).max() ** 3 * J.max())
    assert abs((J * w) @ (J * wd)) < 1e-9 * (1 + np.abs(w).max() ** 3 * J.max() ** 2)


def test_spin_about_principal_axis_is_steady_and_attitude_follows():
    J = np.array([1.0, 2.0, 3.0])
    w = np.array([0.0, 0.0, 0.4])
    q, ws = dyn.simulate(J, qt.IDENTITY, w, np.zeros((100, 3)), 0.01)
    np.testing.assert_allclose(ws, np.tile(w, (101, 1)), atol=1e-15)
    _, angle = qt.to_axis_angle(q[-1])
    # normalised Euler: rotation of 2 atan(|w| dt/2) per step about z
    assert abs(angle - 100 * 2 * np.arctan(0.4 * 0.01 / 2)) < 1e-9
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)


@settings(max_examples=30)
@given(inertia, vec3, vec3, arrays(float, 4, elements=st.floats(-1, 1)).filter(
    lambda v: np.linalg.norm(v) > 0.1))
def test_stacked_constraint_4_3_4_reproduces_one_step(J, w, tau, q):
    dt = 0.05
    q1 = qt.normalize(q)
    F, y = dyn.dynamics_constraint(J, q1, w, dt)
    w_next = dyn.step_rate(J, w, tau, dt)
    q_next = dyn.step_attitude(q1, w_next, dt, normalize=False)
    z = np.concatenate([tau, w_next, q_next])
    np.testing.assert_allclose(F @ z, y, atol=1e-10)
    assert np.linalg.matrix_rank(F) == 7


@given(inertia, vec3, vec3)
def test_casadi_twin_agrees(J, w, tau):
    got = np.array(ca.DM(dyn.step_rate_ca(J, ca.DM(w), ca.DM(tau), 0.1))).ravel()
    np.testing.assert_allclose(got, dyn.step_rate(J, w, tau, 0.1), atol=1e-12)


def test_bad_inertia_is_rejected():
    import pytest

    with pytest.raises(ValueError):
        dyn.euler_rate(np.array([1.0, 0.0, 1.0]), np.zeros(3), np.zeros(3))
