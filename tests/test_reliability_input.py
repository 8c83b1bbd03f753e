"""Issue 11, deliverable 1: every input ends in exit 0, 1 or 2, and the sizes that
``check`` accepts are bounded before anything is allocated.

The targeted cases of the issue (each a known escape once) are here one by one; the
random mutations are in tests/test_fuzz_inputs.py.
"""

from __future__ import annotations

import contextlib
import copy
import io
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trajopt.cli import main
from trajopt.maths import graph as g

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fuzz_problems import dumps  # noqa: E402


def _roots_by_search(A: np.ndarray) -> list[int]:
    """Oracle: agents whose state reaches every agent, by a breadth-first search per agent
    along the information flow (edge (i, j) carries j's state to i)."""
    n = A.shape[0]
    roots = []
    for r in range(n):
        seen, todo = {r}, [r]
        while todo:
            j = todo.pop()
            for i in np.flatnonzero(A[:, j]):
                if int(i) not in seen:
                    seen.add(int(i))
                    todo.append(int(i))
        if len(seen) == n:
            roots.append(r)
    return roots


@st.composite
def _digraphs(draw: st.DrawFn) -> np.ndarray:
    n = draw(st.integers(1, 9))
    density = draw(st.sampled_from([0.1, 0.25, 0.5]))
    seed = draw(st.integers(0, 2**31))
    A = (np.random.default_rng(seed).random((n, n)) < density).astype(float)
    np.fill_diagonal(A, 0)
    return A


@settings(max_examples=150, deadline=None)
@given(_digraphs())
def test_spanning_tree_roots_match_a_search_per_agent(A):
    assert g.spanning_tree_roots(A) == _roots_by_search(A)


def test_spanning_tree_roots_scale_linearly_in_the_edges():
    """No n x n work: a 200 000-agent chain (a dense matrix would need 320 GB) is answered
    from its sparse form, and a 2000-agent complete graph from its dense one."""
    import scipy.sparse as sp

    n = 200_000
    chain = sp.csr_matrix((np.ones(n - 1), (np.arange(1, n), np.arange(n - 1))), shape=(n, n))
    assert g.spanning_tree_roots(chain) == [0]  # i hears i - 1: agent 0 reaches everyone
    assert g.spanning_tree_roots(chain + chain.T) == list(range(n))  # both ways: all roots
    assert g.spanning_tree_roots(chain.T.tocsr()) == [n - 1]  # reversed: the last agent
    assert len(g.spanning_tree_roots(g.topology("complete", 2000))) == 2000
    assert g.spanning_tree_roots(g.topology("leader_follower", 2000)) == [0]


# -- the escapes the issue found, one by one ----------------------------------------------

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


def _doc(name: str) -> dict:
    return tomllib.loads((PROBLEMS / f"{name}.toml").read_text())


def _run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(argv))
    return rc, out.getvalue(), err.getvalue()


def _set(doc: dict, dotted: str, value) -> dict:
    doc = copy.deepcopy(doc)
    *path, last = dotted.split(".")
    node = doc
    for k in path:
        node = node[int(k)] if isinstance(node, list) else node.setdefault(k, {})
    node[last] = value
    return doc


#: (bundled problem, dotted key, value, the method to solve with, field the error names)
ESCAPES = [
    ("head_on_2", "agents.1.goal", [10**40, 0], None, "agents[1].goal"),
    ("head_on_2", "agents.0.start", [-1e308, 0.0], None, "agents[0].start"),
    ("head_on_2", "team.radius", 10**400, None, "team.radius"),
    ("cross_path_3d_3", "consensus.gain", 1e-300, None, "consensus.gain"),
    ("head_on_2", "method.default", "bogus", None, "method.default"),
    ("sphere_formation_4", "method.relax.mu", 0.5, "relax", "method.relax.mu"),
    ("sphere_formation_4", "method.relax.mu", float("nan"), "relax", "method.relax.mu"),
    ("sphere_formation_4", "method.relax.turn_deg", 10**70, "relax", "method.relax.turn_deg"),
    ("att_4_5_1_rendezvous", "method.relax.mu_margin", float("nan"), "relax",
     "method.relax.mu_margin"),
    ("att_4_5_1_rendezvous", "method.relax.look_ahead", 1000000000, "relax",
     "method.relax.look_ahead"),
    ("att_4_5_1_rendezvous", "method.relax.time_constant", -3.0, "relax",
     "method.relax.time_constant"),
    ("att_4_5_1_rendezvous", "method.nlp.knots", 1000000, "nlp", "method.nlp.knots"),
    ("sphere_formation_4", "method.nlp.knots", -1, "nlp", "method.nlp.knots"),
    ("sphere_formation_4", "method.nlp.knots", 1000000, "nlp", "method.nlp.knots"),
    ("sphere_formation_4", "consensus.max_step", 1e-12, "nlp", "consensus.max_step"),
    ("head_on_2", "method.scp.knots", 1000000, "scp", "method.scp.knots"),
    ("head_on_2", "method.nlp.max_iter", 10**12, "nlp", "method.nlp.max_iter"),
    ("head_on_2", "method.relax.look_ahead", 10**9, "relax", "method.relax.look_ahead"),
    ("head_on_2", "consensus.max_steps", 10**12, None, "consensus.max_steps"),
    ("track_half_pitch_gusts", "plan.options.relax.look_ahead", 10**6, None,
     "plan.options.relax.look_ahead"),
    # issue 28.3: numbers that overflow only after their unit converts them
    ("polygons_clutter_2d", "obstacles.2.size", [1e-300, 1.0], None, "obstacles[2].size"),
    ("atc_frankfurt_sector", "team.altitude", "1e999 km", None, "team.altitude"),
    ("atc_frankfurt_sector", "team.altitude", "1e300 nmi", None, "team.altitude"),
    ("atc_frankfurt_sector", "team.separation_distance", "1e999 ft", None,
     "team.separation_distance"),
    ("atc_frankfurt_sector", "agents.0.altitude", "2e9 km", None, "agents[0].altitude"),
]


@pytest.mark.parametrize("key, value", [("retime.v_max", 1e7), ("retime.a_max", 1e-3),
                                        ("pid.command_limit", 1e-20), ("gusts.std", 1e7),
                                        ("gusts.proximity_accel", 1e7), ("sim.drag", 1e7)])
def test_rates_are_checked_after_their_units_convert_them(tmp_path, key, value):
    """A rate in km / ms^2 is 10^9 m/s^2 per unit: 10^7 of them overflow MAX_MAGNITUDE,
    and in mm / min^2 a small one falls below MIN_POSITIVE; both are input errors."""
    units = {"length": "km", "time": "ms"} if value > 1 else {"length": "mm", "time": "min"}
    doc = _set(_set(_doc("track_a61_waypoints"), "units", units), key, value)
    path = tmp_path / "rates.toml"
    path.write_text(dumps(doc))
    rc, out, err = _run("check", str(path))
    assert rc == 2 and err.startswith(f"error: {path}: field '{key}'") and "fix:" in err, err


@pytest.mark.parametrize("name, key, value, method, field", ESCAPES)
def test_each_known_escape_is_a_problem_error(tmp_path, name, key, value, method, field):
    """check refuses it naming the file and the field, and so does solve, before any work
    (the solve would have crashed, hung or allocated gigabytes)."""
    path = tmp_path / f"{name}.toml"
    path.write_text(dumps(_set(_doc(name), key, value)))
    rc, out, err = _run("check", str(path))
    assert rc == 2, (out, err)
    assert err.startswith(f"error: {path}: field '{field}'"), err
    assert "fix:" in err, err
    argv = ["solve", str(path)] + (["--method", method] if method else [])
    rc, out, err = _run(*argv)
    assert rc == 2 and f"field '{field}'" in err, (out, err)


def test_the_sphere_nlp_declines_a_step_bound_that_needs_a_billion_knots(tmp_path):
    """max_step = 1e-6 deg passes the reader, but the NLP's automatic horizon would be
    millions of knots (std::bad_alloc once): check notes that nlp declines, solve with it
    is an input error naming method.nlp, the default relax still runs."""
    path = tmp_path / "tiny_step.toml"
    path.write_text(dumps(_set(_doc("sphere_formation_4"), "consensus.max_step", 1e-6)))
    rc, out, err = _run("check", str(path))
    assert rc == 0 and "method nlp does not take this problem" in out, (out, err)
    assert "TRAJOPT_MAX_MEMORY_GB" in out
    rc, out, err = _run("solve", str(path), "--method", "nlp")
    assert rc == 2 and "field 'method.nlp'" in err, err


def test_deep_nesting_is_refused_not_a_recursion_error(tmp_path):
    for depth in (40, 5000, 100000):
        for opener, closer in (("[", "]"), ("{a = ", "}")):
            path = tmp_path / "deep.toml"
            path.write_text("deep = " + opener * depth + "1" + closer * depth + "\n"
                            + (PROBLEMS / "head_on_2.toml").read_text())
            rc, out, err = _run("check", str(path))
            assert rc == 2 and "levels deep" in err and str(path) in err, err


def test_files_that_are_not_utf8_or_start_with_a_bom(tmp_path):
    raw = (PROBLEMS / "head_on_2.toml").read_bytes()
    path = tmp_path / "latin1.toml"
    path.write_bytes(raw.replace(b"head-on", b"head\xe9on"))
    rc, _, err = _run("check", str(path))
    assert rc == 2 and "is not UTF-8" in err and "fix:" in err, err
    path.write_bytes(b"\xef\xbb\xbf" + raw)  # a byte-order mark is fine
    assert _run("check", str(path))[0] == 0


def test_team_limit_is_documented_and_raised_by_the_environment(tmp_path, monkeypatch):
    """A team beyond the family's limit is refused before any n x n array, with the
    variable that raises it; setting it lets the same file through."""
    path = PROBLEMS / "rendezvous_10.toml"
    monkeypatch.setenv("TRAJOPT_MAX_AGENTS", "5")
    rc, _, err = _run("check", str(path))
    assert rc == 2 and "field 'agents'" in err and "TRAJOPT_MAX_AGENTS=10" in err, err
    monkeypatch.setenv("TRAJOPT_MAX_AGENTS", "10")
    assert _run("check", str(path))[0] == 0
    monkeypatch.delenv("TRAJOPT_MAX_AGENTS")
    gen = tmp_path / "million.toml"
    gen.write_text(dumps(_set(_doc("crowd_antipodal_2d_100"), "generate.n", 10**6)))
    rc, _, err = _run("check", str(gen))
    assert rc == 2 and "field 'generate.n'" in err and "TRAJOPT_MAX_AGENTS" in err, err


def test_file_size_limit_is_raised_by_the_environment(tmp_path, monkeypatch):
    path = tmp_path / "padded.toml"
    path.write_text("# " + "x" * 300_000 + "\n" + (PROBLEMS / "head_on_2.toml").read_text())
    monkeypatch.setenv("TRAJOPT_MAX_FILE_MB", "0.1")
    rc, _, err = _run("check", str(path))
    assert rc == 2 and "MB" in err and "TRAJOPT_MAX_FILE_MB=1" in err, err
    monkeypatch.setenv("TRAJOPT_MAX_FILE_MB", "1")
    assert _run("check", str(path))[0] == 0
    monkeypatch.setenv("TRAJOPT_MAX_FILE_MB", "lots")
    rc, _, err = _run("check", str(path))
    assert rc == 2 and "TRAJOPT_MAX_FILE_MB" in err, err


def test_sdp_of_a_thousand_vehicles_is_refused_by_its_memory_estimate(tmp_path):
    """1000 aircraft on a complete graph through the per-step SDP: a 33 GiB array once;
    the estimate refuses it at check, naming method.relax and the variable."""
    doc = {"family": "sphere", "units": {"angle": "deg"},
           "generate": {"kind": "airspace", "n": 1000, "cap_radius": 89.0,
                        "separation": 1.0, "min_spacing": 2.0, "seed": 0},
           "consensus": {"max_steps": 200},  # the judge's pair arrays fit (3.2 GB)
           "method": {"default": "relax", "relax": {"mode": "sdp"}}}
    path = tmp_path / "air.toml"
    path.write_text(dumps(doc))
    rc, _, err = _run("check", str(path))
    assert rc == 2 and "field 'method.relax'" in err and "TRAJOPT_MAX_MEMORY_GB" in err, err


def test_check_of_a_large_team_takes_little_work(tmp_path):
    """A generated crowd of 1000 checks in about a CPU second: no pairwise Python loop, no
    dense squaring (the issue measured 22 s). CPU time, with a wide margin: wall time on
    a loaded machine says little."""
    doc = _set(_doc("crowd_antipodal_2d_100"), "generate.n", 1000)
    path = tmp_path / "crowd1000.toml"
    path.write_text(dumps(doc))
    t = time.process_time()
    rc, out, err = _run("check", str(path))
    assert rc == 0, err
    assert time.process_time() - t < 10.0


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the judge's norms of inf
@pytest.mark.parametrize("value", [np.inf, -np.inf, np.nan])
def test_a_non_finite_coordinate_is_never_reached(value):
    """Issue 28.3: a sphere run whose scaled ``positions`` are ±inf (the altitude 1e999 km
    the loader now refuses) or whose unit vectors hold one is an error, not ``reached``;
    the same run with finite values is ``reached``, so the verdict turns on the value."""
    import trajopt
    from trajopt.metrics import evaluate
    from trajopt.models.result import Outcome, Result

    p = trajopt.load("sphere_rendezvous_t2")
    K = 3
    x = np.repeat(np.asarray(p.target)[None], K, axis=0)  # every vehicle at its target

    def run(positions: np.ndarray, xs: np.ndarray) -> dict:
        r = Result(problem=p, method="relax", outcome=Outcome.CONVERGED, t=np.arange(K) * p.dt,
                   x=xs, targets=p.target, arrays={"positions": positions})
        return evaluate(r)

    assert run(x * p.scales[None, :, None], x)["status"] == "reached"
    bad = x * p.scales[None, :, None]
    bad[-1, 0, 0] = value
    summary = run(bad, x)
    assert summary["status"] == "error" and "positions" in summary["message"], summary
    xs = x.copy()
    xs[1, 1, 2] = value
    assert run(x * p.scales[None, :, None], xs)["status"] == "error"


def _sphere_team(n: int, steps: int, seed: int = 1) -> dict:
    """A formation of ``n`` vehicles at random (well separated) starts on the unit sphere."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return {"family": "sphere", "graph": {"topology": "complete"}, "team": {"separation": 0.01},
            "consensus": {"protocol": "formation", "max_steps": steps, "max_step": 0.01,
                          "dt": 0.001},
            "agents": [{"name": f"a{i}", "start": v[i].tolist()} for i in range(n)]}


def test_the_sphere_judge_is_inside_its_memory_estimate():
    """The loader's estimate of the sphere judge's pair arrays covers what the judge
    really allocates (tracemalloc's peak over a judged random walk of 200 vehicles, on
    the large-team path of metrics/sphere.py); the estimate is what refuses 1000 vehicles
    over 3000 steps (48 GB; the kernel killed such a run at 23.7 GB)."""
    import tracemalloc

    from trajopt.families import get
    from trajopt.io.loader import parse_data
    from trajopt.metrics import evaluate
    from trajopt.models.result import Outcome, Result

    n, K = 200, 150
    p = parse_data(_sphere_team(n, K - 1), "walk.toml")
    estimate = sum(e.bytes for e in get("sphere").memory_estimates(p))
    rng = np.random.default_rng(2)
    X = np.empty((K, n, 3))
    X[0] = p.starts
    for k in range(1, K):
        y = X[k - 1] + 0.002 * rng.normal(size=(n, 3))
        X[k] = y / np.linalg.norm(y, axis=1, keepdims=True)
    r = Result(problem=p, method="relax", outcome=Outcome.STALLED, t=np.arange(K) * p.dt,
               x=X, targets=None)
    tracemalloc.start()
    try:
        evaluate(r)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= estimate, (peak, estimate)


def test_a_thousand_sphere_vehicles_over_3000_steps_are_refused_naming_max_steps(tmp_path):
    path = tmp_path / "big_sphere.toml"
    path.write_text(dumps(_sphere_team(1000, 3000)))
    rc, out, err = _run("check", str(path))
    assert rc == 2 and f"{path}: field 'consensus.max_steps'" in err, err
    assert "judging 1000 vehicles" in err and "at most 250" in err, err
    path.write_text(dumps(_sphere_team(1000, 200)))  # the judge fits (its SDP does not)
    rc, out, err = _run("check", str(path))
    assert "consensus.max_steps" not in err, err


def test_a_flight_of_billions_of_samples_is_refused(tmp_path):
    """sim.settle_time = 1e8 s at 30 Hz is 3e9 samples (solve raised MemoryError, exit 3)."""
    path = tmp_path / "settle.toml"
    path.write_text(dumps(_set(_doc("track_a61_waypoints"), "sim.settle_time", 1e8)))
    rc, out, err = _run("check", str(path))
    assert rc == 2 and f"{path}: field 'sim.settle_time'" in err and "GB" in err, err
    rc, out, err = _run("solve", str(path))
    assert rc == 2 and "sim.settle_time" in err, err


def test_an_assigned_file_with_an_agent_without_goal_is_an_input_error(tmp_path):
    """The fuzz test's seed 0 #367: the keeper of an [assignment] file (in no group) with
    its goal removed was a ValueError (exit 3) where the goals are permuted as one array."""
    doc = _doc("soccer_corner_kick_defence_assigned")
    del doc["agents"][0]["goal"]
    path = tmp_path / "assigned.toml"
    path.write_text(dumps(doc))
    rc, out, err = _run("check", str(path))
    assert rc == 2 and err.startswith(f"error: {path}: field 'agents[0]'") and "goal" in err, err
