"""Networks (issue 11, deliverable 4; trajopt.models.network): switching graphs, range-based
neighbourhoods and lossy links for the consensus protocols of every family.

The theory the property test checks (thesis 1.3, citing Moreau 2005 and Ren and Beard
2005): the discrete Laplacian protocol x(k+1) = x(k) - dt L(k) x(k), with dt d_max < 1 so
that every step is a convex combination with a positive self-weight, reaches consensus
when the union of the graphs over every interval of bounded length has a rooted spanning
tree. Holding the last received value makes each update a convex combination of current
and past states, so the team still agrees (bounded delays) and never leaves the hull of
its starts. Without the spanning tree the groups that hear nobody outside settle apart.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trajopt import api
from trajopt.core.errors import ProblemError
from trajopt.io import loader
from trajopt.models.network import Network, NetworkSpec, Phase, agreement

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"

# -- the model alone, against the theory ----------------------------------------------------


@st.composite
def schedules(draw, spanning: bool = True):
    """A random schedule of 1-4 phases on n = 2..5 agents (each phase a random digraph, up
    for 1-5 steps); with ``spanning`` the edges of a random rooted spanning tree are spread
    over the phases, so that the union over each period has one."""
    n = draw(st.integers(2, 5))
    k = draw(st.integers(1, 4))
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    masks = [rng.random((n, n)) < 0.2 for _ in range(k)]
    if spanning:
        order = rng.permutation(n)
        for m in range(1, n):
            parent = order[rng.integers(0, m)]
            masks[rng.integers(0, k)][order[m], parent] = True
    for m in masks:
        np.fill_diagonal(m, False)
    steps = [draw(st.integers(1, 5)) for _ in range(k)]
    loss = draw(st.sampled_from([0.0, 0.2, 0.5]))
    spec = NetworkSpec(loss=loss, seed=draw(st.integers(0, 10 ** 6)),
                       schedule=tuple(Phase(mask=m, steps=s) for m, s in zip(masks, steps,
                                                                              strict=True)))
    return spec, rng.uniform(-1.0, 1.0, (n, 2))


def _run(spec: NetworkSpec, x0: np.ndarray, steps: int) -> tuple[np.ndarray, Network]:
    n = len(x0)
    net = Network(spec, np.ones((n, n)) - np.eye(n), x0)
    dt = 1.0 / (2 * (n - 1))  # dt d_max = 1/2: a convex combination, self-weight >= 1/2
    x = x0.copy()
    for k in range(steps):
        net.step(k, x)
        x = x - dt * (net @ x)
    return x, net


#: step cap of the convergence test (see its docstring)
MAX_STEPS = 40_000


@settings(max_examples=25, deadline=None)
@given(schedules())
def test_switching_lossy_consensus_when_the_union_has_a_spanning_tree(case):
    """Consensus is reached, whatever the draw: the theorem gives geometric convergence but
    no rate that a fixed step count could be derived from (the contraction per period can be
    as weak as (1/2)^(n B) for the self-weight 1/2 over n phases of B steps, further slowed
    by lost messages), so the test runs until the spread is down by 1e-6 and bounds only
    the count, generously: the old fixed 800 steps failed on a draw that needed ~920; the
    slowest of 20 000 draws of this strategy (n = 4, 2 phases, no loss) needed 3 200 steps,
    the slowest of 3 000 others 3 130, and MAX_STEPS is over 12 times that. A run that does
    not converge at all hits it."""
    spec, x0 = case
    spread0 = np.linalg.norm(x0 - x0.mean(0), axis=1).max()
    n = len(x0)
    net = Network(spec, np.ones((n, n)) - np.eye(n), x0)
    dt = 1.0 / (2 * (n - 1))
    x, k, spread = x0.copy(), 0, spread0
    while spread > 1e-6 * spread0 and k < MAX_STEPS:
        net.step(k, x)
        x = x - dt * (net @ x)
        k += 1
        if k % 100 == 0:
            spread = agreement(x)[1]
    assert spread <= 1e-6 * spread0, f"no consensus after {k} steps (spread {spread:.3g})"
    # convex combinations only: the agreed value lies in the box hull of the starts
    assert (x >= x0.min(axis=0) - 1e-12).all() and (x <= x0.max(axis=0) + 1e-12).all()
    assert net.diagnosis() == ""


@settings(max_examples=15, deadline=None)
@given(schedules(spanning=False), st.integers(0, 3))
def test_two_groups_that_never_hear_each_other_split(case, cut):
    """Agents 0..c and c+1..n-1 (c = cut mod (n-1)) share no edge in any phase: with
    different starts the groups settle apart, and the diagnosis names them."""
    spec, x0 = case
    n = len(x0)
    c = cut % (n - 1)
    a, b = np.arange(n) <= c, np.arange(n) > c
    phases = []
    for ph in spec.schedule:
        m = ph.mask.copy()
        m[np.ix_(a, b)] = False
        m[np.ix_(b, a)] = False
        phases.append(Phase(mask=m, steps=ph.steps))
    spec = NetworkSpec(loss=spec.loss, seed=spec.seed, schedule=tuple(phases))
    x0 = x0.copy()
    x0[a] += 5.0  # the groups start apart
    x, net = _run(spec, x0, 400)
    # each group stays in the hull of its own starts ([4, 6] and [-1, 1]): they never meet
    assert x[a].min() >= 4.0 - 1e-12 and x[b].max() <= 1.0 + 1e-12
    assert "no spanning tree" in net.diagnosis()


def test_loss_holds_the_last_value_received():
    """Agent 1 listens to agent 0 only; with p = 0.5 its update uses x0 as last delivered."""
    spec = NetworkSpec(loss=0.5, seed=3)
    A = np.array([[0.0, 0.0], [1.0, 0.0]])
    x = np.array([[0.0], [10.0]])
    net = Network(spec, A, x)
    held = x[0].copy()
    for k in range(40):
        x_k = np.array([[float(k + 1)], [10.0]])  # agent 0 moves; agent 1 is held still
        net.step(k, x_k)
        delivered = net.heard[1, 0] == k
        held = x_k[0] if delivered else held
        assert (net @ x_k)[1, 0] == pytest.approx(10.0 - held[0])
        assert (net @ x_k)[0, 0] == 0.0
    assert 0 < net.stats["lost"] < 40


def test_range_masks_edges_between_far_agents():
    spec = NetworkSpec(range=1.5)
    A = np.ones((3, 3)) - np.eye(3)
    x = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]])
    net = Network(spec, A, x)
    net.step(0, x)
    assert (net.A != 0).tolist() == [[False, True, False], [True, False, False],
                                     [False, False, False]]
    u = np.array([[1.0, 0, 0], [np.cos(0.4), np.sin(0.4), 0], [0, 0, 1.0]])  # 0.4 rad
    ang = Network(NetworkSpec(range=np.radians(30), metric="angle"), A, u)
    ang.step(0, u)
    assert (ang.A != 0).sum() == 2 and ang.A[0, 1] and ang.A[1, 0]


def test_schedule_cycles_or_holds_its_last_phase():
    m1, m2 = np.eye(2, dtype=bool)[::-1], np.zeros((2, 2), bool)
    spec = NetworkSpec(schedule=(Phase(mask=m1, steps=2), Phase(mask=m2, steps=1)))
    assert [spec.mask_at(k).any() for k in range(7)] == [True, True, False] * 2 + [True]
    once = NetworkSpec(schedule=spec.schedule, repeat=False)
    assert [once.mask_at(k).any() for k in range(6)] == [True, True, False, False, False,
                                                          False]


# -- problem files: parsing and validation --------------------------------------------------

_RENDEZVOUS = """
family = "positions"
[team]
radius = 0.0
max_step = 0.1
[graph]
topology = "complete"
[consensus]
protocol = "rendezvous"
dt = 0.1
max_steps = 600
goal_tolerance = 0.001
[method]
default = "consensus"
[[agents]]
name = "a"
start = [0, 0]
[[agents]]
name = "b"
start = [1, 0]
[[agents]]
name = "c"
start = [0, 1]
[[agents]]
name = "d"
start = [1, 1]
"""

_SCHEDULE = """
[network]
{extra}
[[network.schedule]]
steps = 3
graph = {{ edges = [["a", "b"], ["b", "a"]] }}
[[network.schedule]]
steps = 2
graph = {{ edges = [["c", "d"], ["d", "c"]{join}] }}
"""


def _rendezvous(write_problem, extra: str = "", join: str = "", tail: str | None = None):
    net = _SCHEDULE.format(extra=extra, join=join) if tail is None else tail
    return write_problem(_RENDEZVOUS + net)


@pytest.mark.parametrize("table, field, words", [
    ("[network]\nloss = 1.0", "network.loss", "0 <= loss < 1"),
    ("[network]\nloss = -0.1", "network.loss", "0 <= loss < 1"),
    ("[network]\nrange = 0", "network.range", "range ="),
    ("[network]\nseed = -1", "network.seed", None),
    ("[network]\nschedule = []", "network.schedule", "[[network.schedule]]"),
    ("[network]\nlos = 0.1", "network.los", "loss"),
    ("[network]\n[[network.schedule]]\ngraph = { topology = \"cycle\" }",
     "network.schedule[0]", "steps"),
    ("[network]\n[[network.schedule]]\nsteps = 1\nduration = 0.1\n"
     "graph = { topology = \"cycle\" }", "network.schedule[0]", "steps"),
    ("[network]\n[[network.schedule]]\nduration = 0.15\ngraph = { topology = \"cycle\" }",
     "network.schedule[0].duration", "multiple of consensus.dt"),
    ("[network]\n[[network.schedule]]\nsteps = 0\ngraph = { topology = \"cycle\" }",
     "network.schedule[0].steps", None),
    ("[network]\n[[network.schedule]]\nsteps = 2", "network.schedule[0].graph", "graph ="),
    ("[network]\n[[network.schedule]]\nsteps = 2\ngraph = { edges = [[0, 9]] }",
     "network.schedule[0].graph.edges[0]", None),
])
def test_bad_network_tables_name_file_field_and_fix(write_problem, table, field, words):
    path = _rendezvous(write_problem, tail=table)
    with pytest.raises(ProblemError) as e:
        loader.load(path)
    assert e.value.field == field
    assert str(path) in str(e.value)
    if words:
        assert words in (e.value.fix or "")


def test_a_scheduled_edge_must_be_a_link_of_the_graph(write_problem):
    text = _RENDEZVOUS.replace('topology = "complete"', 'edges = [[1, 0], [2, 1], [3, 2]]')
    path = write_problem(text + _SCHEDULE.format(extra="", join=""))
    with pytest.raises(ProblemError) as e:
        loader.load(path)
    assert e.value.field == "network.schedule[0].graph"
    assert "add [0, 1] to [graph]" in e.value.fix


def test_durations_become_steps_and_check_accepts(write_problem):
    from trajopt.cli import main

    path = _rendezvous(write_problem, tail="[network]\nloss = 0.2\nseed = 7\nrange = 2.0\n"
                       "repeat = false\n[[network.schedule]]\nduration = 0.3\n"
                       "graph = { topology = \"cycle\" }")
    p = loader.load(path)
    assert p.network.schedule[0].steps == 3 and p.network.loss == 0.2
    assert p.network.range == 2.0 and not p.network.repeat
    assert main(["check", str(path)]) == 0


def test_methods_that_do_not_model_the_network_decline(write_problem):
    path = _rendezvous(write_problem, tail="[network]\nloss = 0.1")
    p = loader.load(path)
    with pytest.raises(ProblemError) as e:
        api.solve(p, "nlp")
    assert e.value.field == "method.nlp" and "[network]" in e.value.fix


# -- the planners ---------------------------------------------------------------------------

def test_union_without_spanning_tree_stalls_and_says_so(write_problem):
    r = api.solve(loader.load(_rendezvous(write_problem)))
    assert r.summary["status"] == "stalled"
    msg = r.summary["message"]
    assert "no spanning tree" in msg and "{a, b}" in msg and "{c, d}" in msg
    # the two pairs met each other, not the team: 0.5 m apart at the end
    assert np.linalg.norm(r.x[-1, 0] - r.x[-1, 1]) < 1e-3
    assert np.linalg.norm(r.x[-1, 0] - r.x[-1, 2]) > 0.4


@pytest.mark.parametrize("extra", ["", "loss = 0.3\nseed = 4"])
def test_union_with_spanning_tree_reaches_agreement(write_problem, extra):
    r = api.solve(loader.load(_rendezvous(write_problem, extra=extra, join=', ["c", "b"]')))
    assert r.summary["status"] == "reached", r.summary["message"]
    assert r.summary["goal_error_max"] <= 1e-3
    if extra:
        assert r.stats["network"]["lost"] > 0


def test_range_based_neighbourhoods_split_far_clusters(write_problem):
    text = _RENDEZVOUS.replace("start = [0, 1]", "start = [5, 5]").replace(
        "start = [1, 1]", "start = [6, 5]")
    near = api.solve(loader.load(write_problem(text + "[network]\nrange = 2.0", "near")))
    assert near.summary["status"] == "stalled" and "no spanning tree" in near.message
    far = api.solve(loader.load(write_problem(text + "[network]\nrange = 10.0", "far")))
    assert far.summary["status"] == "reached"


def test_zero_loss_network_is_bit_identical_to_none(write_problem):
    """[network] with nothing switched on runs the same arithmetic as no table."""
    text = (PROBLEMS / "soccer_free_kick_defence.toml").read_text()
    plain = api.solve(loader.load(write_problem(text, "plain")), "relax")
    netted = api.solve(loader.load(write_problem(text + "\n[network]\nloss = 0.0\n", "net")),
                       "relax")
    assert np.array_equal(plain.x, netted.x)


SOCCER = [PROBLEMS / f"soccer_{k}.toml" for k in ("play_off", "free_kick_defence",
                                                  "corner_kick_defence")]


@pytest.mark.parametrize("loss", [0.1, 0.3])
@pytest.mark.parametrize("path", SOCCER, ids=lambda p: p.stem)
def test_soccer_relax_has_no_collision_under_loss(write_problem, path, loss):
    """Relax on the bundled soccer problems with lossy links: the judge's continuous
    (segment-wise) clearance check finds no collision, and the team still arrives."""
    text = path.read_text() + f"\n[network]\nloss = {loss}\nseed = 11\n"
    r = api.solve(loader.load(write_problem(text, path.stem)), "relax")
    assert r.summary["collisions"] == 0 and r.summary["min_clearance"] >= 0
    assert r.summary["status"] == "reached", r.summary["message"]
    assert r.stats["network"]["lost"] > 0


def test_same_seed_same_run_other_seed_other_run(write_problem):
    text = _RENDEZVOUS + "[network]\nloss = 0.4\nseed = {seed}\n"
    runs = [api.solve(loader.load(write_problem(text.format(seed=s), f"s{i}")))
            for i, s in enumerate([5, 5, 6])]
    assert np.array_equal(runs[0].x, runs[1].x)
    assert runs[0].x.shape != runs[2].x.shape or not np.array_equal(runs[0].x, runs[2].x)


def test_sphere_and_attitudes_run_over_lossy_networks(write_problem):
    sph = (PROBLEMS / "sphere_rendezvous_t2.toml").read_text()
    r = api.solve(loader.load(write_problem(sph + "\n[network]\nloss = 0.3\nseed = 2\n",
                                            "sph")), "relax")
    assert r.summary["status"] == "reached" and r.stats["network"]["lost"] > 0
    att = (PROBLEMS / "att_4_5_1_rendezvous.toml").read_text()
    r = api.solve(loader.load(write_problem(att + "\n[network]\nloss = 0.3\nseed = 2\n",
                                            "att")), "relax")
    assert r.summary["status"] == "reached" and r.stats["network"]["lost"] > 0


def test_sphere_and_attitude_teams_split_without_a_spanning_tree(write_problem):
    """The same documented behaviour in the other families: two groups that never hear
    each other end stalled with the groups named."""
    sph = (PROBLEMS / "sphere_rendezvous_t2.toml").read_text().replace(
        "max_steps = 3000", "max_steps = 300")
    sph += ('\n[network]\n[[network.schedule]]\nsteps = 2\ngraph = { edges = [["v1", "v2"], '
            '["v2", "v3"], ["v3", "v1"]] }\n[[network.schedule]]\nsteps = 3\ngraph = { edges = '
            '[["v4", "v5"], ["v5", "v6"], ["v6", "v7"], ["v7", "v8"], ["v8", "v9"], '
            '["v9", "v10"], ["v10", "v4"]] }\n')
    r = api.solve(loader.load(write_problem(sph, "sph_split")), "relax")
    assert r.summary["status"] == "stalled"
    assert "{v1, v2, v3}; {v4, v5, v6, v7, v8, v9, v10}" in r.message
    att = (PROBLEMS / "att_4_5_1_rendezvous.toml").read_text().replace(
        "max_steps = 600", "max_steps = 150")
    att += ('\n[network]\n[[network.schedule]]\nsteps = 2\ngraph = { edges = [["SC1", "SC2"], '
            '["SC2", "SC1"]] }\n[[network.schedule]]\nsteps = 3\ngraph = { edges = '
            '[["SC3", "SC4"], ["SC4", "SC3"]] }\n')
    r = api.solve(loader.load(write_problem(att, "att_split")), "relax")
    assert r.summary["status"] == "stalled"
    assert "{SC1, SC2}; {SC3, SC4}" in r.message


def test_a_lossy_network_refuses_a_team_beyond_its_limit():
    from trajopt.io.reader import Reader
    from trajopt.io.tables import parse_network
    from trajopt.models.network import MAX_LOSSY_AGENTS

    n = MAX_LOSSY_AGENTS + 1
    r = Reader({"network": {"loss": 0.1}}, "big.toml")
    with pytest.raises(ProblemError) as e:
        parse_network(r, [f"a{i}" for i in range(n)], np.zeros((1, 1)), 0.1)
    assert e.value.field == "network.loss" and "MAX_LOSSY_AGENTS" in e.value.fix
    ok = parse_network(Reader({"network": {"range": 2.0}}, "big.toml"),
                       [f"a{i}" for i in range(n)], np.zeros((1, 1)), 0.1)
    assert ok.range == 2.0
