"""``crowd`` at the safety radius (issue 26): it keeps the radius the file declares
(``kept_radii``: r* + E for a kept margin, r* for the thesis's detection width) on every
continuous segment, in both modes, on dense random swaps (starts and goals in a box that
discs of radius 1.5 r* cover to 35 %); every call of its safety layer's QP is accounted
for, and a call without a usable point takes the documented fallback (the decentralized
programs) instead of holding the vehicles still. Clearances are checked here with a
closed form written in this file (not trajopt.metrics, not the layer's own check)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import trajopt
from trajopt import backends as B
from trajopt.backends import SolveStatus
from trajopt.core.errors import ProblemError
from trajopt.io.loader import parse_data

R_STAR = 0.09  #: the crowd benchmark's vehicle radius r*, metres
E = 0.03  #: its safety width, metres (a kept margin: r* + E = 0.12 m is kept)
FILL = 0.35  #: share of the box covered by discs (balls) of radius 1.5 r* around the starts
ROUND_OFF = 1e-12  #: metres of floating-point round-off allowed on a clearance


def dense_swap(n: int, dim: int, seed: int, fill: float = FILL, **team) -> trajopt.Problem:
    """The issue's random swap: 3 r* spacing, 1 m/s, max_step r*/2, box at 35 % fill
    (or ``fill``)."""
    ball = math.pi * (1.5 * R_STAR) ** 2 if dim == 2 else 4 / 3 * math.pi * (1.5 * R_STAR) ** 3
    gen = {"kind": "random_swap", "n": n, "dim": dim, "seed": seed, "radius": R_STAR,
           "safety": E, "spacing_radii": 3, "speed": 1.0, "max_step": R_STAR / 2,
           "box": (n * ball / fill) ** (1 / dim)}
    doc = {"family": "positions", "generate": gen}
    p = parse_data(doc, Path("dense.toml"))
    if not team:
        return p
    # the same team with [team] keys added (safety_meaning): write it out as a file would
    from trajopt.families.positions.generate import team_document

    d = team_document(p.starts, p.goals, radius=R_STAR, safety=E, dt=p.dt,
                      max_steps=p.max_steps, bias=0.1 / n, max_step=R_STAR / 2)
    d["team"].update(team)
    return parse_data({"family": "positions", **d}, Path("dense.toml"))


def closest_approach(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs (i, j) and each pair's smallest distance (P,) over every straight segment of
    the samples x (K, n, d): the relative position p0 + s e, s in [0, 1], is nearest the
    origin at s = clip(-p0 . e / e . e)."""
    K, n, _ = x.shape
    i, j = np.triu_indices(n, 1)
    p0 = x[:-1, i] - x[:-1, j]
    e = (x[1:, i] - x[1:, j]) - p0
    ee = (e * e).sum(-1)
    s = np.where(ee > 0, np.clip(-(p0 * e).sum(-1) / np.where(ee > 0, ee, 1.0), 0, 1), 0)
    return i, j, np.linalg.norm(p0 + s[..., None] * e, axis=-1).min(axis=0)


def worst_entry(x: np.ndarray, radii: np.ndarray) -> float:
    """How far (metres, > 0: entered) the closest pair comes inside its radii sum."""
    i, j, d = closest_approach(x)
    return float(((radii[i] + radii[j]) - d).max())


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_dense_swap_keeps_the_safety_radii(dim: int, mode: str) -> None:
    """No pair ever closer than the sum of the kept radii, in either mode; centralized
    reaches, and decentralized in 2D (in 3D it may stall at this density:
    docs/positions.md, "Limits")."""
    p = dense_swap(40, dim, seed=11)
    assert np.allclose(p.kept_radii, R_STAR + E)
    r = trajopt.solve(p, "crowd", mode=mode)
    assert worst_entry(r.x, p.kept_radii) <= ROUND_OFF
    assert r.summary["status"] in (("reached",) if mode == "centralized" or dim == 2 else
                                   ("reached", "stalled")), r.summary["message"]
    steps = np.linalg.norm(np.diff(r.x, axis=0), axis=-1)
    assert (steps <= p.step_limits * (1 + 1e-9)).all()


def test_near_goal_vehicles_no_longer_deadlock_a_dense_swap() -> None:
    """The dense swap of 100 that froze ("no vehicle moved for 400 steps": near-goal
    vehicles pushing straight at a traveller between them and their targets) reaches
    now that the QP weighs each vehicle by its distance to go; without the weights it
    still does not reach (frozen, or the breaker keeps the knots turning without undoing
    them within the budget: so this case tests the weights)."""
    p = dense_swap(100, 2, seed=100)
    r = trajopt.solve(p, "crowd")
    assert r.summary["status"] == "reached", r.summary["message"]
    assert worst_entry(r.x, p.kept_radii) <= ROUND_OFF
    r0 = trajopt.solve(p, "crowd", yield_steps=0.0, lateral_weight=2.0)
    assert r0.summary["status"] == "stalled", r0.summary["message"]


def test_decentralized_vehicles_make_way_for_travellers() -> None:
    """Decentralized, the dense 2D swap of 40 reaches because a vehicle at or near its
    target steps out of a traveller's way (each keeps only its half of every pair's
    room, so a vehicle resting on its target is a wall); with ``yield_steps`` = 0 (no
    making way) the same swap stalls, so this case tests it."""
    p = dense_swap(40, 2, seed=12)
    r = trajopt.solve(p, "crowd", mode="decentralized")
    assert r.summary["status"] == "reached", r.summary["message"]
    assert r.stats["made_way"] > 0
    assert worst_entry(r.x, p.kept_radii) <= ROUND_OFF
    r0 = trajopt.solve(p, "crowd", mode="decentralized", yield_steps=0.0)
    assert r0.summary["status"] == "stalled"
    assert worst_entry(r0.x, p.kept_radii) <= ROUND_OFF


def test_detection_width_keeps_r_star_only() -> None:
    """With ``safety_meaning = "detection"`` the kept radius is r*: the swap is planned
    against r* (no entry) and comes closer than r* + E somewhere (so E was not kept by
    accident), reaching."""
    p = dense_swap(40, 2, seed=11, safety_meaning="detection")
    assert np.allclose(p.kept_radii, R_STAR)
    r = trajopt.solve(p, "crowd")
    assert worst_entry(r.x, p.radii) <= ROUND_OFF
    assert worst_entry(r.x, p.safety_radii) > 0.0
    assert r.summary["status"] == "reached"


@pytest.mark.parametrize("dim", [2, 3])
def test_qp_outcomes_add_up_to_the_solver_calls(dim: int) -> None:
    p = dense_swap(40, dim, seed=12)
    r = trajopt.solve(p, "crowd")
    out = r.stats["safety_qp_outcomes"]
    assert sum(out.values()) == r.summary["solver_calls"] == r.stats["safety_qp_solves"]
    failed = sum(v for k, v in out.items() if k in ("error", "max_iter", "unbounded"))
    assert failed == r.summary["solver_failures"]
    assert r.stats["safety_qp_fallbacks"] <= out.get("error", 0) + out.get("unbounded", 0)


def test_failed_qps_take_the_fallback_and_never_enter() -> None:
    """Every QP answer unusable on the dense swap: each call takes the decentralized
    fallback (counted, and said in the message) and no pair enters its kept radii. (The
    fallback's programs are decentralized mode's, which jams at this density: that the
    fallback carries a run to its goals is tested on head_on_2 in
    tests/test_solver_failures.py.)"""
    p = dense_swap(40, 2, seed=13)
    with B.inject("osqp", SolveStatus.ERROR) as f:
        r = trajopt.solve(p, "crowd", stall_steps=40)
    assert f.hits > 0 and r.summary["solver_failures"] == f.hits
    assert r.stats["safety_qp_fallbacks"] == f.hits
    assert worst_entry(r.x, p.kept_radii) <= ROUND_OFF
    assert r.summary["status"] in ("reached", "stalled")
    assert f"{f.hits} without a usable point took the decentralized fallback" in \
        r.summary["message"]


def test_goals_inside_the_kept_radii_are_rejected_with_the_field() -> None:
    p = dense_swap(6, 2, seed=1)
    goals = p.goals.copy()
    goals[1] = goals[0] + [2 * R_STAR + E, 0.0]  # apart by more than 2 r*, less than 2 (r* + E)
    from trajopt.families.positions.generate import team_document

    d = team_document(p.starts, goals, radius=R_STAR, safety=E, dt=p.dt, max_steps=500,
                      bias=0.1, max_step=R_STAR / 2)
    with pytest.raises(ProblemError, match=r"r = r\* \+ E") as e:  # the loader: no method runs
        parse_data({"family": "positions", **d}, Path("close.toml"))
    assert "agents[1].goal" in str(e.value) and "close.toml" in str(e.value)
    assert "safety_meaning" in str(e.value)  # the fix names the other meaning


def _two_vehicles(a_start, a_goal, b_start, stuck_steps: int = 20):
    """A planner state of two vehicles (the crowd benchmark's radii and step), B at
    rest on its target, and the problem."""
    from trajopt.families.positions.generate import team_document
    from trajopt.planners import get, resolve_options
    from trajopt.planners.positions_crowd import _Crowd

    starts, goals = np.array([a_start, b_start]), np.array([a_goal, b_start])
    d = team_document(starts, goals, radius=R_STAR, safety=E, dt=0.045, max_steps=100,
                      bias=0.1, max_step=R_STAR / 2)
    p = parse_data({"family": "positions", **d}, Path("two.toml"))
    pl = _Crowd(p, resolve_options(p, get("positions", "crowd"),
                                   {"stuck_steps": stuck_steps}))
    pl.set_targets(p.goals.copy())
    return pl, p


def test_a_vehicle_pushed_off_its_target_counts_its_way_back_as_progress() -> None:
    """A vehicle that arrived, was pushed three steps off and held there (its deadlock
    breaker on), then let go next to a vehicle at rest (so it counts as crowded), is
    turned once and then steps straight at its target. (Its progress was measured
    against its best distance ever, 0: the way back never counted, and the breaker
    turned it by ``unstick_deg`` every step; a 60 deg turn of one step keeps a distance
    of one step, so it circled its target, in one dense swap of 1000 for ever.)"""
    step = R_STAR / 2
    off = np.array([3 * step, 0.0])
    pl, p = _two_vehicles([0.0, 0.0], [0.0, 0.0], [3 * step, 0.30])
    x = p.starts.astype(float)
    pl.desired(x)  # at its target
    x[0] = off
    assert np.linalg.norm(x[1] - x[0]) <= pl.guard.reach()  # crowded (else this tests nothing)
    for _ in range(pl.o["stuck_steps"] + 5):  # held off its target
        pl.desired(x)
    assert pl.stuck[0] >= pl.o["stuck_steps"]
    x = pl.step(x)  # the breaker's turn: closer by more than the progress
    u = pl.desired(x)[0]
    cos = u @ -x[0] / (np.linalg.norm(u) * np.linalg.norm(x[0]))
    assert cos == pytest.approx(1.0, abs=1e-12)  # straight at its target


def test_a_stuck_vehicle_next_to_its_target_lands() -> None:
    """A vehicle whose deadlock breaker is on (no progress for ``stuck_steps``) one step
    and a hair from its target, next to a vehicle at rest within the layer's reach (so
    it counts as crowded), lands within two steps. A 60 deg turn of one step keeps a
    distance of one step (an equilateral triangle): turned, it circled its target for
    ever (a dense swap of 1000 ended with one vehicle 0.045 m off for 5700 steps)."""
    step = R_STAR / 2
    target = np.array([step * (1 + 1e-9), 0.0])
    # B at rest on its target, within reach
    pl, p = _two_vehicles([0.0, 0.0], target, [0.0, 0.31], stuck_steps=1)
    x = p.starts.astype(float)
    pl.best[0] = 0.5 * step  # it was closer once: this step is not progress
    pl.stuck[0] = 10
    assert np.linalg.norm(x[1] - x[0]) <= pl.guard.reach()  # crowded (else this tests nothing)
    for _ in range(2):
        x = pl.step(x)
    assert np.linalg.norm(x[0] - target) <= p.goal_tolerance
