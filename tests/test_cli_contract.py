"""The command-line contract, kept by every subcommand: a closed pipe, ``check`` rejecting
what ``solve`` would, errors that name the file, ``compare``'s exit code with a baseline,
``--set`` and ``--debug`` after the subcommand."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import pytest

import trajopt
from trajopt import planners
from trajopt.cli import EXIT_SIGPIPE, main, parse_sets
from trajopt.core.errors import ProblemError

HEAD_ON = """
family = "positions"
name = "two"
[team]
radius = 0.1
safety = 0.1
[[agents]]
start = [0.0, 0.0]
goal = [3.0, 0.0]
[[agents]]
start = [3.0, 0.0]
goal = [0.0, 0.0]
[graph]
topology = "complete"
[consensus]
protocol = "leaderless"
dt = 0.1
max_steps = 400
"""


def test_a_closed_pipe_ends_quietly_as_unix_tools_do():
    # `trajopt list | head -1`: the reader takes one line and goes away
    proc = subprocess.Popen([sys.executable, "-m", "trajopt.cli", "list"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = proc.stdout.readline()
    proc.stdout.close()
    _, err = proc.communicate(timeout=60)
    assert first.strip()
    assert proc.returncode in (0, EXIT_SIGPIPE), err
    assert b"Error" not in err and b"Traceback" not in err, err


def test_broken_pipe_inside_a_command_is_exit_141(monkeypatch, capsys):
    def closed(args):
        raise BrokenPipeError

    monkeypatch.setattr("trajopt.cli.cmd_list", closed)  # bound when the parser is built
    assert main(["list"]) == EXIT_SIGPIPE
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("table,field", [
    ('mode = "centralised"', "method.relax.mode"),
    ("phi_deg = 45", "method.relax.phi_deg"),
    ('solver = "mosek"', "method.relax.solver"),
    ("mu = nan", "method.relax.mu"),
    ("[method.scp]\nblock = 0", "method.scp.block"),
    ('[method.scp]\nsolver = "mosek"', "method.scp.solver"),
])
def test_check_rejects_what_solve_would(write_problem, capsys, table, field):
    text = table if table.startswith("[") else f"[method.relax]\n{table}"
    f = write_problem(HEAD_ON + text + "\n")
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and field in err, err
    # and solve rejects it the same way, before any work
    assert main(["solve", str(f), "--method", field.split(".")[1]]) == 2
    assert field in capsys.readouterr().err


def test_check_rejects_an_unknown_default_method(write_problem, capsys):
    f = write_problem(HEAD_ON.replace('name = "two"', 'name = "two"\n[method]\n'
                                      'default = "bogus"\n'), "bogus")
    assert main(["check", str(f)]) == 2
    assert "bogus" in capsys.readouterr().err


def test_every_bundled_problem_passes_check(capsys):
    from trajopt.io.bundled import bundled_problems

    for name in bundled_problems():
        assert main(["check", name]) == 0, capsys.readouterr().err


def test_errors_raised_while_solving_name_the_file(write_problem, monkeypatch):
    f = write_problem(HEAD_ON)
    m = planners.get("positions", "relax")

    def deep(p, o, prog):
        raise ProblemError("something deep", field="agents[1].goal", fix="move it")

    monkeypatch.setitem(planners.METHODS, ("positions", "relax"), replace(m, run=deep))
    with pytest.raises(ProblemError) as e:
        trajopt.solve(f, "relax")
    assert str(e.value).startswith(str(f)) and "<problem>" not in str(e.value)


def test_compare_exits_0_when_the_avoiding_methods_reach_and_marks_the_baseline(
        write_problem, capsys):
    f = write_problem(HEAD_ON)
    assert main(["compare", str(f), "--methods", "relax,consensus", "--json"]) == 0
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["consensus"]["status"] == "collided" and rows["consensus"]["baseline"]
    assert rows["relax"]["status"] == "reached" and not rows["relax"]["baseline"]
    assert main(["compare", str(f), "--methods", "relax,consensus"]) == 0
    assert "consensus (baseline)" in capsys.readouterr().out


def test_compare_fails_when_an_avoiding_method_does_not_reach(write_problem, capsys):
    f = write_problem(HEAD_ON.replace("max_steps = 400", "max_steps = 5"), "short")
    assert main(["compare", str(f), "--methods", "relax,consensus"]) == 1


def test_set_overrides_are_applied_and_validated(write_problem, capsys):
    f = write_problem(HEAD_ON)
    assert main(["solve", str(f), "--set", "relax.psi_deg=30", "--set",
                 "relax.mode=decentralized", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "reached"
    assert main(["solve", str(f), "--set", "relax.phi_deg=45"]) == 2
    err = capsys.readouterr().err
    assert "--set relax.phi_deg" in err and str(f) in err
    assert main(["solve", str(f), "--set", "relax.nope=1"]) == 2
    assert main(["solve", str(f), "--set", "phi_deg=100"]) == 2
    assert main(["solve", str(f), "--method", "relax", "--set", "nlp.tol=1e-6"]) == 2
    assert main(["compare", str(f), "--methods", "relax,consensus",
                 "--set", "relax.psi_deg=30"]) == 0
    assert main(["check", str(f), "--set", "relax.mode=centralised"]) == 2


def test_set_values_are_toml():
    assert parse_sets(["relax.phi_deg=100", "relax.mode=decentralized", "nlp.tol=1e-6",
                       "relax.swap=false", 'relax.solver="clarabel"']) == {
        "relax": {"phi_deg": 100, "mode": "decentralized", "swap": False,
                  "solver": "clarabel"}, "nlp": {"tol": 1e-6}}


def test_debug_is_accepted_after_the_subcommand(write_problem, capsys):
    f = write_problem(HEAD_ON)
    assert main(["check", str(f), "--debug"]) == 0
    assert main(["--debug", "check", str(f)]) == 0
    assert main(["list", "--debug"]) == 0


# -- every subcommand: a bad input is exit 2 in one line, before any work (issue 28.5) ------

@pytest.fixture
def no_work(monkeypatch):
    """Any solve is a test failure: a bad input must be refused before the work."""

    def solved(*a, **k):
        raise AssertionError("the work started on a bad input")

    monkeypatch.setattr("trajopt.api.solve", solved)
    monkeypatch.setattr("trajopt.api.compare", solved)
    monkeypatch.setattr("trajopt.sweep.run_sweep", solved)


@pytest.mark.parametrize("argv, words", [
    (["compare", "head_on_2", "--methods", ""], "field '--methods': names no method"),
    (["compare", "head_on_2", "--methods", " , "], "field '--methods': names no method"),
    (["compare", "head_on_2", "--methods", "relax,,nlp"], "has an empty name"),
    (["compare", "head_on_2", "--methods", "relax,relax"], "names relax more than once"),
    (["compare", "head_on_2", "--methods", "relax,warp"], "no method 'warp'"),
    (["solve", "head_on_2", "--method", ""], "field '--method': names no method"),
    (["solve", "head_on_2", "--set", "=3"], "head_on_2.toml: field '--set'"),
    (["sweep", "head_on_2", "--serial", "--scheduler", "tcp://127.0.0.1:1"],
     "field '--scheduler': --scheduler is for a Dask sweep"),
    (["sweep", "head_on_2", "--serial", "--workers", "2"], "field '--workers'"),
    (["report", "__FILE__"], "is a file, not a sweep folder"),
])
def test_a_bad_input_to_any_subcommand_is_exit_2_in_one_line(tmp_path, capsys, no_work,
                                                            argv, words):
    afile = tmp_path / "afile"
    afile.write_text("x")
    argv = [str(afile) if a == "__FILE__" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and words in err, err
    assert "Traceback" not in err and "internal error" not in err


@pytest.mark.parametrize("argv", [
    ["solve", "head_on_2", "--time-limit", "-3"], ["solve", "head_on_2", "--time-limit", "nan"],
    ["compare", "head_on_2", "--time-limit", "inf"], ["track", "head_on_2", "--time-limit", "0"],
    ["sweep", "head_on_2", "--workers", "0"], ["sweep", "head_on_2", "--time-limit", "-1"],
    ["view", "x.rrd", "--web", "--port", "99999"],
])
def test_a_value_out_of_range_is_refused_by_the_parser_with_exit_2(capsys, no_work, argv):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err  # one line, no usage block
    assert err[0].startswith(f"trajopt {argv[0]}: error: argument {argv[-2]}: "), err
    assert err[0].endswith(f"(see: trajopt {argv[0]} --help)")


def test_a_track_seed_out_of_range_names_the_file_and_the_option(capsys):
    assert main(["track", "head_on_2", "--seed", "1" * 30]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: head_on_2: field '--seed': ") and err.count("\n") == 1
