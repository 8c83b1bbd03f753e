"""The attitudes NLP's one program per team (issue 27): built once for candidate (cone,
knot) pairs and switched by bounds and parameters, its rows the cone expressions, its
assembled Hessian CasADi's, its vectorised active set the per-cone loop."""

from __future__ import annotations

import unittest.mock as mock

import casadi as ca
import numpy as np
import pytest
from test_attitude_teams import _through_keep_out, general, ring

import trajopt
from trajopt.formulations import attitudes_nlp as fn
from trajopt.formulations import local_hessian
from trajopt.formulations.attitudes_cones import obstacle_vector
from trajopt.io.loader import load
from trajopt.maths import quaternion as qt
from trajopt.planners import attitudes_nlp


def _active_pairs_loop(p, lay, x, inflate):
    """The per-cone, per-knot loop :func:`fn.active_pairs` replaced (its oracle)."""
    out = set()
    for k in range(1, lay.N + 1):
        q = np.array([qt.normalize(x[lay.q[i, k]]) for i in range(p.n)])
        for c, cone in enumerate(p.cones):
            if cone.kind != "plume" or obstacle_vector(p, cone, q, inflate) is not None:
                out.add((c, k))
    return out


def _random_point(lay, rng):
    """A decision vector with random (unnormalised) attitudes and rates."""
    x = rng.normal(size=lay.size)
    x[lay.q] *= rng.uniform(0.5, 2.0, size=lay.q.shape[:2])[..., None]
    return x


@pytest.mark.parametrize("n,keep,seed", [(3, 30, 0), (5, 45, 1), (8, 30, 2), (12, 30, 3)])
@pytest.mark.parametrize("inflate", [1.0, 1.5, 3.0])
def test_vectorised_active_pairs_equal_the_loop_on_random_teams(n, keep, seed, inflate):
    p = ring(n, keep, seed)
    lay = fn.Layout(n=p.n, N=7)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        x = _random_point(lay, rng)
        assert fn.active_pairs(p, lay, x, inflate) == _active_pairs_loop(p, lay, x, inflate)
    x = fn.initial_guess(p, lay, 1.5)  # the slerp guess: many rays near the spheres
    assert fn.active_pairs(p, lay, x, inflate) == _active_pairs_loop(p, lay, x, inflate)


@pytest.mark.parametrize("seed", range(4))
def test_vectorised_active_pairs_equal_the_loop_with_every_cone_kind(seed):
    rng = np.random.default_rng(seed)
    p = general(rng, 4)
    lay = fn.Layout(n=p.n, N=5)
    for inflate in (1.0, 2.0):
        x = _random_point(lay, rng)
        assert fn.active_pairs(p, lay, x, inflate) == _active_pairs_loop(p, lay, x, inflate)


def test_active_pairs_of_non_plume_cones_are_every_knot():
    p = load("problems/att_4_5_2_avoid_same_frame.toml")  # attitude cones only
    lay = fn.Layout(n=p.n, N=5)
    x = _random_point(lay, np.random.default_rng(0))
    assert fn.active_pairs(p, lay, x, 1.5) == {(c, k) for c in range(len(p.cones))
                                               for k in range(1, 6)}


@pytest.mark.parametrize("reach_deg,window", [(0.0, 0), (5.0, 1), (20.0, 3)])
def test_candidates_hold_the_active_pairs_and_grow_with_reach(reach_deg, window):
    p = ring(8, 30, 4)
    lay = fn.Layout(n=p.n, N=12)
    x = fn.initial_guess(p, lay, 1.5)
    cands = fn.candidate_pairs(p, lay, x, 1.5, np.radians(reach_deg), window)
    assert fn.active_pairs(p, lay, x, 1.5) <= cands
    wider = fn.candidate_pairs(p, lay, x, 1.5, np.radians(reach_deg + 10), window + 1)
    assert cands <= wider


def _problems():
    return [ring(5, 30, 3), _through_keep_out(),
            load("problems/att_4_5_2_avoid_same_frame.toml"),
            general(np.random.default_rng(5), 3)]


@pytest.mark.parametrize("which", [0, 1, 2, 3],
                         ids=["plumes", "inertial", "attitude", "every-kind"])
@pytest.mark.parametrize("knot_margin", [True, False])
def test_program_rows_are_the_cone_expressions_and_its_hessian_casadis(which, knot_margin):
    """Every row of the program built once (plume rows from one generic function with the
    geometry as parameters, the others per cone) equals :func:`fn.cone_expr` with the
    margins, extra margins and bands the parameters carry; the Hessian assembled from
    the local ones equals CasADi's Hessian of the whole Lagrangian."""
    p = _problems()[which]
    lay = fn.Layout(n=p.n, N=6)
    h = 1.5
    rng = np.random.default_rng(which)
    m = len(p.cones)
    pairs = {(c, k) for c in range(m) for k in range(1, lay.N + 1) if rng.random() < 0.6}
    slots = {(c, k): 2 for c, k in sorted(pairs)[:2] if k < lay.N}
    prog = fn.Program(p, lay, h, fn.Weights(), knot_margin, pairs, slots)
    margins = rng.uniform(0.0, 0.1, m)
    unbanded = frozenset(c for c in range(m) if rng.random() < 0.3)
    extra = {key: rng.uniform(0.0, 0.05) for key in pairs}
    wider = {key: rng.uniform(0.0, 0.8) for key in pairs if rng.random() < 0.5}
    subs = {key: tuple(sorted(rng.uniform(0.1, 0.9, 2))) for key in slots}
    P = prog.params(margins, unbanded, subs, extra, wider)
    x = _random_point(lay, rng)
    g = np.array(ca.Function("g", [prog.X, prog.P], [prog.nlp["g"]])(x, P)).ravel()
    ref = []
    for c, k in sorted(pairs):
        cone = p.cones[c]
        band = (0.0 if c in unbanded else fn.MISS_BAND) + wider.get((c, k), 0.0)
        for seg, factor in (fn.knot_sweeps(k, lay.N) if knot_margin else [(None, None)]):
            sweep = None
            if knot_margin:
                wj = prog.W[cone.j][seg] if cone.j >= 0 else prog.W[cone.i][seg]
                sweep = (factor * h * prog.W[cone.i][seg], factor * h * wj)
            ref.append(fn.cone_expr(p, cone, prog.Q, k, margins[c] + extra[(c, k)], sweep,
                                    band))
    rows = prog.n_dynamics + len(ref)
    assert prog.row_pairs == [(c, k) for c, k in sorted(pairs)
                              for _ in (fn.knot_sweeps(k, lay.N) if knot_margin else [0])]
    gr = np.array(ca.Function("r", [prog.X], [ca.vertcat(*ref)])(x)).ravel()
    np.testing.assert_allclose(g[prog.n_dynamics:rows], gr, rtol=1e-12, atol=1e-12)
    assert prog.n_g == rows + sum(slots.values())
    lam = rng.normal(size=prog.n_g)
    L = 0.7 * prog.f + ca.dot(ca.DM(lam), prog.nlp["g"])
    H_ref = ca.Function("H", [prog.X, prog.P], [ca.triu(ca.hessian(L, prog.X)[0])])
    H = np.array(ca.densify(prog.hess_lag(x, P, 0.7, lam)))
    Hr = np.array(ca.densify(H_ref(x, P)))
    np.testing.assert_allclose(H, Hr, rtol=1e-9, atol=1e-9 * np.abs(Hr).max())


def test_program_bounds_switch_rows_and_the_start_allowance_fades():
    p = ring(4, 45, 1)
    lay = fn.Layout(n=p.n, N=8)
    pairs = {(c, k) for c in range(len(p.cones)) for k in range(1, 9)}
    prog = fn.Program(p, lay, 1.5, fn.Weights(), True, pairs)
    on = {(0, 1), (0, 2), (3, 8)}
    lbg, ubg = prog.bounds(on, None, {0: 0.2})
    cone = ubg[prog.n_dynamics:]
    assert np.all(lbg[:prog.n_dynamics] == 0) and np.all(ubg[:prog.n_dynamics] == 0)
    for (c, k), ub in zip(prog.row_pairs, cone, strict=True):
        if (c, k) in on:
            assert ub == pytest.approx(0.2 * max(0.0, 1 - (k - 1) / fn.START_KNOTS))
        else:
            assert ub == np.inf


def test_local_hessian_assembly_sums_overlapping_blocks():
    z, par = ca.SX.sym("z", 3), ca.SX.sym("p", 1)
    F = ca.Function("rows", [z, par], [ca.vertcat(z[0] * z[1] ** 2 * par,
                                                  ca.sin(z[2]) * z[0] + z[1] * z[2])])
    HF = local_hessian.local_hessian(F)
    x, lam = ca.SX.sym("x", 6), ca.SX.sym("l", 6)
    idx = np.array([[0, 3, 5], [5, 1, 0], [2, 3, 4]])
    pars = np.array([[2.0, 3.0, -1.0]])
    Z = ca.reshape(x[idx.ravel().tolist()], 3, 3)
    lam_m = ca.reshape(lam, 2, 3)
    H = local_hessian.assemble(6, [(idx, local_hessian.mapped(HF, [Z, pars, lam_m]))])
    L = sum(ca.dot(lam[2 * b:2 * b + 2], F(x[idx[b].tolist()], pars[0, b])) for b in range(3))
    f = ca.Function("f", [x, lam], [ca.densify(H), ca.densify(ca.triu(ca.hessian(L, x)[0]))])
    rng = np.random.default_rng(0)
    for _ in range(3):
        a, b = f(rng.normal(size=6), rng.normal(size=6))
        np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-12, atol=1e-12)


class _Counting:
    """A backend that counts its builds and solves (the planner's only way to Ipopt)."""

    def __init__(self, backend):
        self.backend, self.builds, self.solves = backend, 0, 0

    def build(self, nlp, opts):
        self.builds += 1
        solver = self.backend.build(nlp, opts)
        outer = self

        class _Solver:
            def solve(self, **kw):
                outer.solves += 1
                return solver.solve(**kw)

        return _Solver()


def _counted(problem, **options):
    spies = []
    real = attitudes_nlp.nlp_backend

    def spy(*a, **k):
        spies.append(_Counting(real(*a, **k)))
        return spies[-1]

    with mock.patch.object(attitudes_nlp, "nlp_backend", spy):
        r = trajopt.solve(problem, "nlp", **options)
    return r, sum(s.builds for s in spies), sum(s.solves for s in spies)


def test_the_solver_is_built_once_and_re_solved_over_the_rounds():
    """No cone is seen at the knots at first (active set patched empty): the first plan
    crosses the keep-out, the next rounds switch its rows on; Ipopt is built once and
    solved every round."""
    with mock.patch.object(fn, "active_pairs", lambda *a, **k: set()):
        r, builds, solves = _counted(_through_keep_out(), knots=12, outer_iterations=4,
                                     guess="slerp")
    assert solves == r.stats["rounds"] >= 2
    assert builds == 1 == r.stats["builds"]


def test_a_random_team_is_planned_with_one_build():
    r, builds, solves = _counted(ring(4, 45, 1), knots=16)
    assert r.summary["status"] == "reached", r.summary["message"]
    assert builds == 1 == r.stats["builds"] and solves == r.stats["rounds"]
    assert r.summary["min_cone_margin_deg"] is None or r.summary["min_cone_margin_deg"] >= 0


def test_reach_deg_is_validated():
    with pytest.raises(trajopt.ProblemError) as e:
        trajopt.solve(ring(3, 30, 1), "nlp", reach_deg=-1.0)
    assert "method.nlp.reach_deg" in str(e.value)
