"""Airspaces in the sphere family: the ``[generate] kind = "airspace"`` generator, the
``relax`` filter mode on a 30-aircraft airspace (reached, separation re-checked on the
arcs independently of the metrics), the bounded stall of an enclosed goal, mode choice."""

from __future__ import annotations

import math

import numpy as np
import pytest

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.families.sphere import SphereProblem
from trajopt.families.sphere.airspace import cap_radius_for_density, enclosed_goal_document
from trajopt.io.loader import parse_data
from trajopt.maths.sphere_geometry import angle, latlon_to_unit


def airspace(n=30, seed=0, **kw):
    g = dict(kind="airspace", n=n, cap_radius=math.degrees(cap_radius_for_density(n)),
             separation=3.0, min_spacing=4.0, seed=seed)
    g.update(kw)
    return parse_data({"family": "sphere", "name": f"air{n}", "units": {"angle": "deg"},
                       "generate": g})


def arc_min_angle(x, m=24):
    """Smallest pairwise angle over dense samples of every great-circle step (K, n, 3);
    plain numpy, nothing shared with the planner or the metrics."""
    a, b = x[:-1], x[1:]
    dot = np.clip(np.sum(a * b, -1), -1, 1)
    w = np.arccos(dot)
    t = b - dot[..., None] * a
    tn = np.linalg.norm(t, axis=-1, keepdims=True)
    t = np.where(tn > 1e-15, t / np.maximum(tn, 1e-300), 0.0)
    best = np.pi
    n = x.shape[1]
    off = ~np.eye(n, dtype=bool)
    for s in np.linspace(0, 1, m + 1):
        p = a * np.cos(s * w)[..., None] + t * np.sin(s * w)[..., None]
        d = np.einsum("kid,kjd->kij", p, p)[:, off]
        best = min(best, float(np.arccos(np.clip(d.max(), -1, 1))))
    return best


# -- the generator ---------------------------------------------------------------------------
def test_cap_radius_for_the_same_density():
    assert math.degrees(cap_radius_for_density(30)) == pytest.approx(25.0)
    assert math.degrees(cap_radius_for_density(100)) == pytest.approx(46.55, abs=0.01)
    assert math.degrees(cap_radius_for_density(200)) == pytest.approx(67.95, abs=0.01)


def test_generator_is_deterministic_spaced_and_in_the_cap():
    p = airspace(30, seed=3, center_latlon=[48.0, 11.0])
    q = airspace(30, seed=3, center_latlon=[48.0, 11.0])
    assert isinstance(p, SphereProblem) and p.earth and p.n == 30
    assert np.array_equal(p.starts, q.starts) and np.array_equal(p.goals, q.goals)
    assert not np.array_equal(p.starts, airspace(30, seed=4).starts)
    c = latlon_to_unit(math.radians(48.0), math.radians(11.0))
    for pts in (p.starts, p.goals):
        assert angle(pts, c).max() <= math.radians(25.0) + 1e-9
        th = angle(pts[:, None], pts[None]) + np.eye(30) * 9
        assert th.min() >= math.radians(4.0) - 1e-9
    assert p.separation[0, 1] == pytest.approx(math.radians(3.0))
    assert p.protocol == "reconfigure" and p.graph.topology == "virtual_leaders"
    assert p.max_step == pytest.approx(math.radians(0.5))
    assert 'kind = "airspace"' in p.description and "n = 30" in p.description


def test_generator_separation_in_nautical_miles():
    p = parse_data({"family": "sphere", "name": "a", "units": {"angle": "deg"},
                    "generate": {"kind": "airspace", "n": 5, "cap_radius": 2.0,
                                 "separation_distance": "5 nmi", "min_spacing": 0.5,
                                 "max_step": 0.05, "seed": 1}})
    assert p.separation[0, 1] * 6371008.8 == pytest.approx(9260.0)


def test_explicit_keys_win_over_generated_ones():
    p = parse_data({"family": "sphere", "name": "a", "units": {"angle": "deg"},
                    "consensus": {"max_steps": 77},
                    "generate": {"kind": "airspace", "n": 4, "cap_radius": 10.0, "seed": 0}})
    assert p.max_steps == 77


@pytest.mark.parametrize("kw, field", [
    (dict(min_spacing=3.2), "generate.min_spacing"),      # below separation + one step
    (dict(n=60, cap_radius=8.0), "generate.n"),           # cannot be placed
    (dict(cap_radius=120.0), "generate.cap_radius"),
    (dict(center_latlon=[95.0, 0.0]), "generate.center_latlon"),
    (dict(colour=1), "generate.colour"),
    (dict(separation=3.0, separation_distance="5 nmi"), "generate.separation_distance"),
])
def test_generator_errors_name_the_field(kw, field):
    with pytest.raises(ProblemError) as e:
        airspace(**{"n": 30, **kw})
    assert field in (e.value.field or str(e.value)), str(e.value)


# -- the filter mode ---------------------------------------------------------------------------
def test_thirty_aircraft_reach_with_the_separation_on_the_arcs():
    p = airspace(30, seed=0)
    r = trajopt.solve(p, "relax")
    s = r.summary
    assert r.stats["mode"] == "filter"
    assert s["status"] == "reached", r.message
    assert s["collisions"] == 0 and s["min_pair_margin"] >= -1e-9
    beta = p.separation[0, 1]
    assert arc_min_angle(r.x) >= beta - 1e-9
    assert angle(r.x[:-1], r.x[1:]).max() <= p.max_step * (1 + 1e-9)
    assert angle(r.x[-1], p.goals).max() <= p.goal_tolerance


def _enclosed(patience=60):
    """A goal ringed by six parked aircraft 3.6° from it (a gap of 3.6° < 2β between
    neighbours): aircraft 'A' starting 12° away cannot get in."""
    return parse_data(enclosed_goal_document(patience))


def test_an_enclosed_goal_stalls_in_bounded_time_and_safely():
    p = _enclosed(patience=60)
    r = trajopt.solve(p, "relax")
    assert r.stats["mode"] == "filter"
    assert r.summary["status"] == "stalled"
    assert "A" in r.message and "60 steps" in r.message
    assert r.stats["steps"] < 400  # bounded by patience, far below max_steps = 5000
    assert r.summary["collisions"] == 0
    assert arc_min_angle(r.x) >= p.separation[0, 1] - 1e-9
    # everyone else arrived
    assert angle(r.x[-1, 1:], p.goals[1:]).max() <= p.goal_tolerance


def test_auto_mode_keeps_the_thesis_sdp_for_small_teams():
    small = trajopt.solve("atc_frankfurt_sector", "relax")
    assert "sdp_solves" in small.stats and small.stats.get("mode") != "filter"
    forced = trajopt.solve("atc_frankfurt_sector", "relax", mode="filter")
    assert forced.stats["mode"] == "filter"
    assert forced.summary["status"] == "reached" and forced.summary["collisions"] == 0
    assert arc_min_angle(forced.x) >= forced.problem.separation[0, 1] - 1e-12


def test_filter_mode_handles_no_fly_cones():
    r = trajopt.solve("sphere_no_fly_zones", "relax", mode="filter")
    assert r.summary["status"] == "reached", r.message
    assert r.summary["collisions"] == 0 and r.summary["min_obstacle_margin"] >= -1e-12


@pytest.mark.parametrize("opts, field", [
    (dict(mode="fast"), "method.relax.mode"),
    (dict(turn_deg=95.0), "method.relax.turn_deg"),
    (dict(patience=0), "method.relax.patience"),
])
def test_filter_options_are_validated(opts, field):
    with pytest.raises(ProblemError) as e:
        trajopt.solve("atc_frankfurt_sector", "relax", **opts)
    assert e.value.field == field


def test_filter_mode_needs_goals():
    with pytest.raises(ProblemError) as e:
        trajopt.solve("sphere_formation_4", "relax", mode="filter")
    assert e.value.field == "method.relax.mode"


# -- the horizon method for airspaces: scp (OSQP) -------------------------------------------
def test_scp_horizon_is_feasible_on_the_arcs_and_shortens_the_seed():
    p = airspace(16, seed=2)
    r = trajopt.solve(p, "scp", max_iter=4)
    st = r.stats
    assert st["solver"] == "scp-osqp" and st["iterations"] >= 1
    assert r.summary["status"] == "reached" and r.summary["collisions"] == 0
    assert st["objective"] <= st["seed_objective"]
    assert arc_min_angle(r.x) >= p.separation[0, 1] - 1e-9
    assert angle(r.x[:-1], r.x[1:]).max() <= p.max_step * (1 + 1e-9)
    assert angle(r.x[-1], p.goals).max() <= p.goal_tolerance
    assert r.stats["steps"] % st["stride"] == 0


def test_scp_resampling_keeps_the_motion():
    from trajopt.formulations.sphere_scp import resample
    from trajopt.maths.sphere_geometry import slerp

    rng = np.random.default_rng(0)
    X = rng.normal(size=(4, 3, 3))
    X /= np.linalg.norm(X, axis=-1, keepdims=True)
    Y = resample(X, 5)
    assert Y.shape == (16, 3, 3)
    assert np.allclose(Y[::5], X)
    assert np.allclose(Y[7], slerp(X[1], X[2], 0.4))


@pytest.mark.parametrize("method, opts, field", [
    ("nlp", dict(solver="gurobi"), "method.nlp.solver"),
    ("nlp", dict(solver="scp"), "method.nlp.solver"),  # an algorithm is a method, not a value
    ("scp", dict(stride=0), "method.scp.stride"),
    ("scp", dict(max_iter=0), "method.scp.max_iter"),
    ("scp", dict(time_budget=0.0), "method.scp.time_budget"),
])
def test_scp_options_are_validated(method, opts, field):
    with pytest.raises(ProblemError) as e:
        trajopt.solve("atc_frankfurt_sector", method, **opts)
    assert e.value.field == field


def test_scp_declines_cones_and_formations():
    for name in ("sphere_no_fly_zones", "sphere_formation_4"):
        with pytest.raises(ProblemError) as e:
            trajopt.solve(name, "scp")
        assert e.value.field == "method.scp" and "--method relax" in e.value.fix


def test_nlp_declines_an_airspace_and_names_scp():
    """Ipopt over every pair does not finish an airspace: ``nlp`` (solver auto) declines a
    reconfiguration of more than AUTO_IPOPT_MAX_N vehicles, naming ``scp``; compare lists
    it as declined and runs relax and scp; an explicit solver = "ipopt" is taken."""
    from trajopt.planners.sphere_nlp import AUTO_IPOPT_MAX_N

    p = airspace(AUTO_IPOPT_MAX_N + 1, seed=2)
    with pytest.raises(ProblemError) as e:
        trajopt.solve(p, "nlp")
    assert e.value.field == "method.nlp" and "--method scp" in e.value.fix
    checked = trajopt.api.check(p)
    assert list(checked.declined) == ["nlp"] and {"relax", "scp"} <= set(checked.options)
    assert "nlp" in trajopt.api.check(p, ["nlp"], options={"nlp": {"solver": "ipopt"}}).options
    small = airspace(AUTO_IPOPT_MAX_N, seed=2)
    assert "nlp" in trajopt.api.check(small, ["nlp"]).options


# -- the bundled airspace ---------------------------------------------------------------------
def test_bundled_central_europe_airspace_is_reached_with_5_nmi():
    p = trajopt.load("airspace_central_europe")
    assert p.earth and p.n >= 50 and "DESIGNED" in p.description
    assert p.separation[0, 1] * 6371008.8 == pytest.approx(5 * 1852.0)
    assert {round(a.altitude / 30.48) for a in p.agents} <= set(range(330, 390, 10))  # FL
    r = trajopt.solve(p, "relax")
    s = r.summary
    assert s["status"] == "reached" and s["collisions"] == 0, r.message
    # the certified bound is within 1 m of 9.26 km; dense samples agree
    assert s["min_separation_km"] >= 9.26 - 1e-3
    assert arc_min_angle(r.x) * 6371.0088 >= 9.26 - 1e-9
