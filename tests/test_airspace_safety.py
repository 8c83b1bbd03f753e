"""The tangent-plane safety layer of the sphere family (trajopt/safety/sphere.py): its
lemmas, its 2-variable QP against a general solver, and property tests that a filtered
step keeps every separation on the great-circle arcs, judged by a dense-sampling checker
that shares no code with the layer or the metrics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from trajopt.safety import sphere as ss


# -- an independent checker: dense great-circle samples, plain numpy -------------------------
def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _arc(a, b, m):
    """Samples (m + 1, ..., 3) of the shorter arcs a -> b at constant angular speed."""
    dot = np.clip(np.sum(a * b, -1), -1, 1)
    w = np.arccos(dot)
    s = np.linspace(0, 1, m + 1).reshape(-1, *([1] * w.ndim))
    t = b - dot[..., None] * a
    tn = np.linalg.norm(t, axis=-1, keepdims=True)
    t = np.where(tn > 1e-15, t / np.maximum(tn, 1e-300), 0.0)
    return a * np.cos(s * w)[..., None] + t * np.sin(s * w)[..., None]


def min_arc_angles(x0, x1, m=400):
    """Smallest angle between any two vehicles over the step x0 -> x1 (n, 3), sampled."""
    pts = _arc(x0, x1, m)                                   # (m+1, n, 3)
    dots = np.einsum("sid,sjd->sij", pts, pts)
    n = x0.shape[0]
    dots[:, np.arange(n), np.arange(n)] = -1
    return np.arccos(np.clip(dots.max(axis=0), -1, 1))      # (n, n)


def cluster(rng, n, beta, spread):
    """n unit vectors near the north pole, pairwise >= beta apart (some exactly beta)."""
    pts = [np.array([0.0, 0.0, 1.0])]
    while len(pts) < n:
        if rng.uniform() < 0.5:  # exactly beta from a random earlier vehicle
            a = pts[rng.integers(len(pts))]
            t = _unit(np.cross(a, rng.normal(size=3)))
            q = a * np.cos(beta) + t * np.sin(beta)
        else:
            q = _unit(np.array([*rng.normal(size=2) * spread, 1.0]))
        if all(np.arccos(np.clip(q @ p, -1, 1)) >= beta * (1 - 1e-12) for p in pts):
            pts.append(q)
    return np.array(pts)


# -- lemmas ----------------------------------------------------------------------------------
@given(st.integers(0, 10_000), st.floats(0.0, 0.99))
def test_cap_is_convex_on_arcs(seed, c):
    """Lemma 1: two points of the cap n·z >= c (c >= 0) keep the arc between them in it."""
    rng = np.random.default_rng(seed)
    n = _unit(rng.normal(size=3))
    pts = []
    while len(pts) < 2:
        z = _unit(rng.normal(size=3))
        if z @ n >= c:
            pts.append(z)
    arc = _arc(pts[0], pts[1], 200)
    assert (arc @ n >= c - 1e-12).all()


@given(st.integers(0, 10_000), st.floats(1e-3, 1.5))
def test_separated_caps_keep_the_angle(seed, beta):
    """Lemma 2: n·p >= sin(β/2) and n·q <= -sin(β/2) imply angle(p, q) >= β."""
    rng = np.random.default_rng(seed)
    n = _unit(rng.normal(size=3))
    s = np.sin(beta / 2)
    p = q = None
    while p is None or q is None:
        z = _unit(rng.normal(size=3) + 2 * rng.uniform() * n * rng.choice([-1, 1]))
        if z @ n >= s and p is None:
            p = z
        elif z @ n <= -s and q is None:
            q = z
    assert np.arccos(np.clip(p @ q, -1, 1)) >= beta - 1e-12


def test_bisector_puts_the_current_pair_on_its_caps():
    rng = np.random.default_rng(1)
    x = cluster(rng, 2, 0.05, 0.1)
    c = ss.build_constraints(x, np.array([[0, 1]]), np.array([0.05]), [], 0.01)
    th = np.arccos(x[0] @ x[1])
    assert c.normal[0] @ x[0] == pytest.approx(np.sin(th / 2), abs=1e-15)
    assert c.normal[1] @ x[1] == pytest.approx(np.sin(th / 2), abs=1e-15)


def test_cone_hemisphere_contains_the_vehicle_and_excludes_the_cone():
    rng = np.random.default_rng(2)
    axis = _unit(rng.normal(size=3))
    half = 0.2
    t = _unit(np.cross(axis, rng.normal(size=3)))
    x = (axis * np.cos(half + 0.01) + t * np.sin(half + 0.01))[None]
    c = ss.build_constraints(x, np.zeros((0, 2), int), np.zeros(0), [(axis, half)], 0.02)
    m = c.normal[0]
    assert m @ x[0] == pytest.approx(np.sin(0.01), abs=1e-12)
    z = _unit(rng.normal(size=(20000, 3)))
    inside = np.arccos(np.clip(z @ axis, -1, 1)) < half
    assert (z[inside] @ m <= 1e-12).all()


# -- the 2-variable QP ------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(st.integers(0, 100_000), st.integers(1, 6))
def test_qp2_is_the_exact_minimiser(seed, m):
    """Against SLSQP on random feasible instances (0 strictly feasible, as for hemispheres
    and caps the vehicle is inside): feasible, and no worse than the general solver."""
    rng = np.random.default_rng(seed)
    r = 1.0
    vn = rng.normal(size=2) * rng.uniform(0.2, 1.5)
    vn *= min(1.0, r / np.linalg.norm(vn))
    A = rng.normal(size=(m, 2))
    b = rng.uniform(0.0, 0.8, size=m)
    v, found = ss.solve_qp2(vn[None], A[None], b[None], np.ones((1, m), bool), r)
    assert found[0]
    v = v[0]
    assert (A @ v <= b + 1e-9).all() and v @ v <= r * r * (1 + 1e-9)
    cons = [{"type": "ineq", "fun": lambda z: b - A @ z},
            {"type": "ineq", "fun": lambda z: r * r - z @ z}]
    ref = minimize(lambda z: (z - vn) @ (z - vn), np.zeros(2), constraints=cons,
                   method="SLSQP", options={"ftol": 1e-12, "maxiter": 500})
    if ref.success:
        assert (v - vn) @ (v - vn) <= ref.fun + 1e-7


def test_qp2_single_constraint_is_the_projection():
    vn = np.array([[1.0, 0.0]])
    A = np.array([[[1.0, 0.0]]])
    v, _ = ss.solve_qp2(vn, A, np.array([[0.25]]), np.ones((1, 1), bool), 2.0)
    assert np.allclose(v, [[0.25, 0.0]])


# -- one filtered step keeps the separation on the arcs ---------------------------------------
@settings(max_examples=80, deadline=None)
@given(st.integers(0, 100_000), st.integers(2, 9), st.floats(0.002, 0.1),
       st.floats(0.05, 1.0), st.floats(0.0, 1.5), st.booleans())
def test_filtered_step_keeps_every_separation_on_the_arcs(seed, n, beta, step_frac, turn,
                                                          with_cone):
    rng = np.random.default_rng(seed)
    delta = beta * step_frac
    x = cluster(rng, n, beta, 2 * beta)
    cones = []
    if with_cone:  # a cone just beside the cluster
        far = _unit(x.mean(0) + rng.normal(size=3) * 3 * beta)
        half = float(np.arccos(np.clip(x @ far, -1, 1)).min()) - 1.5 * delta
        if half > 0:
            cones.append((far, half))
    # nominal steps: anything tangent with |u| <= tan δ, often straight at a neighbour
    u = rng.normal(size=(n, 3))
    u -= np.sum(u * x, 1, keepdims=True) * x
    u = _unit(u) * np.tan(delta) * rng.uniform(0, 1, size=(n, 1))
    pairs = ss.pairs_in_reach(x, beta + 2 * delta)
    c = ss.build_constraints(x, pairs, np.full(len(pairs), beta), cones, delta)
    x1, stats, _ = ss.filter_steps(x, u, c, delta, turn=turn)
    assert np.allclose(np.linalg.norm(x1, axis=1), 1)
    steps = np.arccos(np.clip(np.sum(x * x1, 1), -1, 1))
    assert steps.max() <= delta * (1 + 1e-9) + 1e-12
    th = min_arc_angles(x, x1)
    assert th[~np.eye(n, dtype=bool)].min() >= beta - 1e-9
    for axis, half in cones:
        arc = _arc(x, x1, 400)
        assert np.arccos(np.clip(arc @ axis, -1, 1)).min() >= half - 1e-9


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 100_000), st.integers(3, 8))
def test_many_filtered_steps_head_on_stay_separated(seed, n):
    """Vehicles aimed at each other's places for 60 steps (the hardest case for a safety
    layer): the separation holds on every arc."""
    rng = np.random.default_rng(seed)
    beta, delta = 0.05, 0.01
    x = cluster(rng, n, beta, 1.5 * beta)
    goals = x[rng.permutation(n)]
    for _ in range(60):
        u = goals - x
        u -= np.sum(u * x, 1, keepdims=True) * x
        nrm = np.linalg.norm(u, axis=1, keepdims=True)
        u = np.where(nrm > np.tan(delta), u / np.maximum(nrm, 1e-300) * np.tan(delta), u)
        pairs = ss.pairs_in_reach(x, beta + 2 * delta)
        c = ss.build_constraints(x, pairs, np.full(len(pairs), beta), [], delta)
        x1, _, _ = ss.filter_steps(x, u, c, delta, turn=0.7)
        th = min_arc_angles(x, x1, 100)
        assert th[~np.eye(n, dtype=bool)].min() >= beta - 1e-9
        x = x1


def test_pairs_in_reach_matches_brute_force():
    rng = np.random.default_rng(5)
    x = _unit(rng.normal(size=(300, 3)))
    reach = 0.2
    got = {tuple(p) for p in ss.pairs_in_reach(x, reach)}
    th = np.arccos(np.clip(x @ x.T, -1, 1))
    want = {(i, j) for i in range(300) for j in range(i + 1, 300) if th[i, j] < reach}
    assert want <= got
    assert all(th[i, j] < reach + 1e-6 for i, j in got)
