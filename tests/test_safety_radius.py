"""The safety radius, one policy (issue 25): every avoiding method of the positions family
keeps the kept radii (``Agent.kept_radius``: r* + E where E is a kept margin, r* where the
file declares it the thesis's detection width) on the continuous segments, the loader
rejects a file that makes them impossible from the start, and the verdict checks them.

Every trajectory is judged by an independent checker written here (closed-form closest
approach of two points moving linearly over an interval, vectorised over every pair and
interval; nothing from trajopt.metrics, trajopt.models.geometry or a planner) against the
sum of the kept radii minus the judge's stated tolerance ``SAFETY_TOL``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.io.bundled import bundled_problems
from trajopt.io.loader import load, parse_data
from trajopt.metrics import evaluate
from trajopt.metrics.positions import SAFETY_TOL
from trajopt.models.problem import DETECTION, MARGIN
from trajopt.models.result import Outcome, Result, Status

#: The issue's table: r* = 0.09 m, E = 0.03 m, neighbours 3 r* apart.
R_STAR = 0.09
E_ISSUE = 0.03


def pair_gap(x: np.ndarray, radii: np.ndarray) -> float:
    """min over intervals and pairs of (closest approach on the segment - radii sum),
    metres; ``x`` (K, n, d), ``radii`` (n,)."""
    x = np.asarray(x, float)
    if x.shape[0] == 1:
        x = np.concatenate([x, x])
    i, j = np.triu_indices(x.shape[1], 1)
    if not i.size:
        return float("inf")
    r0 = x[:-1, i] - x[:-1, j]
    v = (x[1:, i] - x[1:, j]) - r0
    vv = np.einsum("kpd,kpd->kp", v, v)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(vv > 0, -np.einsum("kpd,kpd->kp", r0, v) / vv, 0.0)
    s = np.clip(s, 0.0, 1.0)
    d = np.linalg.norm(r0 + s[..., None] * v, axis=-1)
    return float((d - (radii[i] + radii[j])[None]).min())


def _distance_fns(ob, dim: int) -> list:
    """Distance functions from points (..., d) to the convex parts of obstacle ``ob``
    (their minimum is the distance to ``ob``), by its exact description (sphere
    centre/radius, box lo/hi, polygon via shapely: a non-convex one as the triangles of
    shapely's constrained Delaunay triangulation), vectorised; a 3D convex polytope gets
    its largest signed facet distance, a lower bound (conservative here)."""
    import shapely

    kind = type(ob).__name__
    if kind == "PolygonObstacle":
        poly = shapely.Polygon(np.asarray(ob.vertices))
        parts = [poly] if poly.convex_hull.area - poly.area <= 1e-12 * poly.area else list(
            shapely.constrained_delaunay_triangles(poly).geoms)
        return [lambda q, g=g: shapely.distance(shapely.points(q.reshape(-1, 2)),
                                                g).reshape(q.shape[:-1]) for g in parts]
    return [_distance_fn(ob, dim)]


def _distance_fn(ob, dim: int):
    """The distance from points (..., d) to the convex obstacle ``ob`` (see above)."""
    import shapely

    kind = type(ob).__name__
    if kind == "SphereObstacle":
        return lambda q: np.maximum(np.linalg.norm(q - np.asarray(ob.center), axis=-1)
                                    - ob.radius, 0.0)
    if kind == "BoxObstacle":
        lo, hi = np.asarray(ob.lo), np.asarray(ob.hi)
        return lambda q: np.linalg.norm(np.maximum(0.0, np.maximum(lo - q, q - hi)), axis=-1)
    if kind == "ConvexObstacle" and dim == 2:
        poly = shapely.Polygon(np.asarray(ob.vertices)).convex_hull  # vertices in any order
        return lambda q: shapely.distance(shapely.points(q.reshape(-1, 2)),
                                          poly).reshape(q.shape[:-1])
    if kind == "ConvexObstacle":
        A, c = np.asarray(ob.normals), np.asarray(ob.offsets)
        return lambda q: np.maximum((q @ A.T - c).max(axis=-1), 0.0)
    raise AssertionError(f"no independent distance for {kind}: add one")


#: Coarse samples per segment, the reach (metres) within which a segment is refined, and
#: the refining iterations (ternary search: the bracket shrinks to (2/3)^ITER of it).
COARSE, REFINE_REACH, ITER = 16, 0.05, 90


def obstacle_gap(p, x: np.ndarray, radii: np.ndarray) -> float:
    """min over vehicles, segments and obstacles of (distance - radius), metres. The
    distance from a point moving along a segment to a convex set is a convex function of
    the fraction s, so it is sampled coarsely (a lower bound within L / (2 (COARSE - 1)),
    the distance being 1-Lipschitz) and minimised by ternary search wherever the coarse
    bound comes within REFINE_REACH of the radius."""
    obs = tuple(getattr(p, "obstacles", ()))
    if not obs or x.shape[0] < 2:
        return float("inf")
    x = np.asarray(x, float)
    a, b = x[:-1].reshape(-1, x.shape[-1]), x[1:].reshape(-1, x.shape[-1])
    rad = np.broadcast_to(radii, x[:-1].shape[:-1]).reshape(-1)
    slack = np.linalg.norm(b - a, axis=-1) / (2 * (COARSE - 1))
    s = np.linspace(0.0, 1.0, COARSE)[:, None, None]
    worst = float("inf")
    for dist in [f for ob in obs for f in _distance_fns(ob, x.shape[-1])]:
        coarse = dist((1 - s) * a[None] + s * b[None]).min(axis=0) - rad
        gap = coarse - slack
        near = np.flatnonzero(gap < REFINE_REACH)
        if near.size:
            A, B = a[near], b[near]
            lo, hi = np.zeros(near.size), np.ones(near.size)
            for _ in range(ITER):
                m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
                f1 = dist(A + m1[:, None] * (B - A))
                f2 = dist(A + m2[:, None] * (B - A))
                lo, hi = np.where(f1 > f2, m1, lo), np.where(f1 > f2, hi, m2)
            fine = dist(A + ((lo + hi) / 2)[:, None] * (B - A)) - rad[near]
            gap[near] = np.minimum(coarse[near], fine)
        worst = min(worst, float(gap.min()))
    return worst


def kept_gap(p, x: np.ndarray) -> float:
    """The smallest clearance of ``x`` beyond the kept radii, pairs and obstacles."""
    kept = np.array([a.kept_radius for a in p.agents])
    return min(pair_gap(x, kept), obstacle_gap(p, x, kept))


def generated(kind: str, n: int, dim: int, spacing_radii: float, safety: float,
              seed: int = 0):
    """A ``[generate]`` crowd through the loader, as a file would give it."""
    gen = {"kind": kind, "n": n, "dim": dim, "radius": R_STAR, "safety": safety,
           "spacing_radii": spacing_radii, "speed": 1.0, "max_step": R_STAR / 2,
           "seed": seed}
    return parse_data({"family": "positions", "generate": gen}, Path(f"gen_{kind}.toml"))


def assert_keeps(p, r) -> None:
    """The run keeps its kept radii (independent checker) and the judge agrees."""
    gap = kept_gap(p, r.x)
    assert gap >= -SAFETY_TOL, f"{p.name} {r.method}: kept radii entered by {-gap:.3g} m"
    assert r.summary["status"] != "unsafe", r.summary["message"]
    assert r.summary["status"] != "collided", r.summary["message"]
    assert r.summary["min_safety_clearance"] >= -SAFETY_TOL


# -- the declared meaning ---------------------------------------------------------------
THESIS = ("soccer_play_off", "soccer_play_off_assigned", "soccer_free_kick_defence",
          "soccer_free_kick_defence_assigned", "soccer_corner_kick_defence",
          "soccer_corner_kick_defence_assigned", "uav_three_region_tour", "head_on_2",
          "cross_path_2d_2", "cross_path_2d_3", "cross_path_2d_4", "cross_path_3d_2",
          "cross_path_3d_3", "cross_path_3d_4")


def test_thesis_experiments_declare_a_detection_width_and_the_rest_a_margin() -> None:
    """The thesis's own experiments say E is its conflict-detection width; every other
    bundled positions file (and every generated crowd) keeps E as a margin."""
    for name, path in bundled_problems().items():
        p = load(path)
        if p.family != "positions":
            continue
        meanings = {a.safety_meaning for a in p.agents}
        want = DETECTION if name in THESIS else MARGIN
        assert meanings == {want}, name
        if want == DETECTION:
            assert "safety_meaning" in path.read_text() and "thesis" in path.read_text()
            np.testing.assert_array_equal(p.kept_radii, p.radii)
        else:
            np.testing.assert_array_equal(p.kept_radii, p.safety_radii)
    g = generated("antipodal", 6, 2, 3, E_ISSUE)
    np.testing.assert_allclose(g.kept_radii, R_STAR + E_ISSUE)


# -- check rejects what cannot be kept ----------------------------------------------------
def _file(tmp_path: Path, body: str) -> Path:
    f = tmp_path / "close.toml"
    f.write_text('family = "positions"\n' + body + '\n[graph]\ntopology = "complete"\n')
    return f


TWO = """
[team]
radius = 0.1
safety = 0.1
{meaning}
[[agents]]
name = "a"
start = [0.0, 0.0]
goal = [{goal_a}, 0.0]
[[agents]]
name = "b"
start = [{start_b}, 0.0]
goal = [5.0, 0.0]
"""


def test_check_rejects_starts_inside_the_kept_radii_naming_field_and_fix(
        tmp_path: Path) -> None:
    """Starts 0.3 m apart with r* = E = 0.1 m: outside the physical radii sum (0.2 m),
    inside the kept radii sum (0.4 m). A margin file is rejected naming the start and both
    ways out; the same file declaring a detection width loads."""
    f = _file(tmp_path, TWO.format(meaning="", goal_a=3.0, start_b=0.3))
    with pytest.raises(ProblemError) as e:
        load(f)
    assert e.value.field == "agents[1].start"
    assert "safety_meaning" in str(e.value) and "safety" in str(e.value)
    f2 = _file(tmp_path, TWO.format(meaning='safety_meaning = "detection"', goal_a=3.0,
                                    start_b=0.3))
    assert load(f2).kept_radii.tolist() == [0.1, 0.1]


def test_check_rejects_goals_inside_the_kept_radii_on_the_cli(tmp_path: Path) -> None:
    """``trajopt check`` exits 2 with the field and the fix for goals 0.3 m apart."""
    import subprocess
    import sys

    f = _file(tmp_path, TWO.format(meaning="", goal_a=4.7, start_b=2.0))
    out = subprocess.run([sys.executable, "-m", "trajopt", "check", str(f)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "agents[1].goal" in out.stderr and "safety_meaning" in out.stderr
    assert "Traceback" not in out.stderr


def test_check_rejects_a_start_inside_an_obstacles_kept_distance(tmp_path: Path) -> None:
    body = """
[team]
radius = 0.1
safety = 0.1
[[agents]]
name = "a"
start = [0.0, 0.0]
goal = [3.0, 0.0]
[[obstacles]]
type = "sphere"
center = [0.0, 0.25]
radius = 0.1
"""
    with pytest.raises(ProblemError) as e:
        load(_file(tmp_path, body))
    assert e.value.field == "agents[0].start" and "safety_meaning" in str(e.value)


# -- the verdict -------------------------------------------------------------------------
def _synthetic(gap: float, meaning: str = MARGIN) -> Result:
    """Two vehicles (r* = E = 0.1 m) that pass each other with a closest approach of
    (physical radii sum 0.2 m) + ``gap`` at t = 1 s, then reach their goals."""
    f = {"family": "positions", "team": {"radius": 0.1, "safety": 0.1,
                                         "safety_meaning": meaning},
         "agents": [{"name": "a", "start": [-2.0, 0.0], "goal": [2.0, 0.0]},
                    {"name": "b", "start": [2.0, 1.0], "goal": [-2.0, 1.0]}],
         "graph": {"topology": "complete"}}
    p = parse_data(f, Path("synthetic.toml"))
    y = (0.2 + gap) / 2
    x = np.array([[[-2.0, 0.0], [2.0, 1.0]],
                  [[-1.0, 0.5 - y], [1.0, 0.5 + y]],
                  [[0.0, 0.5 - y], [0.0, 0.5 + y]],
                  [[1.0, 0.5 - y], [-1.0, 0.5 + y]],
                  [[2.0, 0.0], [-2.0, 1.0]]])
    r = Result(problem=p, method="synthetic", outcome=Outcome.CONVERGED,
               t=np.arange(5) * 0.5, x=x, targets=p.goals, radii=p.radii,
               safety_radii=p.safety_radii, solve_wall_s=0.0, stats={"steps": 4,
                                                                      "step_bounded": False})
    evaluate(r)
    return r


def test_verdict_unsafe_when_a_kept_radius_is_entered_but_not_r_star() -> None:
    r = _synthetic(0.1)  # 0.3 m apart: clear of r* (0.2), inside r* + E (0.4)
    s = r.summary
    assert s["status"] == Status.UNSAFE == "unsafe"
    assert s["collisions"] == 0
    assert s["min_clearance"] == pytest.approx(0.1)
    assert s["min_safety_clearance"] == pytest.approx(-0.1)
    assert "'a' and 'b'" in s["message"] and "t = 0.5 s" in s["message"]
    assert "0.1 m" in s["message"]


def test_verdict_collided_when_r_star_is_entered() -> None:
    r = _synthetic(-0.05)
    assert r.summary["status"] == "collided"


def test_verdict_reached_when_both_are_kept() -> None:
    r = _synthetic(0.25)  # 0.45 m apart, beyond r* + E
    assert r.summary["status"] == "reached"
    assert r.summary["min_safety_clearance"] == pytest.approx(0.05)


def test_verdict_tolerance_is_the_stated_one() -> None:
    """Inside the kept radii by half the tolerance: reached; by twice it: unsafe."""
    assert _synthetic(0.2 - SAFETY_TOL / 2).summary["status"] == "reached"
    assert _synthetic(0.2 - 2 * SAFETY_TOL).summary["status"] == "unsafe"


def test_a_detection_width_is_judged_at_r_star() -> None:
    """The same pass in a file whose E is the thesis's detection width: reached, and
    min_safety_clearance is measured against r* (the kept radius)."""
    r = _synthetic(0.1, DETECTION)
    assert r.summary["status"] == "reached"
    assert r.summary["min_safety_clearance"] == pytest.approx(0.1)


#: Two vehicles on straight lanes 0.3 m apart, passing each other.
LANES = TWO.format(meaning="", goal_a=3.0, start_b=3.0).replace(
    "start = [3.0, 0.0]", "start = [3.0, 0.3]").replace("goal = [5.0, 0.0]",
                                                         "goal = [0.0, 0.3]")


def test_cli_solve_exits_1_on_unsafe_and_compare_names_it(tmp_path: Path) -> None:
    """Two vehicles on straight lanes 0.3 m apart (r* = E = 0.1 m): the ``consensus``
    baseline (no avoidance) flies the lanes, clear of r* (0.2 m), inside r* + E (0.4 m):
    ``solve`` says unsafe with the pair and exits 1; ``relax`` keeps r* + E and reaches."""
    import json
    import subprocess
    import sys

    f = _file(tmp_path, LANES)

    def solve(method: str) -> tuple[int, dict]:
        out = subprocess.run([sys.executable, "-m", "trajopt", "solve", str(f), "--method",
                              method, "--json"], capture_output=True, text=True, timeout=300)
        return out.returncode, json.loads(out.stdout)

    code, s = solve("consensus")
    assert (code, s["status"]) == (1, "unsafe")
    assert s["collisions"] == 0 and s["min_safety_clearance"] == pytest.approx(-0.1)
    assert "'a' and 'b'" in s["message"]
    code, s = solve("relax")
    assert (code, s["status"]) == (0, "reached")
    assert s["min_safety_clearance"] >= -SAFETY_TOL


# -- every method keeps the kept radii -------------------------------------------------------
METHODS = ("relax", "scp", "nlp")

#: Bundled positions problems, each with every method that plans it here (the soccer
#: variants and the 3D crowd are run by tests/test_oracles.py and benchmarks/; nlp declines
#: teams above 40, scp's default warm start is the crowd).
BUNDLED = ("head_on_2", "cross_path_2d_3", "cross_path_3d_4", "formation_wedge_lf",
           "polygons_2d", "polygons_clutter_2d", "room_windows_1", "room_windows_4",
           "warehouse_aisles_8", "uav_three_region_tour", "soccer_play_off")
SLOW = {("warehouse_aisles_8", "nlp"), ("uav_three_region_tour", "nlp"),
        ("room_windows_4", "nlp"), ("polygons_2d", "nlp")}
RUNS = [pytest.param(name, m, marks=pytest.mark.slow if (name, m) in SLOW else ())
        for name in BUNDLED for m in METHODS] + [
    pytest.param("crowd_antipodal_2d_100", "relax", marks=pytest.mark.slow)]


@pytest.mark.parametrize(("name", "method"), RUNS)
def test_bundled_problems_keep_their_kept_radii(name: str, method: str) -> None:
    p = load(name)
    try:
        r = trajopt.solve(p, method)
    except ProblemError as e:  # a method that declines the file says so before any work
        pytest.skip(f"{method} declines {name}: {e}")
    assert_keeps(p, r)


CASES = [("antipodal", 2), ("random_swap", 2), ("antipodal", 3), ("random_swap", 3)]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(("kind", "dim"), CASES)
def test_issue_crowds_keep_r_star_plus_e(kind: str, dim: int, method: str) -> None:
    """The issue's table: N = 20, E = 0.03 m, r* = 0.09 m, neighbours 3 r* apart."""
    p = generated(kind, 20, dim, 3, E_ISSUE)
    r = trajopt.solve(p, method)
    assert_keeps(p, r)
    assert pair_gap(r.x, p.safety_radii) >= -SAFETY_TOL   # r* + E itself, for a margin


@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 6), dim=st.sampled_from([2, 3]), seed=st.integers(0, 10_000),
       kind=st.sampled_from(["antipodal", "random_swap"]),
       safety=st.sampled_from([0.01, 0.03, 0.09]))
def test_dense_random_teams_keep_their_kept_radii(n: int, dim: int, seed: int, kind: str,
                                                  safety: float) -> None:
    """Small random teams at the densest spacing the loader accepts for the kept radii
    (neighbours exactly 2 (r* + E) apart, the starts touching their safety radii) keep
    them with relax and scp (nlp is the slowest; it is run on the issue's crowds)."""
    spacing_radii = 2 * (R_STAR + safety) / R_STAR * (1 + 1e-9)
    p = generated(kind, n, dim, spacing_radii, safety, seed)
    for method in ("relax", "scp"):
        r = trajopt.solve(p, method)
        gap = kept_gap(p, r.x)
        assert gap >= -SAFETY_TOL, (method, gap)
        assert r.summary["status"] in ("reached", "stalled"), r.summary["message"]


def test_the_checker_sees_an_entry_between_samples() -> None:
    """The checker itself: a vehicle whose samples are far from a box and a ball but
    whose segment passes a corner 0.05 m off (radius 0.1 m), and two vehicles that cross
    between samples, are found inside by the expected depth."""
    from types import SimpleNamespace

    from trajopt.models.problem import BoxObstacle, SphereObstacle

    box = BoxObstacle(name="b", lo=np.array([0.0, 0.0]), hi=np.array([1.0, 1.0]))
    ball = SphereObstacle(name="s", center=np.array([5.0, 0.0]), radius=0.5)
    c = 2.0 + 0.05 * np.sqrt(2)  # the line x + y = c passes the corner (1, 1) 0.05 m off
    x = np.array([[[-1.0, c + 1.0]], [[c + 1.0, -1.0]]])  # one vehicle
    p = SimpleNamespace(obstacles=(box,))
    assert obstacle_gap(p, x, np.array([0.1])) == pytest.approx(-0.05, abs=1e-9)
    y = np.array([[[4.0, 0.6]], [[6.0, 0.6]]])
    assert obstacle_gap(SimpleNamespace(obstacles=(ball,)), y,
                        np.array([0.2])) == pytest.approx(-0.1, abs=1e-9)
    z = np.array([[[-1.0, 0.0], [1.0, 0.1]], [[1.0, 0.0], [-1.0, 0.1]]])
    assert pair_gap(z, np.array([0.1, 0.1])) == pytest.approx(-0.1, abs=1e-12)


def test_scp_s_crowd_fallback_flies_each_vehicle_at_its_own_kept_radius(write_problem):
    """With different widths E the fallback at the kept radii flies each vehicle at its own
    r* + E, not all at the smallest E (review M4): the crowd's trajectory keeps every
    pair's kept sum on the continuous segments."""
    from trajopt.metrics.positions import clearance_fields
    from trajopt.planners.positions_scp import crowd_warm, pair_sigma

    p = trajopt.load(write_problem("""
        family = "positions"
        [team]
        radius = 0.1
        max_step = 0.05
        [graph]
        topology = "complete"
        [consensus]
        protocol = "leaderless"
        gain = 0.5
        dt = 0.1
        max_steps = 2000
        [[agents]]
        name = "a"
        start = [-1.0, 0.0]
        goal = [1.0, 0.0]
        safety = 0.02
        [[agents]]
        name = "b"
        start = [1.0, 0.05]
        goal = [-1.0, 0.05]
        safety = 0.02
        [[agents]]
        name = "c"
        start = [0.0, -1.0]
        goal = [0.0, 1.0]
        safety = 0.2
        """))
    kept = np.asarray(p.kept_radii, float)
    np.testing.assert_allclose(kept, [0.12, 0.12, 0.3])
    sigma = pair_sigma(p.starts, p.goals, p.radii, kept)
    x, why = crowd_warm(p, sigma, inflate=1.0)
    assert x is not None, why
    f = clearance_fields(x, np.asarray(p.radii, float), kept, ())
    assert f["min_safety_clearance"] >= -1e-6, f
