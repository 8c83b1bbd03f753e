"""``trajopt compare`` on every problem (issue 27, deliverable 3): every method that takes
the file runs, every method that declines it is listed with its reason (table and JSON),
and the exit code follows the methods that ran (2 only when none takes the file)."""

from __future__ import annotations

import argparse
import json

import pytest

from trajopt import planners
from trajopt.cli import DECLINED, compare_plan, main
from trajopt.core.errors import ProblemError
from trajopt.io.bundled import bundled_problems
from trajopt.io.loader import load

#: a [network] table: only the methods that model switching / lossy links take the file
#: (positions: relax and the consensus baseline); the others decline it as a whole
NETWORK = '\n[network]\nrange = 100.0\n'


def _own_declines(p) -> dict[str, str]:
    """The methods that turn ``p`` down, asked of the planners directly (their options
    check on the field ``method.<name>``), independent of the CLI."""
    out = {}
    for m in planners.methods(p.family):
        try:
            planners.resolve_options(p, m, None)
        except ProblemError as e:
            if e.field == f"method.{m.name}":
                out[m.name] = e.message
            else:
                raise
    return out


@pytest.mark.parametrize("name", sorted(bundled_problems()))
def test_compare_takes_every_bundled_problem(name):
    """No bundled problem makes `compare` exit 2 before any work: some method takes each,
    and the ones listed as declining are exactly those whose own check turns it down."""
    p = load(name)
    ms, ran, declined, _ = compare_plan(p, argparse.Namespace(methods=None, set=None))
    assert ran, f"{name}: no method takes it"
    assert [m.name for m in ms] == [m.name for m in planners.methods(p.family)]
    own = _own_declines(p)
    assert set(declined) == set(own)
    for m, why in declined.items():
        assert own[m] in why  # the planner's reason, word for word (plus its fix)
    assert {m.name for m in ran} | set(declined) == {m.name for m in ms}


def _networked(write_problem, default: str | None = None):
    """The bundled head_on_2 with a [network] table (and optionally another default)."""
    text = bundled_problems()["head_on_2"].read_text()
    if default is not None:
        text = text.replace('default = "relax"', f'default = "{default}"')
        assert f'default = "{default}"' in text
    return write_problem(text + NETWORK, name="head_on_2_network")


def test_declined_methods_are_listed_with_their_reason_in_the_json(write_problem, capsys):
    f = _networked(write_problem)
    assert main(["compare", str(f), "--methods", "nlp,relax,crowd,consensus", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["method"] for r in rows] == ["nlp", "relax", "crowd", "consensus"]
    by = {r["method"]: r for r in rows}
    for m in ("nlp", "crowd"):
        assert by[m]["status"] == DECLINED
        assert "[network]" in by[m]["message"] and "fix:" in by[m]["message"]
        assert "path_length_total" not in by[m]
    assert by["relax"]["status"] == "reached"
    # the gap is relative to the first method that ran, not to the declined first row
    assert by["relax"]["path_gap_pct"] == 0.0
    gap = 100 * (by["consensus"]["path_length_total"] / by["relax"]["path_length_total"] - 1)
    assert by["consensus"]["path_gap_pct"] == pytest.approx(gap, rel=1e-12)


def test_declined_methods_are_listed_in_the_table(write_problem, capsys):
    f = _networked(write_problem)
    assert main(["compare", str(f), "--methods", "relax,scp"]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("scp "))
    assert row.split()[1] == DECLINED
    assert f"{DECLINED}: scp does not take this problem: method 'scp' does not model " \
           "[network]" in out


def test_the_exit_code_follows_the_methods_that_ran(write_problem, capsys):
    f = _networked(write_problem)
    # the consensus baseline alone ran, and collided head-on: exit 1, whatever nlp declined
    assert main(["compare", str(f), "--methods", "consensus,nlp", "--json"]) == 1
    rows = {r["method"]: r["status"] for r in json.loads(capsys.readouterr().out)}
    assert rows == {"consensus": "collided", "nlp": DECLINED}


def test_no_method_that_takes_the_file_is_an_input_error(write_problem, capsys):
    f = _networked(write_problem)
    assert main(["compare", str(f), "--methods", "nlp,crowd"]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "field '--methods'" in err and "no method" in err
    assert "compare with a method that takes it: relax, consensus" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_bad_option_of_a_declining_method_is_still_bad_input(write_problem, capsys):
    f = _networked(write_problem)
    assert main(["compare", str(f), "--set", "nlp.no_such_option=1"]) == 2
    assert "--set nlp.no_such_option" in capsys.readouterr().err


def test_the_default_method_may_decline_a_comparison_not_a_check(write_problem, capsys):
    f = _networked(write_problem, default="nlp")
    assert main(["check", str(f)]) == 2  # solve with the default method would fail
    capsys.readouterr()
    assert main(["compare", str(f), "--methods", "nlp,relax", "--json"]) == 0
    rows = {r["method"]: r["status"] for r in json.loads(capsys.readouterr().out)}
    assert rows == {"nlp": DECLINED, "relax": "reached"}


def test_a_bundled_crowd_lists_what_declines_it(capsys):
    """The 100-vehicle crowd of the README: the methods its planners turn down (the NLP's
    team cap while it has one) are listed, and `crowd` still runs and decides the exit."""
    name = "crowd_antipodal_2d_100"
    own = _own_declines(load(name))
    if "nlp" not in own:
        pytest.skip("the NLP takes this crowd now; the network tests cover declines")
    assert main(["compare", name, "--methods", "crowd,nlp", "--json"]) == 0
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["crowd"]["status"] == "reached"
    assert rows["nlp"]["status"] == DECLINED and own["nlp"] in rows["nlp"]["message"]
