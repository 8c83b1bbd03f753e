"""The crowd method's per-step work, vectorised (issue 15, goal 2: wall time against
ORCA), checked against straightforward references -- never by timings:

- the connected components by pointer jumping equal scipy's, labelled by their smallest
  vehicle, on adversarial graphs (long paths numbered backwards, stars, isolated vehicles);
- the QP's A built straight in CSC equals a column-by-column construction from the rows
  (explicit zeros kept), for pair rows with one or two vehicles and cap / whole step
  polytopes;
- the step polytope's cap facets alone are the whole polytope's columns, bit for bit;
- the 2D objective's written-out blocks are the general formula's numbers;
- the layer's steps on random dense teams equal those of the same layer built with the
  references (scipy components, a COO matrix, the whole polytope sliced), step after step;
- the crowd's look-ahead equals a loop over every pair with the rule as first written
  (``rel . (v_i - v_j) > 0``), and a crowd step equals the layer's own neighbour search;
- in 3D the crowd's layer runs OSQP without scaling at tolerance 1e-3, in 2D (and for
  relax) with the layer's defaults.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components

import trajopt.safety.positions as spos
from trajopt.families.positions import consensus_targets
from trajopt.io.loader import parse_data
from trajopt.planners.positions_crowd import DEFAULTS, QP_SETTINGS_3D, _Crowd
from trajopt.safety.local import ICO_NORMALS, POLYGON_SIDES, step_polytope
from trajopt.safety.positions import (
    CAP_FACETS,
    QP_SETTINGS,
    SafetyFilter,
    _components,
    _ConstraintMatrix,
)

FAST = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


def crowd(kind: str, n: int, dim: int):
    gen = {"kind": kind, "n": n, "dim": dim, "radius": 0.09, "safety": 0.01,
           "spacing_radii": 3, "speed": 1.0, "max_step": 0.045}
    if kind == "random_swap":
        gen["seed"] = 0
    return parse_data({"family": "positions", "generate": gen}, Path(f"c_{kind}_{n}.toml"))


def dense_team(rng: np.random.Generator, n: int, dim: int, gap: float = 0.18
               ) -> np.ndarray:
    """Up to n points in a small box, pairwise >= gap apart (many in contact)."""
    pts = [rng.uniform(-0.5, 0.5, dim)]
    for p in rng.uniform(-0.5, 0.5, (40 * n, dim)):
        if len(pts) == n:
            break
        if np.linalg.norm(np.array(pts) - p, axis=1).min() >= gap:
            pts.append(p)
    return np.array(pts)


# -- components ------------------------------------------------------------------------
@st.composite
def graphs(draw):
    n = draw(st.integers(1, 60))
    kind = draw(st.sampled_from(["random", "path", "star", "empty"]))
    perm = np.array(draw(st.permutations(range(n))))
    if kind == "random":
        m = draw(st.integers(0, 2 * n))
        e = np.array(draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)),
                                   min_size=m, max_size=m)), int).reshape(-1, 2)
    elif kind == "path":  # the worst case of naive label propagation, numbered at random
        e = np.stack([perm[:-1], perm[1:]], axis=1)
    elif kind == "star":
        e = np.stack([np.full(n - 1, perm[-1]), perm[:-1]], axis=1)
    else:
        e = np.zeros((0, 2), int)
    e = np.sort(e, axis=1)
    return n, e[e[:, 0] < e[:, 1]]


@FAST
@given(graphs())
def test_components_by_pointer_jumping_are_scipys(g) -> None:
    n, ij = g
    got = _components(ij, n)
    want = connected_components(sp.coo_matrix((np.ones(len(ij)), (ij[:, 0], ij[:, 1])),
                                              shape=(n, n)), directed=False)[1]
    np.testing.assert_array_equal(got[:, None] == got[None, :], want[:, None] == want[None, :])
    # each component is labelled by its smallest vehicle
    for c in np.unique(got):
        assert c == np.flatnonzero(got == c).min()


# -- the QP's matrix -------------------------------------------------------------------
def matrix_by_columns(ca_col, cb_col, ca, cb, C, owner, na, dim) -> sp.csc_matrix:
    """The straightforward construction: every entry appended to its column, then each
    column's rows sorted."""
    cols: list[list[tuple[int, float]]] = [[] for _ in range(na * dim)]
    for r in range(len(ca_col)):
        for k in range(dim):
            cols[ca_col[r] * dim + k].append((r, ca[r, k]))
            if cb_col[r] >= 0:
                cols[cb_col[r] * dim + k].append((r, cb[r, k]))
    for t in range(len(owner)):
        for k in range(dim):
            cols[owner[t] * dim + k].append((len(ca_col) + t, C[t, k]))
    indptr, indices, data = [0], [], []
    for c in cols:
        c.sort()
        indices += [r for r, _ in c]
        data += [v for _, v in c]
        indptr.append(len(indices))
    return sp.csc_matrix((np.array(data, float), np.array(indices, np.int32),
                          np.array(indptr, np.int32)), shape=(len(ca_col) + len(owner),
                                                              na * dim))


@FAST
@given(st.integers(0, 10**6), st.sampled_from([2, 3]))
def test_constraint_matrix_is_the_column_by_column_construction(seed: int, dim: int) -> None:
    rng = np.random.default_rng(seed)
    na = int(rng.integers(1, 25))
    nr = int(rng.integers(0, 3 * na))
    a = rng.integers(0, na, nr)
    b = rng.integers(0, na, nr)
    b = np.where((b == a) | (rng.random(nr) < 0.2), -1, b)  # one-vehicle rows too
    ca, cb = rng.normal(size=(nr, dim)), rng.normal(size=(nr, dim))
    ca[rng.random((nr, dim)) < 0.1] = 0.0  # explicit zeros stay
    cb[b < 0] = 0.0
    # cap rows for some vehicles, the whole polytope for others (each vehicle's together)
    m_cap, m_full = len(CAP_FACETS[dim]), (POLYGON_SIDES if dim == 2 else len(ICO_NORMALS))
    which = rng.permutation(na)
    part = np.sort(which[: int(rng.integers(0, na + 1))])
    full = np.sort(which[len(part): len(part) + int(rng.integers(0, na - len(part) + 1))])
    owner = np.r_[np.repeat(part, m_cap), np.repeat(full, m_full)].astype(int)
    rank = np.r_[np.tile(np.arange(m_cap), len(part)), np.tile(np.arange(m_full), len(full))]
    C = rng.normal(size=(len(owner), dim))
    got = _ConstraintMatrix(a, b, ca, cb, na, dim).matrix(C, owner, rank.astype(int))
    want = matrix_by_columns(a, b, ca, cb, C, owner, na, dim)
    assert got.shape == want.shape
    np.testing.assert_array_equal(got.indptr, want.indptr)
    np.testing.assert_array_equal(got.indices, want.indices)
    np.testing.assert_array_equal(got.data, want.data)


# -- the step polytope and the objective -----------------------------------------------
@FAST
@given(st.integers(0, 10**6), st.sampled_from([2, 3]))
def test_cap_facets_are_the_whole_polytopes_columns(seed: int, dim: int) -> None:
    rng = np.random.default_rng(seed)
    e = rng.normal(size=(int(rng.integers(1, 30)), dim))
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    e[rng.random(len(e)) < 0.2] = 0.0  # any orientation
    if dim == 3:
        e[rng.random(len(e)) < 0.2] = [0.0, 0.0, 1.0]  # the reflection's fixed point
    whole, h = step_polytope(e)
    for facets in (CAP_FACETS[dim], np.arange(whole.shape[1])):
        part, h2 = step_polytope(e, facets)
        np.testing.assert_array_equal(part, whole[:, facets])
        assert h2 == h


@pytest.mark.parametrize("seed", range(5))
def test_2d_objective_blocks_are_the_general_formula(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ua = rng.normal(scale=0.03, size=(int(rng.integers(1, 60)), 2))
    ua[rng.random(len(ua)) < 0.1] = 0.0
    ua[rng.random(len(ua)) < 0.1, 1] = 0.0  # axis-aligned: exact zeros off the diagonal
    f = SafetyFilter(np.full(len(ua), 0.09), np.full(len(ua), 0.045), lateral_weight=2.0)
    P, q = f._objective(ua)
    nrm = np.linalg.norm(ua, axis=1)
    g = ua / np.where(nrm > 0, nrm, 1.0)[:, None]
    W = 3.0 * np.eye(2)[None] - 2.0 * g[:, :, None] * g[:, None]
    np.testing.assert_array_equal(q, -np.einsum("nij,nj->ni", W, ua / 0.045).ravel())
    np.testing.assert_array_equal(P.toarray(), np.triu(sp.block_diag(list(W)).toarray()))


# -- the layer against a layer built with the references -------------------------------
class _RefMatrix:
    """The QP's matrix through scipy's COO path (the layer's construction before)."""

    def __init__(self, ca_col, cb_col, ca, cb, na, dim) -> None:
        self.args = (ca_col, cb_col, ca, cb, na, dim)

    def matrix(self, C, owner, rank) -> sp.csc_matrix:
        ca_col, cb_col, ca, cb, na, dim = self.args
        rows, cols, vals = [], [], []
        k = np.arange(dim)
        for r in range(len(ca_col)):
            rows += [r] * dim
            cols += list(ca_col[r] * dim + k)
            vals += list(ca[r])
            if cb_col[r] >= 0:
                rows += [r] * dim
                cols += list(cb_col[r] * dim + k)
                vals += list(cb[r])
        for t in range(len(owner)):
            rows += [len(ca_col) + t] * dim
            cols += list(owner[t] * dim + k)
            vals += list(C[t])
        A = sp.coo_matrix((np.array(vals, float), (np.array(rows, int), np.array(cols, int))),
                          shape=(len(ca_col) + len(owner), na * dim)).tocsc()
        A.sort_indices()
        return sp.csc_matrix((A.data, A.indices.astype(np.int32), A.indptr.astype(np.int32)),
                             shape=A.shape)


def _ref_components(ij: np.ndarray, n: int) -> np.ndarray:
    labels = connected_components(sp.coo_matrix((np.ones(len(ij)), (ij[:, 0], ij[:, 1])),
                                                shape=(n, n)), directed=False)[1]
    first = np.full(labels.max(initial=-1) + 1, n)
    np.minimum.at(first, labels, np.arange(n))
    return first[labels]


def _ref_polytope(directions, facets=None):
    C, h = step_polytope(directions)
    return (C if facets is None else C[:, facets]), h


def _layers_agree(seed: int, dim: int, lateral: float) -> int:
    """Dense teams (many pairs in contact) pushed at each other for several steps: the
    vectorised layer and one built with the straightforward pieces give the same steps,
    bit for bit (the same QPs reach OSQP). Returns the number of QPs solved."""
    rng = np.random.default_rng(seed)
    x = dense_team(rng, int(rng.integers(8, 35)), dim) * 0.6
    n = len(x)
    radii, step = np.full(n, 0.09), np.full(n, 0.045)
    fast = SafetyFilter(radii, step, lateral_weight=lateral)
    ref = SafetyFilter(radii, step, lateral_weight=lateral)
    mp = pytest.MonkeyPatch()
    xa = xb = x
    for _ in range(8):
        to_centre = -xa / np.maximum(np.linalg.norm(xa, axis=1, keepdims=True), 1e-9)
        u_des = 0.045 * to_centre + rng.normal(scale=0.01, size=xa.shape)
        ua = fast.filter(xa, u_des)
        with mp.context() as m:
            m.setattr(spos, "_components", _ref_components)
            m.setattr(spos, "_ConstraintMatrix", _RefMatrix)
            m.setattr(spos, "step_polytope", _ref_polytope)
            ub = ref.filter(xb, u_des)
        np.testing.assert_array_equal(ua, ub)
        xa, xb = xa + ua, xb + ub
    assert fast.stats == ref.stats
    return fast.stats["qp_solves"]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10**6), st.sampled_from([2, 3]), st.sampled_from([0.0, 2.0]))
def test_layer_steps_equal_the_reference_layers(seed: int, dim: int, lateral: float) -> None:
    _layers_agree(seed, dim, lateral)


@pytest.mark.parametrize("dim", [2, 3])
def test_layer_comparison_goes_through_the_qp(dim: int) -> None:
    """The comparison above exercises the QP (not only free steps)."""
    assert sum(_layers_agree(seed, dim, 2.0 if dim == 2 else 0.0) for seed in range(4)) > 0


# -- the crowd's look-ahead and step ---------------------------------------------------
def _closing_by_loop(pl: _Crowd, x: np.ndarray, g: np.ndarray, length: np.ndarray
                     ) -> np.ndarray:
    """The look-ahead as first written, pair by pair."""
    out = np.zeros(len(x), bool)
    v = g * length[:, None]
    for i in range(len(x)):
        for j in range(i + 1, len(x)):
            rel = x[j] - x[i]
            if rel @ rel > pl._ahead ** 2 or rel @ (v[i] - v[j]) <= 0:
                continue
            if rel @ g[i] > 0 and length[i] > 0:
                out[i] = True
            if rel @ g[j] < 0 and length[j] > 0:
                out[j] = True
    return out


@FAST
@given(st.integers(0, 10**6), st.sampled_from([2, 3]))
def test_look_ahead_equals_the_pair_loop(seed: int, dim: int) -> None:
    rng = np.random.default_rng(seed)
    p = crowd("random_swap", 32, dim)
    pl = _Crowd(p, dict(DEFAULTS))
    x = dense_team(rng, 32, dim, gap=0.12) * 2.0
    g = rng.normal(size=x.shape)
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    length = np.where(rng.random(len(x)) < 0.2, 0.0, rng.uniform(0, 0.045, len(x)))
    near = pl.near(x)
    got, sq = pl._closing_ahead(x, g, length, near)
    np.testing.assert_array_equal(got, _closing_by_loop(pl, x, g, length))
    rel = x[near[:, 1]] - x[near[:, 0]]
    np.testing.assert_array_equal(sq, np.einsum("kd,kd->k", rel, rel))


@pytest.mark.parametrize(("kind", "dim"), [("antipodal", 2), ("antipodal", 3),
                                           ("random_swap", 2), ("random_swap", 3)])
def test_crowd_step_equals_the_layers_own_search(kind: str, dim: int) -> None:
    """A crowd step hands the layer only the pairs within its reach (of the wider
    look-ahead search): the steps are those of the layer searching for itself."""
    p = crowd(kind, 32, dim)
    targets = consensus_targets(p.leg(0))
    a, b = _Crowd(p, dict(DEFAULTS)), _Crowd(p, dict(DEFAULTS))
    a.set_targets(targets)
    b.set_targets(targets)
    xa = xb = p.starts.astype(float)
    for _ in range(40):
        xa = a.step(xa)
        xb = xb + b.guard.filter(xb, b.desired(xb), weights=b.weights(xb))
        np.testing.assert_array_equal(xa, xb)
    assert a.guard.stats["qp_solves"] > 0


def test_3d_crowd_layer_settings_and_2d_defaults() -> None:
    """The 3D crowd's layer: no Ruiz scaling, tolerance 1e-3; 2D and relax's layer keep
    the layer's own settings."""
    three = _Crowd(crowd("antipodal", 11, 3), dict(DEFAULTS)).guard.session.settings
    two = _Crowd(crowd("antipodal", 11, 2), dict(DEFAULTS)).guard.session.settings
    plain = SafetyFilter(np.full(2, 0.1), np.full(2, 0.05)).session.settings
    for k, v in QP_SETTINGS_3D.items():
        assert three[k] == v
    for k, v in QP_SETTINGS.items():
        assert two[k] == v and plain[k] == v
    assert "scaling" not in QP_SETTINGS and QP_SETTINGS["eps_abs"] == 3e-4
