"""Results are saved whole or not at all; the command's output and exit codes."""

from __future__ import annotations

import json

import numpy as np
import pytest

import trajopt
from trajopt.cli import main
from trajopt.models.result import load_result_arrays


@pytest.fixture(scope="module")
def rendezvous():
    return trajopt.solve("rendezvous_10", "consensus")


def test_rendezvous_reaches_the_mean(rendezvous):
    s = rendezvous.summary
    assert s["status"] == "reached" and s["collisions"] == 0
    x = rendezvous.x
    mean = x[0].mean(axis=0)
    assert np.allclose(x[-1], mean, atol=1e-3)  # complete graph: the average of the starts
    assert np.allclose(rendezvous.targets, mean)
    steps = np.linalg.norm(np.diff(x, axis=0), axis=-1)
    assert steps.max() <= 0.1 + 1e-12  # the file's max_step


def test_formation_on_leader_follower_digraph():
    r = trajopt.solve("formation_wedge_lf")
    p = r.problem
    s = r.summary
    assert s["status"] == "reached" and s["collisions"] == 0 and s["min_clearance"] > 0
    final = r.x[-1]
    # the leader does not move; followers hold their offsets relative to it
    assert np.allclose(final[0], p.starts[0])
    assert np.allclose(final - final[0], p.offsets - p.offsets[0], atol=p.goal_tolerance)


def test_summary_has_every_common_field(rendezvous):
    from trajopt.metrics import COMMON_FIELDS

    assert set(COMMON_FIELDS) <= set(rendezvous.summary)
    json.dumps(rendezvous.summary)  # serialisable


def test_sampling_at_any_time(rendezvous):
    r = rendezvous
    assert np.allclose(r(r.t[3]), r.x[3])
    mid = r((r.t[3] + r.t[4]) / 2)
    assert np.allclose(mid, (r.x[3] + r.x[4]) / 2)
    assert np.allclose(r(1e9), r.x[-1])
    assert r(np.array([0.0, 0.05])).shape == (2, 10, 2)


def test_save_round_trip_and_atomic_replace(rendezvous, tmp_path, monkeypatch):
    out = tmp_path / "res"
    rendezvous.save(out)
    summary, arrays = load_result_arrays(out)
    assert summary == rendezvous.summary
    assert arrays["x"].shape == rendezvous.x.shape and arrays["t"].shape == rendezvous.t.shape
    assert np.allclose(arrays["radii"], 0)
    # a failing write leaves the previous result intact and no temporary folder behind
    import trajopt.models.result as res

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(res.np, "savez_compressed", boom)
    with pytest.raises(OSError):
        rendezvous.save(out)
    assert load_result_arrays(out)[0] == rendezvous.summary
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_cli_json_prints_exactly_one_object(capsys):
    assert main(["solve", "rendezvous_10", "--json"]) == 0
    out = capsys.readouterr().out
    obj = json.loads(out)
    assert obj["status"] == "reached" and obj["problem"] == "rendezvous_10"
    assert out.strip().count("\n") == 0


def test_cli_exit_codes(write_problem, capsys, tmp_path):
    assert main(["list"]) == 0
    assert "rendezvous_10" in capsys.readouterr().out
    assert main(["check", "rendezvous_10"]) == 0
    assert main(["solve", "rendezvous_10", "--method", "warp"]) == 2
    assert "available" in capsys.readouterr().err
    # a problem that cannot finish in its step budget: status stalled, exit 1
    stalled = write_problem("""
        family = "positions"
        [team]
        max_step = 0.01
        [[agents]]
        start = [0, 0]
        [[agents]]
        start = [10, 0]
        [graph]
        topology = "complete"
        [consensus]
        protocol = "rendezvous"
        max_steps = 5
        """)
    assert main(["solve", str(stalled), "--out", str(tmp_path / "o")]) == 1
    out = capsys.readouterr().out
    assert "stalled" in out
    assert (tmp_path / "o" / "summary.json").exists()


def test_collisions_are_reported_not_hidden(write_problem):
    """The consensus method does not avoid: two robots swapping places collide."""
    p = write_problem("""
        family = "positions"
        [team]
        radius = 0.2
        [[agents]]
        start = [0, 0]
        goal = [2, 0]
        [[agents]]
        start = [2, 0]
        goal = [0, 0]
        [graph]
        topology = "complete"
        [consensus]
        protocol = "leader_follower"
        """)
    r = trajopt.solve(p, "consensus")
    assert r.summary["status"] == "collided"
    assert r.summary["collisions"] > 0 and r.summary["min_clearance"] < 0


def test_compare_api_and_table(capsys):
    results = trajopt.compare("formation_wedge_lf")
    assert [r.method for r in results] == trajopt.methods("positions")
    assert main(["compare", "formation_wedge_lf", "--methods", "consensus"]) == 0
    out = capsys.readouterr().out
    assert "method" in out and "consensus" in out and "path gap (%)" in out
    assert main(["compare", "formation_wedge_lf", "--methods", "consensus", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert isinstance(rows, list) and rows[0]["path_gap_pct"] == 0
