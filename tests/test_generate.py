"""``[generate]`` tables: the loader's generic hook (merge rule, errors naming the file,
``generate.<key>`` and the fix) and the positions generators (geometry checked against
independent hand computations, determinism, units), plus the crowd metrics ``path_ratio``
and ``makespan_s`` against hand-worked trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import trajopt
from trajopt.core.errors import ProblemError
from trajopt.io.loader import parse_data
from trajopt.metrics.positions import makespan, path_ratio
from trajopt.models.problem import Agent
from trajopt.models.result import Outcome, Result


def gen(**params):
    """A positions document with a [generate] table."""
    return {"family": "positions", "generate": params}


def starts_goals(p):
    return (np.array([a.start for a in p.agents]), np.array([a.goal for a in p.agents]))


def min_pair_distance(x):
    """Brute force, independent of the k-d tree the generator uses."""
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    return float(d[np.triu_indices(len(x), 1)].min())


# -- positions generators ---------------------------------------------------------------

@pytest.mark.parametrize("n", [2, 3, 11, 32, 100])
def test_antipodal_circle_neighbours_exactly_spacing_apart(n):
    p = parse_data(gen(kind="antipodal", n=n, dim=2, radius=0.09, spacing_radii=3), "c.toml")
    s, g = starts_goals(p)
    np.testing.assert_allclose(g, -s, atol=1e-12)
    ring = np.linalg.norm(s, axis=1)
    np.testing.assert_allclose(ring, ring[0], rtol=1e-12)
    # neighbours along the circle (sorted by angle) are all exactly 0.27 m apart
    order = np.argsort(np.arctan2(s[:, 1], s[:, 0]))
    chords = np.linalg.norm(s[order] - np.roll(s[order], -1, axis=0), axis=1)
    np.testing.assert_allclose(chords, 0.27, rtol=1e-9)
    assert min_pair_distance(s) == pytest.approx(0.27, rel=1e-9)
    assert ring[0] == pytest.approx(0.27 / (2 * math.sin(math.pi / n)))


@pytest.mark.parametrize("n", [11, 32, 100, 300])
def test_antipodal_shell_closest_starts_exactly_spacing_apart(n):
    p = parse_data(gen(kind="antipodal", n=n, dim=3, spacing=0.27), "s.toml")
    s, g = starts_goals(p)
    np.testing.assert_allclose(g, -s, atol=1e-12)
    ring = np.linalg.norm(s, axis=1)
    np.testing.assert_allclose(ring, ring[0], rtol=1e-12)
    assert min_pair_distance(s) == pytest.approx(0.27, rel=1e-9)
    # Fibonacci points are nearly uniform: every start's nearest neighbour is close to the
    # spacing (not only the closest pair), so "neighbouring starts 3 r* apart" holds
    d = np.linalg.norm(s[:, None] - s[None], axis=-1) + np.eye(n) * 1e9
    assert d.min(axis=1).max() < 1.5 * 0.27
    assert min_pair_distance(g) == pytest.approx(0.27, rel=1e-9)


@pytest.mark.parametrize("dim", [2, 3])
def test_spacing_just_above_touching_is_accepted(dim):
    """The edge of what the generator accepts: neighbours 2.001 r* apart (gaps of 90 um)
    when E = 0; with E > 0 (a kept margin) the edge is 2 (r* + E), and just below it the
    generator names the field and the fix."""
    p = parse_data(gen(kind="antipodal", n=20, dim=dim, spacing_radii=2.001, safety=0.0),
                   "t.toml")
    assert min_pair_distance(p.starts) == pytest.approx(2.001 * 0.09, rel=1e-9)
    assert min_pair_distance(p.starts) > 0.18
    edge = 2 * (0.09 + 0.03) / 0.09
    p = parse_data(gen(kind="antipodal", n=20, dim=dim, spacing_radii=edge * (1 + 1e-6),
                       safety=0.03), "t.toml")
    assert min_pair_distance(p.starts) >= 2 * p.kept_radii.max()
    with pytest.raises(ProblemError, match="spacing_radii") as e:
        parse_data(gen(kind="antipodal", n=20, dim=dim, spacing_radii=edge * (1 - 1e-3),
                       safety=0.03), "t.toml")
    assert "safety" in e.value.fix


def test_standard_crowd_case_defaults():
    """r* = 0.09 m, 1 m/s, max_step = r*/2 = 0.045 m, dt = 0.045 s, 3 r* spacing."""
    p = parse_data(gen(kind="antipodal", n=11), "d.toml")
    assert p.dim == 2 and p.n == 11
    a = p.agents[0]
    assert a.radius == 0.09 and a.step_limit == pytest.approx(0.045)
    assert p.dt == pytest.approx(0.045)
    assert a.step_limit / p.dt == pytest.approx(1.0)  # the speed
    assert p.protocol == "leaderless"
    assert np.allclose(p.goals, -p.starts)
    assert min_pair_distance(p.starts) == pytest.approx(0.27)
    assert 'generate: kind = "antipodal", n = 11' in p.description
    assert "Antipodal swap: 11 vehicles on a circle" in p.description


@pytest.mark.parametrize("given_, want", [
    ({"speed": 2.0}, (2.0, 0.045, 0.0225)),
    ({"speed": 2.0, "dt": 0.01}, (2.0, 0.02, 0.01)),
    ({"max_step": 0.03, "dt": 0.01}, (3.0, 0.03, 0.01)),
    ({"dt": 0.09}, (0.5, 0.045, 0.09)),
    ({"max_step": 0.02}, (1.0, 0.02, 0.02)),
    ({"speed": 0.5, "max_step": 0.02}, (0.5, 0.02, 0.04)),
])
def test_speed_step_and_dt(given_, want):
    p = parse_data(gen(kind="antipodal", n=4, **given_), "k.toml")
    speed, step, dt = want
    assert p.agents[0].step_limit == pytest.approx(step)
    assert p.dt == pytest.approx(dt)
    assert p.agents[0].step_limit / p.dt == pytest.approx(speed)


def test_file_units_apply_to_parameters_and_output():
    """In mm / ms, the parameters are read in those units and the generated tables are
    written in them too, so the problem is the same as in metres and seconds."""
    si = parse_data(gen(kind="antipodal", n=6, dim=3, radius=0.09, safety=0.01, spacing=0.3,
                        speed=1.5, dt=0.02), "si.toml")
    mm = parse_data({"family": "positions", "units": {"length": "mm", "time": "ms"},
                     "generate": dict(kind="antipodal", n=6, dim=3, radius=90, safety=10,
                                      spacing=300, speed=1.5, dt=20)}, "mm.toml")
    np.testing.assert_allclose(mm.starts, si.starts, atol=1e-12)
    np.testing.assert_allclose(mm.goals, si.goals, atol=1e-12)
    assert mm.dt == pytest.approx(si.dt)
    assert mm.agents[0].radius == pytest.approx(0.09)
    assert mm.agents[0].safety == pytest.approx(0.01)
    assert mm.agents[0].step_limit == pytest.approx(si.agents[0].step_limit)


def test_jitter_moves_starts_within_the_ball_and_keeps_goals():
    exact = parse_data(gen(kind="antipodal", n=32), "e.toml")
    p = parse_data(gen(kind="antipodal", n=32, jitter=0.01, seed=3), "j.toml")
    moved = np.linalg.norm(p.starts - exact.starts, axis=1)
    assert (moved <= 0.01 + 1e-12).all() and (moved > 0).all()
    np.testing.assert_allclose(p.goals, exact.goals, atol=1e-12)
    again = parse_data(gen(kind="antipodal", n=32, jitter=0.01, seed=3), "j.toml")
    np.testing.assert_array_equal(again.starts, p.starts)
    other = parse_data(gen(kind="antipodal", n=32, jitter=0.01, seed=4), "j.toml")
    assert not np.allclose(other.starts, p.starts)


@settings(max_examples=15, deadline=None)
@given(n=st.integers(2, 40), dim=st.sampled_from([2, 3]), seed=st.integers(0, 10_000),
       spacing_radii=st.floats(2.2, 6.0))
def test_random_swap_spacing_box_and_determinism(n, dim, seed, spacing_radii):
    params = dict(kind="random_swap", n=n, dim=dim, seed=seed, spacing_radii=spacing_radii)
    p = parse_data(gen(**params), "r.toml")
    s, g = starts_goals(p)
    spacing = spacing_radii * 0.09
    side = 2 * spacing * n ** (1 / dim)
    for pts in (s, g):
        assert min_pair_distance(pts) > spacing
        assert np.abs(pts).max() <= side / 2
    q = parse_data(gen(**params), "r.toml")
    np.testing.assert_array_equal(starts_goals(q)[0], s)
    np.testing.assert_array_equal(starts_goals(q)[1], g)


def test_random_swap_box_and_density():
    p = parse_data(gen(kind="random_swap", n=20, box=3.0, seed=1), "b.toml")
    assert np.abs(p.starts).max() <= 1.5 and np.abs(p.goals).max() <= 1.5
    # 20 vehicles at 5 per square metre: a 2 m square
    d = parse_data(gen(kind="random_swap", n=20, density=5.0, seed=1), "b.toml")
    assert np.abs(d.starts).max() <= 1.0
    # density per cubic millimetre in a mm file: the same 2 m cube for 3D
    mm = parse_data({"family": "positions", "units": {"length": "mm"},
                     "generate": dict(kind="random_swap", n=20, dim=3, radius=90,
                                      density=2.5e-9, seed=1)}, "mm.toml")
    assert 0.5 < np.abs(mm.starts).max() <= 1.0


def test_explicit_tables_win_key_by_key():
    doc = gen(kind="antipodal", n=5)
    doc["consensus"] = {"max_steps": 77, "gain": 3.0}
    doc["team"] = {"safety": 0.02}
    p = parse_data(doc, "m.toml")
    assert p.max_steps == 77 and p.gain == 3.0  # the file's keys
    assert p.dt == pytest.approx(0.045) and p.protocol == "leaderless"  # the generator's
    assert p.agents[0].safety == 0.02 and p.agents[0].radius == 0.09
    doc = gen(kind="antipodal", n=5)
    doc["description"] = "mine"
    assert parse_data(doc, "m.toml").description.startswith("mine\nAntipodal swap")


def test_bundled_crowds_load():
    for dim in (2, 3):
        p = trajopt.load(f"crowd_antipodal_{dim}d_100")
        assert p.n == 100 and p.dim == dim
        assert p.agents[0].radius == pytest.approx(0.09)
        assert p.agents[0].step_limit == pytest.approx(0.045) and p.dt == pytest.approx(0.045)
        assert min_pair_distance(p.starts) == pytest.approx(0.27)
        np.testing.assert_allclose(p.goals, -p.starts)


# -- errors --------------------------------------------------------------------------

BAD = [
    ({"kind": "antipodl", "n": 4}, "generate.kind", "did you mean 'antipodal'"),
    ({"kind": "spiral", "n": 4}, "generate.kind", "antipodal, random_swap"),
    ({"n": 4}, "generate.kind", "antipodal, random_swap"),
    ({"kind": "antipodal"}, "generate.n", "required"),
    ({"kind": "antipodal", "n": 1}, "generate.n", "at least 2"),
    ({"kind": "antipodal", "n": 2001}, "generate.n", "at most 2000"),
    ({"kind": "antipodal", "n": 4, "dim": 4}, "generate.dim", "at most 3"),
    ({"kind": "antipodal", "n": 4, "radius": 0}, "generate.radius", "positive"),
    ({"kind": "antipodal", "n": 4, "safety": -1}, "generate.safety", "at least 0"),
    ({"kind": "antipodal", "n": 4, "spacing_radii": 2}, "generate.spacing_radii", "overlap"),
    ({"kind": "antipodal", "n": 4, "spacing": 0.18}, "generate.spacing", "spacing > 2 radius"),
    ({"kind": "antipodal", "n": 4, "spacing": 0.3, "spacing_radii": 3},
     "generate.spacing_radii", "keep one"),
    ({"kind": "antipodal", "n": 4, "speed": 1, "max_step": 0.04, "dt": 0.04}, "generate.dt",
     "at most two"),
    ({"kind": "antipodal", "n": 4, "speed": -1}, "generate.speed", "positive"),
    ({"kind": "antipodal", "n": 4, "jitter": 0.05}, "generate.jitter", "jitter <"),
    ({"kind": "antipodal", "n": 4, "spacng": 0.3}, "generate.spacng", "did you mean 'spacing'"),
    ({"kind": "antipodal", "n": 4, "box": 3}, "generate.box", "not a known key"),
    ({"kind": "random_swap", "n": 50, "box": 1.0}, "generate.box", "larger box"),
    ({"kind": "random_swap", "n": 50, "density": 400.0}, "generate.density", "larger box"),
    ({"kind": "random_swap", "n": 5, "box": 3, "density": 1}, "generate.density", "keep one"),
    ({"kind": "random_swap", "n": 5, "jitter": 0.01}, "generate.jitter", "not a known key"),
    ({"kind": "random_swap", "n": 5, "seed": -1}, "generate.seed", "at least 0"),
]


@pytest.mark.parametrize("table, field, words", BAD)
def test_bad_generate_names_file_field_and_fix(table, field, words):
    with pytest.raises(ProblemError) as e:
        parse_data(gen(**table), "bad.toml")
    msg = str(e.value)
    assert msg.startswith("bad.toml: field '" + field + "'"), msg
    assert words in msg, msg


def test_generated_key_clash_with_explicit_data():
    doc = gen(kind="antipodal", n=3)
    doc["agents"] = [{"start": [0, 0], "goal": [1, 0]}]
    with pytest.raises(ProblemError, match="field 'generate'.*generates 'agents'.*remove"):
        parse_data(doc, "clash.toml")


def test_generate_must_be_a_table_and_family_must_have_generators():
    with pytest.raises(ProblemError, match="field 'generate'.*must be a table"):
        parse_data({"family": "positions", "generate": 3}, "t.toml")
    with pytest.raises(ProblemError, match="'tracking' has no generators"):
        parse_data({"family": "tracking", "generate": {"kind": "x"}}, "t.toml")
    with pytest.raises(ProblemError, match="field 'family'.*not a known family"):
        parse_data({"family": "crowds", "generate": {"kind": "x"}}, "t.toml")


def test_bad_description_type_is_the_parsers_error():
    doc = gen(kind="antipodal", n=3)
    doc["description"] = 3
    with pytest.raises(ProblemError, match="field 'description'.*must be a string"):
        parse_data(doc, "d.toml")


def test_generated_problem_still_validated_by_the_family():
    """The family's own checks apply to the merged document (here: dt too large for the
    consensus step, from an explicit gain)."""
    doc = gen(kind="antipodal", n=4)
    doc["consensus"] = {"gain": 100.0}
    with pytest.raises(ProblemError, match="consensus.dt"):
        parse_data(doc, "v.toml")


def test_cli_solves_a_generated_file(write_problem, capsys):
    from trajopt.cli import main

    path = write_problem('family = "positions"\n[generate]\nkind = "antipodal"\nn = 2\n'
                         '[method]\ndefault = "consensus"\n')
    assert main(["check", str(path)]) == 0
    assert "2 agents" in capsys.readouterr().out


# -- crowd metrics ------------------------------------------------------------------

def _result(t, x, targets, tol=0.01):
    from trajopt.families.positions import PositionsProblem
    from trajopt.models.problem import GraphSpec, frozen_array

    n, d = x.shape[1:]
    agents = tuple(Agent(name=f"a{i}", start=frozen_array(x[0, i]),
                         goal=frozen_array(targets[i]), offset=None, radius=0.01,
                         safety=0.0, max_step=10.0) for i in range(n))
    p = PositionsProblem(name="hand", family="positions", dim=d, agents=agents,
                         graph=GraphSpec(adjacency=frozen_array(np.ones((n, n)) - np.eye(n)),
                                         topology="complete", directed=False),
                         goal_tolerance=tol)
    return Result(problem=p, method="hand", outcome=Outcome.CONVERGED, t=np.asarray(t, float),
                  x=x, targets=targets, radii=np.full(n, 0.01), safety_radii=np.full(n, 0.01))


def test_path_ratio_and_makespan_by_hand():
    """Vehicle 0 flies (0,0) -> (2,0) -> (2,2): path 4, straight 2*sqrt(2); vehicle 1
    goes straight (0,5) -> (3,5) in one step and waits. Ratio (4 + 3) / (2 sqrt 2 + 3).
    Vehicle 0 enters the 0.5 m ball about (2, 2) on its second segment at y = 1.5, i.e.
    three quarters of the way from t = 1 to t = 3: makespan 2.5 s."""
    t = [0.0, 1.0, 3.0, 4.0]
    x = np.array([[[0, 0], [0, 5]], [[2, 0], [3, 5]], [[2, 2], [3, 5]], [[2, 2], [3, 5]]],
                 float)
    goals = np.array([[2.0, 2.0], [3.0, 5.0]])
    assert path_ratio(x, [goals]) == pytest.approx(7 / (2 * math.sqrt(2) + 3))
    assert makespan(np.array(t), x, goals, 0.5) == pytest.approx(2.5)
    s = trajopt.evaluate(_result(t, x, goals, tol=0.5))
    assert s["path_ratio"] == pytest.approx(7 / (2 * math.sqrt(2) + 3))
    assert s["makespan_s"] == pytest.approx(2.5)


def test_makespan_counts_the_last_departure_and_none_when_unsettled():
    """A vehicle that reaches its goal, leaves it (to let another pass) and comes back
    settles only on its return; a team that ends outside never settles."""
    t = np.arange(5.0)
    x = np.array([[[0.0, 0]], [[1.0, 0]], [[1.0, 1]], [[1.0, 0]], [[1.0, 0]]])
    goal = np.array([[1.0, 0.0]])
    # out of the 0.5 ball at t = 2, back in on (2, 3) at y = 0.5: s = 0.5 -> 2.5 s
    assert makespan(t, x, goal, 0.5) == pytest.approx(2.5)
    assert makespan(t[:3], x[:3], goal, 0.5) is None
    assert makespan(t, x, x[0], 10.0) == 0.0
    # straight ratio 1; a team that does not move has no ratio
    assert path_ratio(x[:2], [x[1]]) == pytest.approx(1.0)
    assert path_ratio(x[:1], [x[0]]) is None


def test_path_ratio_of_a_tour_uses_the_legs():
    x = np.array([[[0.0, 0.0]], [[1.0, 0.0]], [[1.0, 1.0]], [[0.0, 1.0]]])
    legs = [np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]])]
    # straight chain 1 + sqrt(2); flown 3
    assert path_ratio(x, legs) == pytest.approx(3 / (1 + math.sqrt(2)))


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000))
def test_makespan_matches_dense_sampling(seed):
    """Against the definition, evaluated on a fine time grid of the straight segments."""
    rng = np.random.default_rng(seed)
    K, n = 6, 3
    t = np.cumsum(rng.uniform(0.1, 1.0, K)) - 0.3
    x = rng.uniform(-1, 1, (K, n, 2))
    goals = x[-1] + rng.uniform(-0.2, 0.2, (n, 2))
    tol = 0.3
    got = makespan(t, x, goals, tol)
    s = np.linspace(0, 1, 2001)[:, None, None]
    fine_t = np.concatenate([t[k] + s[:, 0, 0] * (t[k + 1] - t[k]) for k in range(K - 1)])
    fine_x = np.concatenate([x[k] + s * (x[k + 1] - x[k]) for k in range(K - 1)])
    out = (np.linalg.norm(fine_x - goals, axis=-1) > tol).any(axis=1)
    if out[-1]:
        assert got is None
        return
    want = (fine_t[np.flatnonzero(out)[-1] + 1] if out.any() else fine_t[0]) - t[0]
    step = (t[1:] - t[:-1]).max() / 2000
    assert got == pytest.approx(want, abs=step + 1e-9)


def _crowd(team: dict | None = None, **generate):
    doc = {"family": "positions", "generate": {"kind": "antipodal", "dim": 2, "n": 20,
                                               "radius": 0.09, **generate}}
    if team is not None:
        doc["team"] = team
    return parse_data(doc)


def test_a_generated_crowd_honours_the_file_s_safety_meaning():
    """The thesis's regime (E >= r*/2, starts 3 r* apart) overlaps safety regions: refused
    where E is a kept margin (the default), accepted where the file says E is the
    detection width, and its starts then clear r* (review M3)."""
    with pytest.raises(ProblemError, match="safety_meaning"):
        _crowd(safety=0.09, spacing_radii=3)
    p = _crowd({"safety_meaning": "detection"}, safety=0.09, spacing_radii=3)
    assert p.n == 20 and np.allclose(p.kept_radii, 0.09)
    gaps = np.linalg.norm(p.starts[:, None] - p.starts[None], axis=-1)
    assert gaps[~np.eye(20, dtype=bool)].min() >= 2 * 0.09


@pytest.mark.parametrize("team, limit", [(None, (0.27 - 2 * 0.12) / 2),
                                         ({"safety_meaning": "detection"}, (0.27 - 0.18) / 2)])
def test_jitter_is_checked_against_the_kept_radii_on_its_own_field(team, limit):
    """A jitter that would let two starts enter each other's kept radii is refused on
    ``generate.jitter`` (a field the user wrote), not later on a generated
    ``agents[k].start`` the user cannot move."""
    with pytest.raises(ProblemError, match=r"generate\.jitter") as e:
        _crowd(team, safety=0.03, spacing_radii=3, jitter=limit * 1.001, seed=3)
    assert f"{limit:.4g}" in str(e.value)
    p = _crowd(team, safety=0.03, spacing_radii=3, jitter=limit * 0.999, seed=3)
    assert p.n == 20
