"""The fast twins added for issue #5 equal the plain forms they replace, bit for bit where
the relax method's answers depend on it.

* ``attitudes_qcac.ProgramBuilder.build`` (the one Q-CAC program) == the program stacked
  block by block from its docstring (same A entries, pattern and order, b, q, P, cones);
* ``attitudes_consensus.sdp_program`` == the SDP stacked block by block as sparse matrices
  (the construction it replaced, written out here from its docstring);
* ``backends.csc_from_dense`` == ``scipy.sparse.csc_matrix``; ``backends.upper_triangle``
  == ``scipy.sparse.triu``; ``quaternion.cross`` == ``np.cross``;
* ``attitudes_cones.ConeGeometry`` (all cones, all frames at once) == the per-cone
  ``obstacle_vector`` / ``active_cones`` / the per-frame cone margins;
* the backend registry asks a solver's availability once and still refuses a missing one.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import trajopt
from trajopt import backends
from trajopt.backends import Backend, csc_from_dense, smat, svec, svec_operator, upper_triangle
from trajopt.core.errors import SolverNotFound
from trajopt.families.attitudes import ConeSpec
from trajopt.formulations import attitudes_cones as cones
from trajopt.formulations import attitudes_consensus as ac
from trajopt.formulations import attitudes_qcac as aq
from trajopt.io.loader import load
from trajopt.maths import qcac as qcac_math
from trajopt.maths import quaternion as qt
from trajopt.metrics.attitudes import min_cone_margin
from trajopt.models import dynamics as dyn

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
J = np.array([1.2, 1.0, 0.8])


def same_csc(a: sp.csc_matrix, b: sp.csc_matrix) -> None:
    assert a.shape == b.shape
    np.testing.assert_array_equal(a.indptr, b.indptr)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.data, b.data)


def same_program(a, b) -> None:
    same_csc(a.A, b.A)
    same_csc(a.P, b.P)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.b, b.b)
    assert a.cones == b.cones


def unit(rng, d):
    v = rng.normal(size=d)
    return v / np.linalg.norm(v)


# -- the per-step programs ---------------------------------------------------------------
def _written_out(J: np.ndarray, q_next: np.ndarray, w: np.ndarray, q_goal: np.ndarray,
                 cones: list, dt: float, max_rate: float, max_torque: float,
                 weight: float, cone_form: str = "soc", mu_margin: float = 0.1,
                 separations: list[tuple[np.ndarray, float]] = ()):
    """The Q-CAC program stacked block by block from attitudes_qcac's docstring (the
    construction ProgramBuilder replaced; the oracle of the test below)."""
    F, y = dyn.dynamics_constraint(J, q_next, w, dt)
    q_goal = -q_goal if q_goal @ q_next < 0 else q_goal
    A_rows: list[np.ndarray] = [F]
    b_rows: list[np.ndarray] = [y]
    cone_list: list[tuple[str, int]] = [("zero", 7)]
    box = np.zeros((12, aq.N_VARS))
    box[0:3, 3:6] = np.eye(3)
    box[3:6, 3:6] = -np.eye(3)
    box[6:9, 0:3] = np.eye(3)
    box[9:12, 0:3] = -np.eye(3)
    A_rows.append(box)
    b_rows.append(np.r_[np.full(6, max_rate), np.full(6, max_torque)])
    cone_list.append(("nonneg", 12))
    for c in cones:
        At = qcac_math.attitude_cone_matrix(c.camera, c.obstacle, c.angle)
        mu = qcac_math.attitude_cone_shift(c.angle, mu_margin)
        if cone_form == "soc":
            a, b = qcac_math.attitude_cone_soc_rows(At, mu)
            rows = np.zeros((5, aq.N_VARS))
            rows[:, 6:10] = a
            A_rows.append(rows)
            b_rows.append(b)
            cone_list.append(("soc", 5))
        else:
            F0, Fs = qcac_math.attitude_cone_lmi_terms(At, mu)
            # F0 + Σ q_k F_k ⪰ 0  ->  -Σ q_k svec(F_k) + s = svec(F0), s ∈ PSD(5)
            op = svec_operator([(Fk, 6 + k) for k, Fk in enumerate(Fs)], aq.N_VARS, 5)
            A_rows.append(-op)
            b_rows.append(svec(F0))
            cone_list.append(("psd", 5))
    if separations:
        rows = np.zeros((2 * len(separations), aq.N_VARS))
        b = np.empty(2 * len(separations))
        for k, (q_o, angle) in enumerate(separations):
            rows[2 * k, 6:10], rows[2 * k + 1, 6:10] = q_o, -np.asarray(q_o)
            b[2 * k:2 * k + 2] = np.cos(angle / 2)
        A_rows.append(rows)
        b_rows.append(b)
        cone_list.append(("nonneg", len(b)))
    P = np.diag(np.r_[np.full(3, 2 * aq.TORQUE_WEIGHT), np.full(3, 2 * weight), np.full(4, 2.0)])
    q = np.r_[np.zeros(6), -2 * q_goal]
    return backends.ConicProgram(P=sp.csc_matrix(P), q=q, A=sp.csc_matrix(np.vstack(A_rows)),
                        b=np.concatenate(b_rows), cones=cone_list)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["soc", "lmi"]), st.integers(0, 3), st.integers(0, 2),
       st.booleans(), st.booleans(), st.integers(0, 2**31 - 1))
def test_program_builder_equals_the_written_out_program(form, n_cones, n_seps, at_identity,
                                                        at_rest, seed):
    rng = np.random.default_rng(seed)
    dt, rate, torque, weight, mu_margin = rng.uniform(0.05, 1.0, 5)
    q1 = qt.IDENTITY.copy() if at_identity else unit(rng, 4)  # identity: zeros in Π(q)
    w = np.zeros(3) if at_rest else rng.normal(size=3) * 0.05
    goal = unit(rng, 4)
    cs = [aq.Cone(unit(rng, 3), unit(rng, 3), rng.uniform(0.05, 1.5)) for _ in range(n_cones)]
    seps = [(unit(rng, 4), rng.uniform(0.1, 2.0)) for _ in range(n_seps)]
    builder = aq.ProgramBuilder(J, dt, rate, torque, weight, form, mu_margin)
    for _ in range(2):  # the builder is reused step after step
        same_program(builder.build(q1, w, goal, cs, seps),
                     _written_out(J, q1, w, goal, cs, dt, rate, torque, weight, form,
                                  mu_margin, seps))
        goal = -goal  # the sign flip towards q(k+1) as well


def _sdp_by_blocks(p, y, rate_limit, mode, mean):
    """The consensus SDP stacked block by block (the construction sdp_program replaced)."""
    n, nv = len(p), 10 * len(p)
    M = np.einsum("kab,ib->iak", ac._BASIS, y)

    def block(i, rows):
        a = np.zeros((rows.shape[0], nv))
        a[:, 10 * i:10 * (i + 1)] = rows
        return a

    blocks, zero = [], []
    if mode == "norm_constraint":
        zero += [block(i, (p[i] @ M[i])[None]) for i in range(n)]
    if mean is not None:
        B = ac._complement(mean)
        tangent = np.eye(4)[None] - np.einsum("ia,ib->iab", p, p)
        zero.append(np.hstack([B.T @ tangent[i] @ M[i] for i in range(n)]))
    if zero:
        a = np.vstack(zero)
        blocks.append(("zero", a.shape[0], a, np.zeros(a.shape[0])))
    for i in range(n):
        blocks.append(("psd", 4, block(i, -np.eye(10)), np.zeros(10)))
        blocks.append(("psd", 4, block(i, np.eye(10)), svec(np.eye(4))))
        soc = np.zeros((5, nv))
        soc[1:] = block(i, -M[i])
        blocks.append(("soc", 5, soc, np.r_[rate_limit / 2, np.zeros(4)]))
    A = sp.vstack([sp.csc_matrix(a) for _, _, a, _ in blocks], format="csc")
    return A, np.concatenate([b for *_, b in blocks]), [(k, s) for k, s, _, _ in blocks]


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 5), st.sampled_from(["normalize", "norm_constraint"]), st.booleans(),
       st.integers(0, 2**31 - 1))
def test_sdp_program_equals_the_block_by_block_program(n, mode, with_mean, seed):
    rng = np.random.default_rng(seed)
    p = qt.normalize(rng.normal(size=(n, 4)))
    y = rng.normal(size=(n, 4))
    y[0] = 0.0  # an agent already in consensus: zero rows and columns appear
    mean = unit(rng, 4) if with_mean else None
    prog = ac.sdp_program(p, y, 0.3, mode, mean)
    A, b, cone_list = _sdp_by_blocks(p, y, 0.3, mode, mean)
    same_csc(prog.A, A)
    np.testing.assert_array_equal(prog.b, b)
    assert prog.cones == cone_list
    same_csc(prog.P, 2 * sp.identity(10 * n, format="csc"))
    np.testing.assert_array_equal(prog.q, -2 * np.tile(svec(np.eye(4)), n))


def test_smat_rows_equals_smat_per_row():
    v = np.random.default_rng(0).normal(size=(6, 10))
    np.testing.assert_array_equal(ac._smat_rows(v), np.array([smat(r) for r in v]))


# -- backend helpers ---------------------------------------------------------------------
@settings(max_examples=80, deadline=None)
@given(st.integers(0, 12), st.integers(1, 12), st.floats(0.0, 1.0), st.integers(0, 2**31 - 1))
def test_csc_from_dense_equals_scipy(m, n, density, seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(m, n)) * (rng.uniform(size=(m, n)) < density)
    A[rng.uniform(size=(m, n)) < 0.1] = -0.0  # negative zeros are dropped too
    same_csc(csc_from_dense(A), sp.csc_matrix(A))


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 12), st.floats(0.0, 1.0), st.booleans(), st.integers(0, 2**31 - 1))
def test_upper_triangle_equals_triu(n, density, explicit_zeros, seed):
    rng = np.random.default_rng(seed)
    P = sp.random(n, n, density=density, format="csc", random_state=rng)
    if explicit_zeros and P.nnz:
        P.data[rng.uniform(size=P.nnz) < 0.3] = 0.0  # stored zeros stay stored
    same_csc(upper_triangle(P), sp.triu(P, format="csc"))
    U = sp.triu(P, format="csc")
    assert upper_triangle(U) is U  # already upper: passed through


def test_upper_triangle_of_non_canonical_input_falls_back_to_triu():
    # a duplicate entry: scipy's triu sums it, so must the helper
    P = sp.csc_matrix((np.array([1.0, 2.0, 3.0]), np.array([0, 0, 1]), np.array([0, 2, 3])),
                      shape=(2, 2))
    assert not P.has_canonical_format
    np.testing.assert_array_equal(upper_triangle(P).toarray(), [[3.0, 0.0], [0.0, 3.0]])


@given(arrays(float, (2, 3), elements=st.floats(-1e3, 1e3)),
       arrays(float, 3, elements=st.floats(-1e3, 1e3)))
def test_cross_equals_numpy_bit_for_bit(a, b):
    np.testing.assert_array_equal(qt.cross(a, b), np.cross(a, b))
    np.testing.assert_array_equal(qt.cross(a[0], b), np.cross(a[0], b))


def test_availability_is_asked_once_and_a_missing_solver_is_refused():
    asked = []

    def available():
        asked.append(1)
        return False

    fake = Backend(name="zz_fake", kind="conic", cones=frozenset({"soc"}),
                   available=available, solve=lambda prog, opts: None)
    backends.register(fake)
    try:
        for _ in range(3):
            with pytest.raises(SolverNotFound, match="not installed"):
                backends.get_backend("zz_fake", kind="conic")
        assert "zz_fake" not in [b.name for b in backends.backends("conic")]
        assert len(asked) == 1
    finally:
        backends._REGISTRY.pop("zz_fake")
        backends._AVAILABLE.pop("zz_fake", None)
    with pytest.raises(SolverNotFound, match="does not accept psd"):
        backends.get_backend("superscs", kind="conic", cones=["psd"])
    assert backends.get_backend("clarabel", kind="conic", cones=["psd"]).name == "clarabel"


# -- cones as arrays ---------------------------------------------------------------------
def _every_kind():
    """4.5.5 (plumes) plus a same-frame camera cone, an inertial one and an attitude one."""
    p = load(PROBLEMS / "att_4_5_5_consensus_plumes.toml")
    extra = (ConeSpec(kind="camera", i=0, camera=0, j=1, source=0, angle=0.4),
             ConeSpec(kind="inertial", i=1, camera=0, vector=np.array([0.0, 0.6, 0.8]),
                      angle=0.5),
             ConeSpec(kind="attitude", i=2, camera=-1, j=0, angle=0.7))
    return dataclasses.replace(p, cones=p.cones + extra)


def _margins_one_by_one(p, q):
    """Cone margins the way the relax method computed them before (one cone at a time)."""
    out = np.full(len(p.cones), np.inf)
    for k, cone in enumerate(p.cones):
        if cone.kind == "attitude":
            out[k] = float(qt.angle_between(q[cone.i], q[cone.j])) - cone.angle
            continue
        y = cones.obstacle_vector(p, cone, q)
        if y is not None:
            cam = qt.rotate(q[cone.i], p.spacecraft[cone.i].cameras[cone.camera])
            out[k] = np.arccos(np.clip(cam @ y, -1.0, 1.0)) - cone.angle
    return out


@pytest.mark.parametrize("name", ["att_4_5_4_dynamic_avoidance", "att_4_5_2_avoid_same_frame",
                                  "every_kind"])
def test_cone_geometry_equals_the_per_cone_functions(name):
    p = _every_kind() if name == "every_kind" else load(PROBLEMS / f"{name}.toml")
    geo = cones.geometry(p)
    assert cones.geometry(p) is geo  # built once per problem
    rng = np.random.default_rng(7)
    frames = qt.normalize(rng.normal(size=(40, p.n, 4)))
    batched = geo.margins(frames)
    assert batched.shape == (40, len(p.cones))
    seen_active = seen_inactive = False
    for q, row in zip(frames, batched, strict=True):
        ref = _margins_one_by_one(p, q)
        np.testing.assert_allclose(row, ref, rtol=0, atol=1e-13)
        np.testing.assert_allclose(cones.cone_margins(p, q), ref, rtol=0, atol=1e-13)
        seen_active |= bool(np.isfinite(ref).any())
        seen_inactive |= bool(np.isinf(ref).any())
        for inflate in (1.0, 2.5):
            lists = geo.active(q, inflate)
            for i in range(p.n):
                want = cones.active_cones(p, q, i, inflate)
                assert [c for c, _ in lists[i]] == [c for c, _ in want]
                for (_, y), (_, y_ref) in zip(lists[i], want, strict=True):
                    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-13)
    assert seen_active and (seen_inactive or name != "att_4_5_4_dynamic_avoidance")


def test_min_cone_margin_is_the_smallest_per_frame_margin():
    p = dataclasses.replace(load(PROBLEMS / "att_4_5_4_dynamic_avoidance.toml"), max_steps=30)
    r = trajopt.solve(p, "relax")
    fine = np.concatenate([np.linspace(r.t[k], r.t[k + 1], 4, endpoint=False)
                           for k in range(len(r.t) - 1)] + [r.t[-1:]])
    want = min(float(_margins_one_by_one(p, q).min()) for q in r(fine))
    assert min_cone_margin(r) == pytest.approx(want, abs=1e-13)
    assert np.isfinite(want)
