"""Bounded time (issue 11): ``--time-limit SECONDS`` / ``[method] time_limit_s`` /
``trajopt.solve(time_limit=...)`` for every method ends the run ``stalled`` with a message
saying so and the states computed until then, judged and saved whole; and a save removes
the temporary folder a killed save left behind.

Wall-clock bounds are loose on purpose (the limit is checked between steps, Ipopt
iterations and programs, and the machines running the suite are shared)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import trajopt
from trajopt.cli import main
from trajopt.io.bundled import resolve
from trajopt.models.result import load_result_arrays, recover_folder

#: (problem, method, limit s): every method of every family, on a problem it needs much
#: longer than the limit for (seconds to tens of seconds each on a quiet machine).
CASES = [
    ("crowd_antipodal_2d_100", "relax", 0.5),
    ("crowd_antipodal_2d_100", "crowd", 0.5),
    ("crowd_antipodal_2d_100", "consensus", 0.01),
    ("soccer_play_off", "nlp", 0.5),
    ("crowd_antipodal_2d_100", "scp", 0.5),  # soccer_play_off: scp plans it in ~0.8 s now
    ("sphere_formation_t2", "relax", 0.3),
    ("sphere_no_fly_zones", "nlp", 0.5),
    ("att_4_5_1_rendezvous", "relax", 0.3),
    ("att_4_5_5_consensus_plumes", "nlp", 0.5),
    ("soccer_play_off", "pid", 0.2),  # flown as `trajopt track` flies a positions file,
]
#: What a run may take beyond its limit here: building a program, judging the states.
SLACK_S = 10.0


def _expire_also_after(monkeypatch: pytest.MonkeyPatch, tests: int) -> None:
    """Make a solve's time limit run out at its wall-clock time or after ``tests`` stop
    tests, whichever comes first, so a run that a fast machine would finish inside the
    limit is still cut (the wall-clock path is what a slow or loaded machine takes)."""
    from trajopt.core import deadline

    wall = deadline.Deadline.expired
    seen = {"n": 0}

    def expired(self: deadline.Deadline) -> bool:
        if self.limit_s is None and self._parent is None:
            return False
        seen["n"] += 1
        return seen["n"] > tests or wall(self)

    monkeypatch.setattr(deadline.Deadline, "expired", expired)


@pytest.mark.parametrize("problem,method,limit", CASES)
def test_time_limit_ends_stalled_with_the_partial_result_saved_whole(
        tmp_path: Path, problem: str, method: str, limit: float,
        monkeypatch: pytest.MonkeyPatch) -> None:
    from trajopt.cli.tracking import tracking_problem

    _expire_also_after(monkeypatch, 20)
    t0 = time.perf_counter()
    r = trajopt.solve(tracking_problem(problem) if method == "pid" else problem, method,
                      time_limit=limit)
    assert time.perf_counter() - t0 < limit + SLACK_S
    s = r.summary
    # the consensus baseline plans no avoidance: its states may already collide
    assert s["status"] == "stalled" or (method == "consensus" and s["status"] == "collided"), s
    assert s["message"].startswith(f"time limit of {limit:g} s reached")
    assert s["outcome"] == "stalled"
    K = len(r.t)
    assert s["steps"] == K - 1 and r.states.shape[0] == K
    assert np.isfinite(r.states).all()
    out = r.save(tmp_path / "out")
    summary, arrays = load_result_arrays(out)
    assert summary == json.loads(json.dumps(s))
    assert arrays["t"].shape == (K,)
    assert arrays["x" if r.x is not None else "q"].shape == r.states.shape
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_partial_states_are_the_planners_own(monkeypatch: pytest.MonkeyPatch) -> None:
    """The states a timed-out per-step run returns are those of the full run, cut.

    The limit runs out after a fixed number of stop tests, not after wall time, so the
    cut falls inside the run however fast the machine is (at 0.3 s of wall time a quiet
    machine finished the whole run)."""
    full = trajopt.solve("sphere_formation_t2", "relax")
    _expire_also_after(monkeypatch, 20)
    part = trajopt.solve("sphere_formation_t2", "relax", time_limit=1e6)
    assert part.summary["status"] == "stalled"
    K = len(part.t)
    assert 1 < K < len(full.t)
    np.testing.assert_allclose(part.x, full.x[:K], atol=1e-12)
    np.testing.assert_allclose(part.t, full.t[:K])


def test_no_limit_and_a_generous_limit_change_nothing() -> None:
    a = trajopt.solve("head_on_2", "relax")
    b = trajopt.solve("head_on_2", "relax", time_limit=600.0)
    assert a.summary["status"] == b.summary["status"] == "reached"
    np.testing.assert_array_equal(a.x, b.x)


def _with_file_limit(tmp_path: Path, name: str, value: str) -> Path:
    text = resolve(name).read_text()
    line = f"time_limit_s = {value}\n"
    if "\n[method]\n" in text:
        text = text.replace("\n[method]\n", "\n[method]\n" + line, 1)
    else:
        text += "\n[method]\n" + line
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def test_file_option_limits_the_solve(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = _with_file_limit(tmp_path, "att_4_5_1_rendezvous", "0.3")
    assert trajopt.load(path).time_limit == 0.3
    with monkeypatch.context() as m:
        _expire_also_after(m, 20)
        r = trajopt.solve(path, "relax")
    assert r.summary["status"] == "stalled"
    assert r.summary["message"].startswith("time limit of 0.3 s")
    # the argument overrides the file
    assert trajopt.solve(path, "relax", time_limit=600.0).summary["status"] == "reached"


@pytest.mark.parametrize("value", ["0", "-1", "\"soon\"", "nan", "inf"])
def test_bad_file_option_is_a_problem_error(tmp_path: Path, value: str,
                                            capsys: pytest.CaptureFixture) -> None:
    path = _with_file_limit(tmp_path, "head_on_2", value)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "time_limit_s" in err and "Traceback" not in err


def test_cli_time_limit_exit_1_and_saved(tmp_path: Path, capsys: pytest.CaptureFixture,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    _expire_also_after(monkeypatch, 20)
    out = tmp_path / "res"
    code = main(["solve", "att_4_5_1_rendezvous", "--method", "relax", "--time-limit", "0.3",
                 "--out", str(out), "--json"])
    assert code == 1
    s = json.loads(capsys.readouterr().out)
    assert s["status"] == "stalled" and "time limit of 0.3 s" in s["message"]
    saved, arrays = load_result_arrays(out)
    assert saved == s and arrays["q"].shape[0] == s["steps"] + 1


def test_cli_compare_time_limit_applies_to_each_method(
        tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    _expire_also_after(monkeypatch, 20)  # the nlp takes 0.5 s here on a quiet machine
    code = main(["compare", "att_4_5_1_rendezvous", "--time-limit", "0.3", "--json",
                 "--out", str(tmp_path / "cmp")])
    assert code == 1
    rows = json.loads(capsys.readouterr().out)
    assert {r["method"] for r in rows} == {"relax", "nlp"}
    assert all(r["status"] == "stalled" and "time limit" in r["message"] for r in rows)
    assert sorted(p.name for p in (tmp_path / "cmp").iterdir()) == ["nlp", "relax"]


def test_cli_track_time_limit(capsys: pytest.CaptureFixture,
                              monkeypatch: pytest.MonkeyPatch) -> None:
    _expire_also_after(monkeypatch, 20)
    assert main(["track", "soccer_play_off", "--time-limit", "0.2", "--json"]) == 1
    s = json.loads(capsys.readouterr().out)
    assert s["status"] == "stalled" and "time limit" in s["message"]


@pytest.mark.parametrize("value", ["0", "-2", "abc", "nan", "inf"])
def test_cli_bad_time_limit_is_exit_2(value: str, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as e:
        main(["solve", "head_on_2", "--time-limit", value])
    assert e.value.code == 2
    assert "positive number of seconds" in capsys.readouterr().err


# -- stale temporary folders -----------------------------------------------------------------
def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_save_removes_stale_temporaries_and_keeps_live_ones(tmp_path: Path) -> None:
    dead = _dead_pid()
    stale = tmp_path / f".out.tmp-{dead}-abc123"
    stale.mkdir()
    (stale / "trajectory.npz").write_bytes(b"PK\x03\x04 half")
    old = tmp_path / f".out.old-{dead}"
    old.mkdir()
    running = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        live = tmp_path / f".out.tmp-{running.pid}-zzz"  # a save of a running process
        live.mkdir()
        other = tmp_path / ".other.tmp-1-x"  # another result's: not ours to judge
        other.mkdir()
        r = trajopt.solve("head_on_2", "relax")
        r.save(tmp_path / "out")
        names = sorted(p.name for p in tmp_path.iterdir())
        assert names == sorted(["out", live.name, other.name])
        assert recover_folder(tmp_path / "out") == []
    finally:
        running.kill()
        running.wait()


def test_a_backup_under_our_own_pid_is_stale(tmp_path: Path) -> None:
    """In a container every run may have the same pid: a killed save's leftovers named
    with this process's pid are not taken for a save in flight (they would block every
    later save on a filesystem without renameat2)."""
    r = trajopt.solve("head_on_2", "relax")
    old = tmp_path / f".out.old-{os.getpid()}"
    old.mkdir()
    (old / "summary.json").write_text("{}")
    tmp = tmp_path / f".out.tmp-{os.getpid()}-abc"
    tmp.mkdir()
    r.save(tmp_path / "out")  # `out` was missing: the backup was put back, then replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["status"]


def test_sigkill_during_save_leaves_a_folder_the_next_save_removes(tmp_path: Path) -> None:
    """A real SIGKILL while ``trajectory.npz`` is being written."""
    child = textwrap.dedent(f"""
        import sys, time
        import numpy as np
        import trajopt
        import trajopt.models.result as R
        real = np.savez_compressed
        def slow(path, **arrays):
            real(path, **arrays)
            print("WRITING", flush=True)
            time.sleep(60)
        R.np.savez_compressed = slow
        trajopt.solve("head_on_2", "relax").save({str(tmp_path / 'out')!r})
    """)
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert "WRITING" in proc.stdout.readline()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    left = [p for p in tmp_path.iterdir() if p.name.startswith(".out.tmp-")]
    assert len(left) == 1 and (left[0] / "trajectory.npz").exists()
    assert not (tmp_path / "out").exists()
    trajopt.solve("head_on_2", "relax").save(tmp_path / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert load_result_arrays(tmp_path / "out")[0]["status"] == "reached"
