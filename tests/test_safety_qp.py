"""The cost structure of the crowd method's safety QP (issue 15: "built once and updated,
warm-started"), tested by counts and by cross-checks, never by timings:

- :func:`trajopt.backends.osqp.setup` sets OSQP up with one factorisation (osqp 1.0-1.1's
  own ``setup`` factorises a second time when ``rho`` is a setting) and gives the same
  answers as osqp's own path, on a fresh set-up and on an update of the values;
- the registry's OSQP session sets up once per sparsity pattern and only updates the
  values after that;
- on the 3D antipodal crowd the layer solves at most one QP per step (before the step
  polytope's cap was in the first round, four answers in five left the ball and were
  solved again: 104 QPs for 76 steps at N = 32);
- the crowd's one neighbour search per step, shared by the right-hand rule and the layer,
  gives exactly the steps of the layer's own search;
- the connected components built without scipy's COO path equal scipy's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

import trajopt
from trajopt.backends import open_session
from trajopt.backends import osqp as osqp_backend
from trajopt.io.loader import parse_data
from trajopt.safety.positions import SafetyFilter, _components

SETTINGS = {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20000,
            "rho": 1.0, "polishing": False}


def random_qp(rng: np.random.Generator, n: int = 12, m: int = 20):
    """A strictly convex QP with box-bounded rows: (P upper CSC, q, A CSC, l, u)."""
    M = rng.normal(size=(n, n))
    P = sp.csc_matrix(np.triu(M @ M.T + n * np.eye(n)))
    A = sp.random(m, n, density=0.3, random_state=rng, format="csc") + sp.eye(m, n,
                                                                             format="csc")
    A = sp.csc_matrix(A)
    A.sort_indices()
    q = rng.normal(size=n)
    lo = -rng.uniform(0.1, 1.0, m)
    return P, q, A, lo, lo + rng.uniform(0.1, 2.0, m)


def reference(P, q, A, lo, hi) -> np.ndarray:
    """osqp's own setup and solve (the path with the second factorisation)."""
    s = osqp.OSQP(algebra="builtin")
    s.setup(P, q, A, lo, hi, **SETTINGS)
    return np.array(s.solve(raise_error=False).x)


def test_setup_factorises_once_and_matches_osqp(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(0)
    P, q, A, lo, hi = random_qp(rng)
    want = reference(P, q, A, lo, hi)
    want2 = reference(P, -q, A, lo - 0.5, hi)

    def no_setup(*args, **kwargs):
        raise AssertionError("osqp.OSQP.setup (which factorises twice) was called")

    if osqp_backend.can_set_up_once(osqp.OSQP()):
        monkeypatch.setattr(osqp.OSQP, "setup", no_setup)
    # else (osqp 1.0.0, the lowest bound): setup falls back to osqp's own; same answers
    session = open_session("osqp", SETTINGS)
    got = session.solve_qp(P, q, A, lo, hi)
    assert got.status.ok
    np.testing.assert_allclose(got.x, want, atol=1e-6)
    # same pattern, new values: an update of the one set-up, same answer as a fresh solve
    got2 = session.solve_qp(P, -q, A, lo - 0.5, hi)
    np.testing.assert_allclose(got2.x, want2, atol=1e-6)
    assert (session.setups, session.updates) == (1, 1)
    assert session.iterations > 0 and session.last_y is not None
    assert session.last_y.shape == (A.shape[0],)


def test_new_pattern_sets_up_again_and_old_values_do_not_leak() -> None:
    rng = np.random.default_rng(1)
    a, b = random_qp(rng), random_qp(rng, n=12, m=15)
    session = open_session("osqp", SETTINGS)
    for prog in (a, b, a):
        np.testing.assert_allclose(session.solve_qp(*prog).x, reference(*prog), atol=1e-6)
    assert (session.setups, session.updates) == (3, 0)


def crowd3d(n: int):
    gen = {"kind": "antipodal", "n": n, "dim": 3, "radius": 0.09, "safety": 0.01,
           "spacing_radii": 3, "speed": 1.0, "max_step": 0.045}
    return parse_data({"family": "positions", "generate": gen}, Path(f"crowd3d_{n}.toml"))


@pytest.mark.parametrize("lateral", [0.0, 2.0])
def test_3d_crowd_solves_at_most_one_qp_per_step(lateral: float) -> None:
    """With the sidestep weighed 3x a slow-down (``lateral_weight_3d = 2``, the 3D
    default before) most answers left the ball without a step polytope: 104 QPs (each a
    new OSQP set-up) for 76 steps at N = 32. The cap facets in the first round make it at
    most one set-up and one solve per step."""
    p = crowd3d(32)
    r = trajopt.solve(p, "crowd", lateral_weight_3d=lateral)
    st = r.stats
    assert r.summary["status"] == "reached" and r.summary["collisions"] == 0
    assert st["safety_qp_setups"] <= st["safety_qp_solves"] <= st["steps"]
    assert st["safety_qp_iterations"] <= 200 * st["safety_qp_solves"]


def test_lateral_weight_3d_is_the_3d_weight() -> None:
    """In 3D the layer weighs sidesteps by ``lateral_weight_3d``; ``lateral_weight`` (2D)
    changes nothing there."""
    p = crowd3d(11)
    base = trajopt.solve(p, "crowd")
    same = trajopt.solve(p, "crowd", lateral_weight=7.0)
    other = trajopt.solve(p, "crowd", lateral_weight_3d=2.0)
    np.testing.assert_array_equal(base.x, same.x)
    assert base.x.shape != other.x.shape or not np.array_equal(base.x, other.x)


@pytest.mark.parametrize("dim", [2, 3])
def test_shared_neighbour_search_gives_the_layers_own_steps(dim: int) -> None:
    """``filter(x, u, near)`` with the pairs of a wider search (the crowd's look-ahead)
    returns exactly what the layer's own k-d tree search gives, step after step."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(dim)
    n = 40
    x = np.array([p for p in rng.uniform(-0.8, 0.8, (400, dim))])
    keep = [0]
    for k in range(1, len(x)):   # a dense team: >= 2 r apart, many pairs within reach
        if len(keep) < n and np.linalg.norm(x[keep] - x[k], axis=1).min() >= 0.2:
            keep.append(k)
    x = x[keep]
    radii = np.full(len(x), 0.09)
    step = np.full(len(x), 0.045)
    own, shared = SafetyFilter(radii, step), SafetyFilter(radii, step)
    xa = xb = x
    for _ in range(8):
        u_des = -xa * 0.2 + rng.normal(scale=0.02, size=xa.shape)
        near = cKDTree(xb).query_pairs(3 * own.reach(), output_type="ndarray")
        ua, ub = own.filter(xa, u_des), shared.filter(xb, u_des, near)
        np.testing.assert_array_equal(ua, ub)
        xa, xb = xa + ua, xb + ub
    assert own.stats["qp_solves"] > 0


@pytest.mark.parametrize("seed", range(5))
def test_components_match_scipy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 60))
    m = int(rng.integers(0, 2 * n))
    ij = np.sort(rng.integers(0, n, (m, 2)), axis=1)
    ij = ij[ij[:, 0] < ij[:, 1]]
    got = _components(ij, n)
    want = connected_components(sp.coo_matrix((np.ones(len(ij)), (ij[:, 0], ij[:, 1])),
                                              shape=(n, n)), directed=False)[1]
    # the same partition (labels may be numbered alike; compare as partitions)
    assert len(got) == n
    same_got = got[:, None] == got[None, :]
    same_want = want[:, None] == want[None, :]
    np.testing.assert_array_equal(same_got, same_want)
