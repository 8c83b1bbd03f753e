"""trajopt.api.check and trajopt.api.failed: the entries through which the sweep (and
``trajopt check``) validate a problem and its methods' options without solving, and record
a run that produced no result."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from trajopt import api
from trajopt.core.errors import ProblemError, SolverNotFound

#: A generated positions problem: two vehicles swapping sides, relax's cone angle set.
DOC = {"family": "positions", "generate": {"kind": "antipodal", "n": 2},
       "method": {"relax": {"phi_deg": 100}}}


def test_a_document_is_checked_like_its_file(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('family = "positions"\n[generate]\nkind = "antipodal"\nn = 2\n'
                 '[method.relax]\nphi_deg = 100\n')
    doc = copy.deepcopy(DOC)
    from_doc = api.check(doc, file=f, name="p")
    from_file = api.check(f)
    assert doc == DOC  # the caller's document is not changed
    assert from_doc.problem.name == from_file.problem.name == "p"
    assert from_doc.options == from_file.options
    # every method by default, each with its options resolved: the file's value, as a float
    assert list(from_doc.options) == api.methods("positions") and not from_doc.declined
    assert from_doc.options["relax"]["phi_deg"] == 100.0
    assert isinstance(from_doc.options["relax"]["phi_deg"], float)


def test_only_the_methods_asked_for_and_their_overrides():
    c = api.check(DOC, ["crowd", "relax"], options={"relax": {"phi_deg": 95}})
    assert list(c.options) == ["crowd", "relax"] and c.options["relax"]["phi_deg"] == 95.0
    assert api.check(DOC, []).options == {}  # none: only the problem and its default


WHERE = "sweep.toml[generate[0]]"


@pytest.mark.parametrize("doc,methods_,options,file,field", [
    ({**DOC, "method": {"relax": {"nope": 1}}}, ["relax"], None, WHERE, "method.relax.nope"),
    # a bad override is the caller's, not the file's
    (DOC, ["relax"], {"relax": {"phi_deg": "wide"}}, None, "method.relax.phi_deg"),
    ({**DOC, "method": {"default": "relaxx"}}, [], None, WHERE, "method.default"),
    ({"family": "positions"}, [], None, WHERE, None),  # no agents: the loader's own field
])
def test_bad_fields_are_problem_errors_naming_them(doc, methods_, options, file, field):
    with pytest.raises(ProblemError) as e:
        api.check(doc, methods_, options=options, file=WHERE)
    assert e.value.file == file
    if field is not None:
        assert e.value.field == field


def test_an_unknown_method_is_solver_not_found():
    with pytest.raises(SolverNotFound, match="no method 'relaxx'"):
        api.check(DOC, ["relaxx"])


def test_a_method_that_declines_the_problem_is_listed_with_its_reason(monkeypatch):
    monkeypatch.setenv("TRAJOPT_MAX_MEMORY_GB", "0.02")  # the NLP of 60 vehicles is past it
    big = {"family": "positions", "generate": {"kind": "antipodal", "n": 60}}
    c = api.check(big, ["nlp", "relax"])
    assert list(c.options) == ["relax"] and list(c.declined) == ["nlp"]
    assert "0.02 GB" in c.declined["nlp"] and "(fix: " in c.declined["nlp"]


def test_failed_is_a_judged_error_result_holding_the_initial_state():
    p = api.check(DOC, []).problem
    r = api.failed(p, "relax", "timed out", 2.5)
    assert r.summary["status"] == "error" and r.summary["message"] == "timed out"
    assert r.summary["solve_wall_s"] == 2.5 and r.method == "relax"
    assert r.x.shape == (1, 2, 2)
    starts = np.array([a.start for a in p.agents])
    np.testing.assert_array_equal(r.x[0], starts)


def test_must_take_turns_a_decline_into_the_error(monkeypatch):
    """``must_take``: a method that may not decline (the one ``trajopt solve`` runs, the
    file's default for ``trajopt check``) raises its reason; the others are still listed."""
    monkeypatch.setenv("TRAJOPT_MAX_MEMORY_GB", "0.02")  # the NLP of 60 vehicles is past it
    big = {"family": "positions", "generate": {"kind": "antipodal", "n": 60}}
    with pytest.raises(ProblemError) as e:
        api.check(big, ["nlp", "relax"], must_take=["nlp"])
    assert e.value.field == "method.nlp" and "0.02 GB" in e.value.message
    c = api.check(big, ["nlp", "relax"], must_take=["relax"])
    assert list(c.options) == ["relax"] and list(c.declined) == ["nlp"]


def test_the_resolved_options_are_what_solve_trusts():
    """The options :func:`api.check` returns are the ones a solve runs with (trusted, not
    resolved again), and they give the result a solve that resolves its own gives."""
    c = api.check(DOC, ["relax"])
    p, opts = c.problem, c.options["relax"]
    a = api.solve(p, "relax", resolved=opts)
    b = api.solve(p, "relax")
    np.testing.assert_array_equal(a.x, b.x)
    assert a.summary["status"] == b.summary["status"] == "reached"


def test_default_method_checks_the_files_default():
    assert api.default_method(api.check(DOC, []).problem).name == api.methods("positions")[0]
    with pytest.raises(ProblemError) as e:
        api.default_method(dataclasses.replace(api.load("head_on_2"), method="relaxx"))
    assert e.value.field == "method.default" and "did you mean 'relax'" in e.value.fix
    with pytest.raises(SolverNotFound, match="no method 'warp'"):
        api.method("positions", "warp")
