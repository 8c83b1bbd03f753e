"""Issue 17, teams of 20: the closed-form consensus step against the SDP, the
team-vectorised guidance and braking checks against the per-spacecraft functions, and a
whole 20-spacecraft run judged on its continuous motion. Seeds below 100 (the benchmark
reports seeds from 2000)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import trajopt
from trajopt import quaternion as qt
from trajopt.errors import ProblemError
from trajopt.formulations import attitude_consensus as ac
from trajopt.formulations import attitude_cones as planner
from trajopt.loader import parse_data
from trajopt.planners import attitudes_relax as relax


def ring(n: int, keep: float = 30.0, seed: int = 0):
    return parse_data({"family": "attitudes", "name": f"ring{n}",
                       "generate": {"kind": "ring_team", "n": n, "keep_out": keep,
                                    "seed": seed}}, "ring.toml")


def options(**over):
    return {**relax.DEFAULTS, **over}


# -- the closed-form consensus step -------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 7))
def test_closed_form_block_is_the_sdp_minimiser_without_the_mean_constraint(seed, n):
    """Without the mean constraint the SDP separates into one block per agent, and the
    closed form's Λ^i y^i = s_i y^i is its minimiser (a wrong s, e.g. without the rate
    bound, or a wrong direction would differ by far more than the tolerance)."""
    rng = np.random.default_rng(seed)
    p = qt.normalize(rng.normal(size=(n, 4)))
    A = np.ones((n, n)) - np.eye(n)
    law = ac.ConsensusLaw(np.diag(A.sum(1)) - A, np.zeros(n), np.zeros((n, 4)),
                          float(rng.uniform(0.2, 2.0)), None)
    rate, dt = float(rng.uniform(0.05, 2.0)), 1e-3  # dt small: the lazy cap never binds
    lam, y = ac.synthesise(p, law, rate, "normalize")
    v_sdp = np.einsum("iab,ib->ia", lam, y)
    ny = np.linalg.norm(y, axis=1)
    s = np.minimum(1.0, rate / 2 / ny)
    # the SDP (interior point) agrees to its accuracy, ~1e-5 of |Λ y|
    np.testing.assert_allclose(v_sdp, s[:, None] * y, rtol=0,
                               atol=1e-4 * np.linalg.norm(v_sdp, axis=1).max())
    got = ac.closed_form_step(p, law, dt, rate)
    np.testing.assert_allclose(got, qt.normalize(p - dt * s[:, None] * y), atol=1e-12)


@pytest.mark.parametrize("n,seed", [(4, 1), (6, 2), (6, 3)])
def test_closed_form_reaches_the_sdp_consensus_value(n, seed):
    """Both laws settle at the same consensus value m (the chosen average of the starts):
    the closed form keeps it exactly at every step, the SDP to first order."""
    p = ring(n, seed=seed)
    law, p0 = ac.law_for(p)
    rate = relax.DEFAULTS["reference_rate"] * p.max_rate
    a, b = p0.copy(), p0.copy()
    for _ in range(400):
        a = ac.closed_form_step(a, law, p.dt, rate)
        b, _ = ac.step(b, law, p.dt, rate, "normalize")
        assert qt.angle_between(qt.normalize(a.mean(axis=0)), law.mean) < 1e-9
        assert np.allclose(np.linalg.norm(a, axis=1), 1.0)
    assert ac.consensus_error(a) < 1e-6 and ac.consensus_error(b) < 1e-3
    assert qt.angle_between(a[0], b[0]) < np.radians(0.1)
    assert qt.angle_between(a[0], law.mean) < 1e-6


def test_closed_form_does_not_chatter_where_the_sdp_step_overshoots():
    """20 spacecraft on the complete graph (dt gain n = 4): the SDP's reference keeps
    oscillating about a degree around consensus; the closed form's settles."""
    p = ring(20, seed=5)
    law, p0 = ac.law_for(p)
    rate = relax.DEFAULTS["reference_rate"] * p.max_rate
    a, b = p0.copy(), p0.copy()
    for _ in range(320):
        a = ac.closed_form_step(a, law, p.dt, rate)
        b, _ = ac.step(b, law, p.dt, rate, "normalize")
    assert ac.consensus_error(a) < 1e-6
    assert ac.consensus_error(b) > np.radians(0.1)


def test_auto_picks_the_sdp_for_small_sparse_teams_and_the_closed_form_else():
    from trajopt import bundled, loader
    p45 = loader.load(bundled.resolve("att_4_5_5_consensus_plumes"))
    assert relax.consensus_law(p45, options()) == "sdp"
    assert relax.consensus_law(ring(6), options()) == "sdp"  # dt gain 5 = 1: no overshoot
    assert relax.consensus_law(ring(10), options()) == "closed_form"
    assert relax.consensus_law(ring(20), options()) == "closed_form"
    assert relax.consensus_law(ring(20), options(mode="norm_constraint")) == "sdp"
    assert relax.consensus_law(ring(20), options(consensus="sdp")) == "sdp"
    with pytest.raises(ProblemError, match="consensus"):
        relax.validate(ring(6), options(consensus="closed_form", mode="norm_constraint"))
    with pytest.raises(ProblemError, match="consensus"):
        relax.validate(ring(6), options(consensus="fast"))


# -- the team-vectorised checks equal the per-spacecraft ones ----------------------------
class _Ref:
    def __init__(self, rng, n, k):
        self.steps = [qt.normalize(rng.normal(size=(n, 4))) for _ in range(k)]

    def at(self, k):
        return self.steps[k]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([3, 6, 10]), st.integers(1, 3))
def test_team_guidance_and_brake_checks_equal_the_per_spacecraft_ones(seed, n, beta):
    rng = np.random.default_rng(seed)
    p = ring(n, keep=float(rng.choice([30.0, 45.0, 60.0])), seed=seed % 50)
    geo = planner.geometry(p)
    ref = _Ref(rng, n, beta + 2)
    # near the start attitudes, so that some candidates are safe and some are not
    q_pred = qt.normalize(p.q0 + 0.4 * rng.normal(size=(n, 4)))
    last = qt.normalize(p.q0 + 0.4 * rng.normal(size=(n, 4)))
    offsets = qt.normalize(rng.normal(size=(n, 4)))
    margin = float(rng.uniform(0, 0.1))
    team = relax._guidance_team(ref, 1, beta, q_pred, margin, last, offsets, geo)
    q_try = qt.normalize(q_pred + 0.3 * rng.normal(size=(n, 4)))
    safe = relax._safe_team(geo, q_pred, q_try)
    for i in range(n):
        mine = np.flatnonzero(geo.i == i)
        sub = geo.subset(mine)
        one = relax._guidance(i, ref, 1, beta, q_pred, margin, last, offsets[i], mine, sub)
        np.testing.assert_array_equal(team[i], one)
        assert safe[i] == relax._safe(sub, q_pred, i, q_try[i], mine)


def test_owner_trial_margins_replace_only_the_owner():
    rng = np.random.default_rng(3)
    p = ring(5, seed=4)
    geo = planner.geometry(p)
    team, trial = qt.normalize(rng.normal(size=(2, p.n, 4)))
    got = geo.owner_trial_margins(trial, team)
    for k in range(len(geo.i)):
        q = team.copy()
        q[geo.i[k]] = trial[geo.i[k]]
        assert got[k] == geo.margins(q)[k]


# -- a team of 20, judged --------------------------------------------------------------
def test_relax_plans_a_team_of_20_without_an_sdp_and_enters_no_cone():
    p = ring(20, keep=30.0, seed=5)
    r = trajopt.solve(p, "relax")
    s = r.summary
    assert s["status"] == "reached", s["message"]
    assert s["min_cone_margin_deg"] is not None and s["min_cone_margin_deg"] >= 0.0
    assert r.stats["consensus"] == "closed_form" and r.stats["sdp_solves"] == 0
    assert r.stats["steps"] < 400  # the SDP's chattering reference used all 600 steps
