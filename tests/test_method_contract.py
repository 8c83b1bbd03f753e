"""The method contract, driven by the registry: every registered method of every
registered family, on that family's small standard problems, keeps the promises every
method makes (as cvxpy runs one standard problem set against every solver).

- **vocabulary**: the planner's outcome is an ``Outcome``, the judge's status a ``Status``;
- **summary**: every common summary field is there, and every field it fills has a unit
  entry (``metrics.units_for``);
- **determinism**: two runs of the same problem give the same trajectory, arrays and
  summary numbers (timings excluded);
- **time limit**: a run whose budget is spent before its first step ends ``stalled``,
  marked ``time_limited``, holding the family's initial state, and says so;
- **safety**: a method that declares a guarantee (``Method.guarantee``) keeps its family's
  rule on every standard problem, as the family's judge measures it.

Ctrl-C is the same contract for every method too; it needs a child process per solve and
lives in tests/test_interrupt.py (``test_sigint_ends_every_registered_method``, also
parametrised from the registry).

A new family must name its standard problems in :data:`STANDARD` (the first test fails
until it does); a new method is picked up with no edit here.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

import trajopt
from trajopt import api, families, planners
from trajopt.cli import main
from trajopt.metrics import COMMON_FIELDS, measure_for, units_for
from trajopt.metrics.positions import SAFETY_TOL
from trajopt.models.result import Guarantee, Outcome, Result, Status

#: Each family's small standard problems (bundled; every method solves each in seconds):
#: a head-on swap (2D) and a 3D crossing; a sphere with keep-out cones; spacecraft that
#: must keep cameras out of each other's cones; a tracked flight with gusts.
STANDARD: dict[str, tuple[str, ...]] = {
    "positions": ("head_on_2", "cross_path_3d_4"),
    "sphere": ("sphere_no_fly_zones", "atc_frankfurt_sector"),  # cones; an airspace
    "attitudes": ("att_4_5_2_avoid_same_frame",),
    "tracking": ("track_half_pitch_gusts",),
}

#: A time limit spent before any planner's first step, seconds.
SPENT_LIMIT_S = 1e-9
#: Suffixes of timing arrays and fields (wall clock: differ between two runs).
TIMING_SUFFIXES = ("_ms", "_s")


def _takers(problem: str) -> list[str]:
    """The methods that take ``problem`` with its file's options (the others decline it
    before any work, as ``trajopt compare`` lists them)."""
    return list(trajopt.api.check(problem).options)


def _cases() -> list[Any]:
    return [pytest.param(problem, m.name, id=f"{m.family}-{m.name}-{problem}")
            for family in families.names() for problem in STANDARD.get(family, ())
            for m in planners.methods(family) if m.name in _takers(problem)]


CASES = _cases()
#: The cases whose method declares a safety guarantee.
GUARANTEED = [c for c in CASES if planners.get(trajopt.load(c.values[0]).family, c.values[1])
              .guarantee != Guarantee.NONE]


@pytest.fixture(scope="module")
def solved() -> dict[tuple[str, str], Result]:
    """The results of the first run of each case, shared by the tests (solved once)."""
    return {}


def _solve(solved: dict[tuple[str, str], Result], problem: str, method: str) -> Result:
    if (problem, method) not in solved:
        solved[problem, method] = trajopt.solve(problem, method)
    return solved[problem, method]


def _fingerprint(r: Result) -> tuple[str, dict[str, Any]]:
    """The hash of a run's trajectory and non-timing arrays, and its summary's numbers
    without timings (as benchmarks/run_hashes.py compares whole runs)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(r.t, float).tobytes())
    h.update(np.ascontiguousarray(r.x if r.x is not None else r.q, float).tobytes())
    for k in sorted(k for k in r.arrays if not k.endswith(TIMING_SUFFIXES)):
        h.update(k.encode())
        h.update(np.ascontiguousarray(r.arrays[k]).tobytes())
    summary = {k: v for k, v in r.summary.items()
               if isinstance(v, int | float | str | bool | None) and "wall" not in k
               and (k == "makespan_s" or not k.endswith(TIMING_SUFFIXES))}
    return h.hexdigest(), summary


def test_every_registered_family_has_standard_problems_and_methods():
    for family in families.names():
        assert family in STANDARD, f"family '{family}': name its standard problems here"
        assert planners.methods(family), f"family '{family}' has no registered method"
        for name in STANDARD[family]:
            assert trajopt.load(name).family == family
        taken = {m for name in STANDARD[family] for m in _takers(name)}
        for m in planners.methods(family):  # every method meets the contract somewhere
            assert m.name in taken, f"no standard problem of '{family}' is taken by {m.name}"


def test_every_method_declares_the_contract():
    """Declared, not read from module globals: an avoiding method of a family whose rule
    another method guarantees guarantees it too (one rule per family), and a baseline
    guarantees nothing."""
    for family in families.names():
        ms = planners.methods(family)
        rules = {m.guarantee for m in ms} - {Guarantee.NONE}
        assert len(rules) <= 1, f"family '{family}' has two safety rules: {rules}"
        for m in ms:
            assert callable(m.run) and (m.validate is None or callable(m.validate))
            assert m.score is None or callable(m.score)
            assert isinstance(m.network, bool) and m.description
            if not m.avoids:
                assert m.guarantee == Guarantee.NONE
            elif rules:
                assert m.guarantee in rules, f"{family} {m.name} does not keep {rules}"


@pytest.mark.parametrize("problem,method", CASES)
def test_status_vocabulary_and_summary_fields(solved, problem: str, method: str) -> None:
    r = _solve(solved, problem, method)
    assert isinstance(r.outcome, Outcome)
    s = r.summary
    assert Status(s["status"]).value == s["status"] and Outcome(s["outcome"]) == r.outcome
    assert s["method"] == method and s["family"] == r.problem.family
    missing = set(COMMON_FIELDS) - set(s)
    assert not missing, f"summary lacks {sorted(missing)}"
    units = units_for(r.problem.family, r.problem)
    filled = {k for k, v in s.items() if v is not None}
    assert not filled - set(units), "fields filled without a unit entry"
    if s["status"] != Status.REACHED:
        assert s["message"], "a verdict other than reached says why"


@pytest.mark.parametrize("problem,method", CASES)
def test_two_runs_are_identical(solved, problem: str, method: str) -> None:
    first = _solve(solved, problem, method)
    again = trajopt.solve(problem, method)
    assert _fingerprint(again) == _fingerprint(first)


@pytest.mark.parametrize("problem,method", CASES)
def test_a_spent_time_limit_is_honoured(problem: str, method: str) -> None:
    p = trajopt.load(problem)
    r = trajopt.solve(p, method, time_limit=SPENT_LIMIT_S)
    assert r.outcome == Outcome.STALLED and r.summary["status"] == Status.STALLED
    assert r.stats.get("time_limited") is True and "time limit" in r.message
    x0, kind, _, _ = families.of(p).initial_state(p)
    states = getattr(r, kind)
    np.testing.assert_array_equal(states[0], x0)  # what it holds starts where p starts


def _safety_margin(r: Result) -> tuple[float | None, float]:
    """(the margin of the family's rule the method guarantees, the judge's tolerance):
    kept radii (metres, the judge's SAFETY_TOL), or the judge's constraint margin
    (radians on the sphere, the keep-out margin of the cameras) against its own
    violation tolerance."""
    s, g = r.summary, planners.get(r.problem.family, r.method).guarantee
    tol = measure_for(r.problem.family)(r).violation_tolerance
    if g == Guarantee.KEPT_RADII:
        return s["min_safety_clearance"], SAFETY_TOL
    if g == Guarantee.SEPARATION:
        return s["min_clearance"], tol
    if g == Guarantee.KEEP_OUT:
        deg = s["min_cone_margin_deg"]
        return (None if deg is None else float(np.radians(deg))), tol
    raise AssertionError(f"no check for guarantee {g}")


@pytest.mark.parametrize("problem,method", GUARANTEED)
def test_a_declared_guarantee_is_kept(solved, problem: str, method: str) -> None:
    r = _solve(solved, problem, method)
    margin, tol = _safety_margin(r)
    assert margin is not None, "a standard problem of the family exercises its rule"
    assert margin >= -tol, f"{method} entered its family's rule by {-margin:.3g}"
    assert not r.summary["collisions"]  # 0, or None where the family counts none
    assert r.summary["status"] not in (Status.COLLIDED, Status.UNSAFE)


# -- options resolved and validated once per solve -------------------------------------------

def _counting(monkeypatch: pytest.MonkeyPatch, family: str, name: str) -> list[int]:
    """Count the calls of method ``name``'s validator (and of its module's ``validate``,
    which a planner might call itself)."""
    import importlib

    m = planners.get(family, name)
    calls: list[int] = []
    original = m.validate

    def counted(p: Any, options: dict[str, Any], *args: Any) -> None:
        calls.append(1)
        original(p, options, *args)

    monkeypatch.setitem(planners.METHODS, (family, name), replace(m, validate=counted))
    module = importlib.import_module(m.run.__module__)
    if getattr(module, "validate", None) is original:
        monkeypatch.setattr(module, "validate", counted)
    return calls


@pytest.mark.parametrize("method", ["relax", "crowd", "nlp"])
def test_a_cli_solve_validates_its_options_once(monkeypatch, tmp_path, capsys, method):
    calls = _counting(monkeypatch, "positions", method)
    assert main(["solve", "head_on_2", "--method", method, "--json"]) == 0
    assert len(calls) == 1


@pytest.mark.parametrize("method", ["relax", "crowd"])
def test_an_api_solve_validates_once_and_trusts_resolved_options(monkeypatch, method):
    calls = _counting(monkeypatch, "positions", method)
    p = trajopt.load("head_on_2")
    trajopt.solve(p, method)
    assert len(calls) == 1
    resolved = planners.resolve_options(p, planners.get("positions", method), None)
    assert len(calls) == 2
    r = api.solve(p, method, resolved=resolved)
    assert len(calls) == 2 and r.summary["status"] == Status.REACHED
    planners.run(p, options=resolved)
    assert len(calls) == 2
    with pytest.raises(ValueError, match="resolve them for this problem"):
        api.solve(trajopt.load("head_on_2"), method, resolved=resolved)  # another problem


def test_resolved_options_are_the_plain_dict_read_only():
    """They hash into a sweep's run keys as the plain dict did, and cannot be changed
    after their check (a copy is a plain dict, trusted nowhere)."""
    import copy
    import json

    p = trajopt.load("head_on_2")
    o = planners.resolve_options(p, planners.get("positions", "relax"), {"phi_deg": 100.0})
    plain = dict(o)
    assert o == plain and o["phi_deg"] == 100.0 and o.overridden
    assert json.dumps(o, sort_keys=True, default=repr) == json.dumps(plain, sort_keys=True)
    with pytest.raises(TypeError, match="read-only"):
        o["phi_deg"] = 1.0
    with pytest.raises(TypeError, match="read-only"):
        o.update(phi_deg=1.0)
    assert type(copy.deepcopy(o)) is dict and copy.deepcopy(o) == plain


@pytest.mark.parametrize("names,counted", [(("relax", "crowd"), ("relax", "crowd")),
                                           (("crowd", "nlp"), ("nlp",))])
def test_a_cli_compare_validates_each_method_once(monkeypatch, capsys, names, counted):
    """Once each, the scoring of every result in the NLP's objective included (it reuses
    the NLP's resolved options). A warm start is a solve of its own and resolves the
    options of the method it starts from (the NLP's: relax or scp; scp's: crowd), so those
    are not counted where a warm start runs them."""
    counts = {m: _counting(monkeypatch, "positions", m) for m in counted}
    assert main(["compare", "head_on_2", "--methods", ",".join(names), "--json"]) == 0
    assert '"nlp_objective"' in capsys.readouterr().out
    assert {m: len(c) for m, c in counts.items()} == dict.fromkeys(counted, 1)
