"""Output paths (issues 24.6 and 28.1-28.2): ``--out`` never deletes what the user did not
ask to replace, every unusable ``--out``/``--record`` path is exit 2 before the solve
starts, no folder is made that was not asked for, and replacing a previous result keeps a
whole result at every instant (a fault injector kills the save between each two steps)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import trajopt
from trajopt.cli import main
from trajopt.core.errors import ProblemError
from trajopt.models import result as res
from trajopt.models.result import Outcome, Result, load_result_arrays, recover_folder

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def no_solve(monkeypatch):
    """Any solve is a test failure: the checks must come before the work."""

    def solved(*a, **k):
        raise AssertionError("the solve started before the output paths were checked")

    monkeypatch.setattr("trajopt.api.solve", solved)
    monkeypatch.setattr("trajopt.api.compare", solved)


def _read_only_folder(tmp_path: Path) -> Path:
    """A folder where no entry can be made: chmod 555 for a normal user; for root (whom
    permissions do not stop) a kernel folder that takes no new entry."""
    if os.geteuid() != 0:
        d = tmp_path / "ro"
        d.mkdir()
        d.chmod(0o555)
        return d
    for cand in (Path("/sys"), Path("/proc")):
        if cand.is_dir() and res_probe_fails(cand):
            return cand
    pytest.skip("running as root with no read-only folder to test against")


def res_probe_fails(folder: Path) -> bool:
    from trajopt.core.outputs import cannot_write

    return cannot_write(folder) is not None


def test_out_into_a_folder_of_the_users_files_is_exit_2_and_deletes_nothing(
        tmp_path, capsys, no_solve):
    d = tmp_path / "d"
    d.mkdir()
    (d / "important.txt").write_text("keep")
    for cmd in (["solve", "head_on_2"], ["compare", "head_on_2"], ["track", "head_on_2"]):
        assert main([*cmd, "--out", str(d)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(d) in err and "--out" in err, err
        assert "important.txt" in err and "fix:" in err
        assert (d / "important.txt").read_text() == "keep"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


@pytest.mark.parametrize("case", ["file", "below_file", "dot", "cwd", "cwd_parent",
                                  "read_only", "link", "broken_link"])
def test_an_unusable_out_is_exit_2_before_the_solve(tmp_path, monkeypatch, capsys, no_solve,
                                                    case):
    afile = tmp_path / "afile"
    afile.write_text("mine")
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    target = tmp_path / "target"
    target.mkdir()
    (tmp_path / "link").symlink_to(target)
    (tmp_path / "broken").symlink_to(tmp_path / "nowhere")
    out = {"file": str(afile), "below_file": str(afile / "x"), "dot": ".",
           "cwd": str(work), "cwd_parent": str(tmp_path), "link": str(tmp_path / "link"),
           "broken_link": str(tmp_path / "broken"), "read_only": None}[case]
    if out is None:
        out = str(_read_only_folder(tmp_path) / "x")
    assert main(["solve", "head_on_2", "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {out}: field '--out'") and "fix:" in err, err
    assert err.count("\n") == 1
    assert afile.read_text() == "mine" and list(work.iterdir()) == []
    assert list(target.iterdir()) == [] and (tmp_path / "link").is_symlink()


@pytest.mark.parametrize("case, words", [
    ("missing_dir", "mkdir -p"), ("not_a_recording", "not a Rerun recording"),
    ("folder", "is a folder"), ("below_file", "which is a file"),
    ("inside_out", "inside the --out folder"), ("read_only", "cannot be written"),
])
def test_an_unusable_record_is_exit_2_before_the_solve_and_makes_no_folder(
        tmp_path, monkeypatch, capsys, no_solve, case, words):
    monkeypatch.chdir(tmp_path)
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    extra: list[str] = []
    rec = {"missing_dir": "missing_dir/x.rrd", "not_a_recording": "notes.txt",
           "folder": str(tmp_path), "below_file": "notes.txt/x.rrd",
           "inside_out": "res/x.rrd", "read_only": None}[case]
    if rec is None:
        rec = str(_read_only_folder(tmp_path) / "x.rrd")
    if case == "inside_out":
        extra = ["--out", "res"]
    for cmd in ("solve", "compare", "track"):
        assert main([cmd, "head_on_2", "--record", rec, *extra]) == 2
        err = capsys.readouterr().err
        assert f"{rec}: field '--record'" in err and words in err, err
    assert not (tmp_path / "missing_dir").exists() and not (tmp_path / "res").exists()
    assert notes.read_text() == "mine"


def test_record_beside_the_out_folder_gets_the_folders_out_makes(tmp_path, capsys):
    """``--out runs/a --record runs/a.rrd`` on a fresh clone: ``runs`` is made by ``--out``
    (the folder asked for, with its parents), and the recording goes beside it."""
    out, rec = tmp_path / "runs" / "a", tmp_path / "runs" / "a.rrd"
    assert main(["solve", "head_on_2", "--out", str(out), "--record", str(rec)]) == 0
    text = capsys.readouterr().out
    assert f"saved to {out}/" in text and f"recording: {rec}" in text
    assert (out / "summary.json").is_file() and rec.read_bytes()[:3] == b"RRF"
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["a", "a.rrd"]


def test_a_previous_result_is_replaced_and_compare_keeps_its_layout(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["solve", "head_on_2", "--out", str(out), "--method", "consensus"]) == 1
    assert load_result_arrays(out)[0]["method"] == "consensus"
    assert main(["solve", "head_on_2", "--out", str(out), "--method", "relax"]) == 0
    assert load_result_arrays(out)[0]["method"] == "relax"
    cmp = tmp_path / "cmp"
    rec = tmp_path / "cmp.rrd"
    for _ in range(2):  # the second replaces the first comparison (and its recording)
        assert main(["compare", "head_on_2", "--methods", "relax,consensus", "--out",
                     str(cmp), "--record", str(rec)]) == 0
        text = capsys.readouterr().out
        assert f"saved to {cmp}/" in text and f"recording: {rec} (open it with" in text
    assert sorted(p.name for p in cmp.iterdir()) == ["consensus", "relax"]
    # a single result folder is not a comparison folder, nor a comparison one result
    assert main(["compare", "head_on_2", "--methods", "relax", "--out", str(out)]) == 2
    assert "holds one result (summary.json), not compare's" in capsys.readouterr().err
    assert main(["solve", "head_on_2", "--out", str(cmp)]) == 2


def test_with_json_the_output_lines_go_to_stderr(tmp_path, capsys):
    rec = tmp_path / "c.rrd"
    assert main(["compare", "head_on_2", "--methods", "relax", "--json", "--record",
                 str(rec)]) == 0
    cap = capsys.readouterr()
    assert isinstance(json.loads(cap.out), list)  # stdout: the JSON alone
    assert f"recording: {rec}" in cap.err


def _result(which: str) -> Result:
    x = np.full((3, 2, 2), 1.0 if which == "old" else 2.0)
    return Result(problem=None, method="m", outcome=Outcome.CONVERGED, t=np.arange(3.0),
                  x=x, summary={"status": "reached", "which": which})


def test_save_refuses_what_is_not_a_previous_result(tmp_path):
    r = _result("new")
    d = tmp_path / "d"
    d.mkdir()
    (d / "mine.txt").write_text("keep")
    with pytest.raises(ProblemError, match="mine.txt"):
        r.save(d)
    f = tmp_path / "f"
    f.write_text("keep")
    with pytest.raises(ProblemError, match="is a file"):
        r.save(f)
    assert (d / "mine.txt").read_text() == "keep" and f.read_text() == "keep"
    empty = tmp_path / "empty"
    empty.mkdir()
    r.save(empty)
    assert load_result_arrays(empty)[0]["which"] == "new"


CHILD = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    import trajopt.models.result as res
    from trajopt.models.result import Outcome, Result

    point, scheme, out = sys.argv[1:4]
    res._EXCHANGE = scheme == "exchange"

    def hook(at):
        if at == point:
            os.kill(os.getpid(), signal.SIGKILL)

    res._fault_hook = hook
    Result(problem=None, method="m", outcome=Outcome.CONVERGED, t=np.arange(3.0),
           x=np.full((3, 2, 2), 2.0), summary={"status": "reached", "which": "new"}).save(out)
""")

#: (scheme, the step after which the save is killed, the result ``out`` holds once
#: recovered). Linux swaps the folders in one step; elsewhere a backup and two renames.
KILLS = [("exchange", "written", "old"), ("exchange", "exchanged", "new"),
         ("rename", "written", "old"), ("rename", "backed_up", "old"),
         ("rename", "replaced", "new")]


def _whole(folder: Path) -> str | None:
    """``which`` of the whole result in ``folder`` (both files readable), else None."""
    try:
        with np.load(folder / "trajectory.npz") as z:
            x = z["x"]
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError, KeyError):
        return None
    assert np.all(x == (1.0 if summary["which"] == "old" else 2.0))
    return summary["which"]


@pytest.mark.parametrize("scheme, point, after", KILLS)
def test_a_save_killed_at_any_step_leaves_a_whole_result(tmp_path, scheme, point, after):
    if scheme == "exchange" and not sys.platform.startswith("linux"):
        pytest.skip("the one-step swap is Linux's renameat2")
    out = tmp_path / "out"
    _result("old").save(out)
    child = tmp_path / "child.py"
    child.write_text(CHILD)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, str(child), point, scheme, str(out)], env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == -signal.SIGKILL, p.stderr  # killed at that step
    # at the instant of the kill a whole result exists: in out, or in the backup the
    # rename scheme keeps while out is missing
    backups = [b for b in tmp_path.iterdir() if b.name.startswith(".out.old-")]
    assert _whole(out) is not None or [_whole(b) for b in backups] == ["old"]
    recover_folder(out)  # what the next save or read does first
    assert _whole(out) == after
    assert sorted(p.name for p in tmp_path.iterdir()) == ["child.py", "out"]
    _result("new").save(out)  # and the next save goes through
    assert _whole(out) == "new"


def test_the_rename_scheme_without_a_kill_replaces_whole(tmp_path, monkeypatch):
    monkeypatch.setattr(res, "_EXCHANGE", False)
    out = tmp_path / "out"
    _result("old").save(out)
    _result("new").save(out)
    assert _whole(out) == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.parametrize("scheme", ["exchange", "rename"])
def test_a_file_put_into_out_during_the_save_is_never_deleted(tmp_path, monkeypatch, scheme):
    """The folder is checked before the (long) write; whatever lands in it meanwhile is
    found when it is swapped out, put back, and the save refused."""
    if scheme == "exchange" and not sys.platform.startswith("linux"):
        pytest.skip("the one-step swap is Linux's renameat2")
    monkeypatch.setattr(res, "_EXCHANGE", scheme == "exchange")
    out = tmp_path / "out"
    _result("old").save(out)

    def drop(at: str) -> None:
        if at == "written":
            (out / "notes.txt").write_text("precious")

    monkeypatch.setattr(res, "_fault_hook", drop)
    with pytest.raises(ProblemError, match="notes.txt"):
        _result("new").save(out)
    assert (out / "notes.txt").read_text() == "precious"
    assert _whole(out) == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_save_refuses_a_symbolic_link(tmp_path):
    real = tmp_path / "real"
    _result("old").save(real)
    link = tmp_path / "link"
    link.symlink_to(real)
    with pytest.raises(ProblemError, match="symbolic link"):
        _result("new").save(link)
    assert link.is_symlink() and _whole(real) == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


def test_a_leftover_writability_probe_does_not_block_a_folder(tmp_path):
    out = tmp_path / "out"
    _result("old").save(out)
    (out / ".trajopt-probe-abc").mkdir()  # a check killed between its mkdir and rmdir
    _result("new").save(out)
    assert _whole(out) == "new" and sorted(p.name for p in out.iterdir()) == [
        "summary.json", "trajectory.npz"]


def test_the_api_saves_the_cli_s_results_the_same_way(tmp_path):
    r = trajopt.solve("head_on_2", "relax")
    r.save(tmp_path / "a" / "b")  # the API, like --out, makes the folder asked for
    assert load_result_arrays(tmp_path / "a" / "b")[0] == r.summary


WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    import trajopt.models.result as res
    from trajopt.models.result import Outcome, Result

    scheme, out, me, times = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    res._EXCHANGE = scheme == "exchange"
    for i in range(times):
        Result(problem=None, method="m", outcome=Outcome.CONVERGED, t=np.arange(3.0),
               x=np.full((3, 2, 2), 2.0), summary={"status": "reached", "which": "new",
                                                   "writer": me, "i": i}).save(out)
""")


@pytest.mark.parametrize("scheme", ["exchange", "rename"])
def test_concurrent_saves_to_one_folder_leave_one_whole_result(tmp_path, scheme):
    if scheme == "exchange" and not sys.platform.startswith("linux"):
        pytest.skip("the one-step swap is Linux's renameat2")
    out = tmp_path / "out"
    _result("old").save(out)
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs = [subprocess.Popen([sys.executable, str(script), scheme, str(out), str(k), "10"],
                              env=env, stderr=subprocess.PIPE, text=True) for k in range(3)]
    errors = [p.communicate(timeout=120)[1] for p in procs]
    if scheme == "exchange":  # the swap never leaves `out` missing: every save succeeds
        assert [p.returncode for p in procs] == [0, 0, 0], errors
    assert _whole(out) == "new"
    recover_folder(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "writer.py"]
