"""relax and crowd with the safety layer: never ``collided`` on files the loader accepts,
whatever the safety width E (E = 0 included), in both modes; dense crowd swaps; goals
inside the Q-CAC detection distance are planned, not rejected. Collisions are counted
here with an independent closed-form check on the continuous segments (not
trajopt.metrics)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.families.positions.generate import circle_points, fibonacci_points, team_document
from trajopt.io.loader import parse_data

R_STAR = 0.09  # the issue's crowd vehicles: r* = 0.09 m, max_step r*/2, dt 0.045 s


def segment_collisions(x: np.ndarray, radii: np.ndarray) -> int:
    """Pair-intervals whose exact closest approach on the straight segment is below the
    radii sum (x: (K, n, d)); 1e-12 m of round-off is allowed."""
    K, n, _ = x.shape
    i, j = np.triu_indices(n, 1)
    p0 = x[:-1, i] - x[:-1, j]
    e = (x[1:, i] - x[1:, j]) - p0
    ee = (e * e).sum(-1)
    s = np.clip(-(p0 * e).sum(-1) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    s = np.where(ee > 0, s, 0.0)
    dmin = np.linalg.norm(p0 + s[..., None] * e, axis=-1)
    return int((dmin < (radii[i] + radii[j]) - 1e-12).sum())


def team(starts: np.ndarray, goals: np.ndarray, safety: float, max_steps: int = 1500,
         **extra) -> trajopt.Problem:
    n = len(starts)
    doc = {"family": "positions", "name": "crowd",
           **team_document(starts, goals, radius=R_STAR, safety=safety, dt=0.045,
                           max_steps=max_steps, bias=0.5 / n, max_step=R_STAR / 2)}
    doc.update(extra)
    return parse_data(doc, Path("crowd.toml"))


def antipodal(n: int, dim: int, safety: float, **kw) -> trajopt.Problem:
    unit = circle_points(n) if dim == 2 else fibonacci_points(n)
    gaps = np.linalg.norm(unit[:, None] - unit[None], axis=-1) + 10 * np.eye(n)
    starts = unit * (3 * R_STAR / gaps.min())  # closest starts exactly 3 r* apart
    return team(starts, -starts, safety, **kw)


def check(result, problem) -> None:
    s = result.summary
    assert segment_collisions(result.x, problem.radii) == 0
    assert s["collisions"] == 0 and s["status"] != "collided", s
    steps = np.linalg.norm(np.diff(result.x, axis=0), axis=-1)
    assert (steps <= problem.step_limits * (1 + 1e-9)).all()


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_relax_on_the_issue_crowd_at_small_safety_width_does_not_collide(dim, mode):
    """Issue 15: 3D, 11 vehicles at E = 0.01 m collided (and 2D 100); with the layer the
    same files are planned without a collision; E = 0 too."""
    for safety in (0.01, 0.0):
        p = antipodal(11, dim, safety, max_steps=400)
        r = trajopt.solve(p, "relax", mode=mode)
        check(r, p)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), dim=st.sampled_from([2, 3]),
       mode=st.sampled_from(["centralized", "decentralized"]))
def test_relax_touching_starts_and_zero_safety_width(seed, dim, mode):
    """Starts in exact contact (r_i + r_j apart, what the loader still accepts), E = 0,
    goals packed as tight as the loader allows, random order: relax never collides."""
    rng = np.random.default_rng(seed)
    n = 5
    starts = np.zeros((n, dim))
    starts[:, 0] = 2 * R_STAR * (1 + 1e-14) * np.arange(n)  # touching, to round-off
    goals = starts[rng.permutation(n)] + np.eye(dim)[1] * 0.5
    p = team(starts, goals, 0.0, max_steps=300)
    r = trajopt.solve(p, "relax", mode=mode)
    check(r, p)


def test_goals_inside_the_detection_distance_are_planned_with_the_layer():
    """Goals 0.3 m apart with r = r* + E = 0.2 m, E the thesis's detection width (kept
    radius r*): Q-CAC alone could never let both arrive (rejected without the layer);
    with it, the detection widths of the two are fitted and both arrive. With E a kept
    margin the same goals are rejected at load (no method could keep r* + E there)."""
    starts = np.array([[0.0, 0.0], [0.0, 1.0]])
    goals = np.array([[2.0, 0.35], [2.0, 0.65]])
    doc = {"family": "positions", "name": "close",
           **team_document(starts, goals, radius=0.1, safety=0.1, dt=0.1, max_steps=800,
                           bias=0.25)}
    with pytest.raises(ProblemError, match="safety radii sum"):
        parse_data(doc, Path("close.toml"))
    doc["team"] = {**doc["team"], "safety_meaning": "detection"}
    p = parse_data(doc, Path("close.toml"))
    with pytest.raises(ProblemError, match="avoidance distance"):
        trajopt.solve(p, "relax", safety_layer=False)
    r = trajopt.solve(p, "relax")
    check(r, p)
    assert r.summary["status"] == "reached"
    assert r.stats["safety_width_fitted"] == 2


def test_overlapping_targets_are_still_rejected():
    """Rendezvous: every target is the same point, which two vehicles cannot share."""
    starts = np.array([[0.0, 0.0], [1.0, 0.0]])
    doc = {"family": "positions", "name": "meet",
           "team": {"radius": 0.1, "safety": 0.0},
           "agents": [{"start": list(s)} for s in starts],
           "graph": {"topology": "complete"}, "consensus": {"protocol": "rendezvous"}}
    p = parse_data(doc, Path("meet.toml"))
    for method in ("relax", "crowd"):
        with pytest.raises(ProblemError, match="cannot both be occupied"):
            trajopt.solve(p, method)


@pytest.mark.parametrize("dim", [2, 3])
def test_crowd_swaps_the_antipodal_crowd_with_short_paths(dim):
    """The crowd method on the issue's antipodal swap (32 vehicles, exact symmetric
    start): every vehicle arrives, no collision, paths within 1.2 (2D) / 1.4 (3D) of the
    straight lines (measured ~1.13 / ~1.33; the 100-vehicle figures are benchmarks')."""
    p = antipodal(32, dim, 0.01)
    r = trajopt.solve(p, "crowd")
    check(r, p)
    assert r.summary["status"] == "reached"
    assert r.summary["path_ratio"] <= (1.2 if dim == 2 else 1.4)


@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_crowd_with_obstacles_and_random_swap_does_not_collide(mode):
    rng = np.random.default_rng(3)
    n = 12
    pts = rng.permutation(np.array([[a, b] for a in range(4) for b in range(3)], float))
    starts, goals = 0.3 * pts, 0.3 * pts[rng.permutation(n)] + [0.0, 2.0]
    p = team(starts, goals, 0.0, max_steps=800, obstacles=[
        {"type": "sphere", "center": [0.45, 1.25], "radius": 0.2}])
    r = trajopt.solve(p, "crowd", mode=mode)
    check(r, p)
    d = np.linalg.norm(r.x - np.array([0.45, 1.25]), axis=-1)
    assert (d >= 0.2 + R_STAR - 1e-12).all()


@pytest.mark.parametrize("bad", [dict(mode="swarm"), dict(turn_deg=95.0),
                                 dict(stuck_steps=0)])
def test_crowd_bad_options_are_problem_errors(bad):
    p = antipodal(4, 2, 0.0)
    with pytest.raises(ProblemError):
        trajopt.solve(p, "crowd", **bad)
