"""Dependency bounds that hold: every runtime dependency has a lower and an upper bound,
the lower bounds are exactly what CI's lowest leg pins, and the lock file satisfies them."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _pins(name: str) -> dict[str, Version]:
    out = {}
    for line in (ROOT / name).read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            req, _, version = line.partition("==")
            out[req.strip().lower()] = Version(version.strip())
    return out


RUNTIME = [Requirement(r) for r in PYPROJECT["project"]["dependencies"]]
EXTRAS = PYPROJECT["project"]["optional-dependencies"]
#: the sweep extra is in the test extra (as ``trajopt[sweep]``), so the lowest leg pins it too
SWEEP = [Requirement(r) for r in EXTRAS["sweep"]]
#: so is the sim extra (``trajopt[sim]``: MuJoCo)
SIM = [Requirement(r) for r in EXTRAS["sim"]]
TEST = [r for r in map(Requirement, EXTRAS["test"]) if r.name != "trajopt"]


@pytest.mark.parametrize("req", RUNTIME + SWEEP + SIM + TEST, ids=lambda r: r.name)
def test_every_dependency_has_a_lower_and_an_upper_bound(req):
    ops = {s.operator for s in req.specifier}
    assert ">=" in ops and "<" in ops, f"{req}: give it a tested lower and an upper bound"


def test_the_lowest_leg_pins_exactly_the_lower_bounds():
    pins = _pins("requirements-min.txt")
    lows = {r.name.lower(): next(Version(s.version) for s in r.specifier if s.operator == ">=")
            for r in RUNTIME + SWEEP + SIM}
    assert set(pins) == set(lows)
    for name, low in lows.items():
        assert pins[name] == low or (pins[name].release[:len(low.release)] == low.release
                                     and pins[name] >= low), (name, pins[name], low)


def test_the_lock_satisfies_every_bound_and_holds_every_dependency():
    pins = _pins("requirements-lock.txt")
    for r in RUNTIME + SWEEP + SIM + TEST:
        assert r.name.lower() in pins, f"{r.name} missing from requirements-lock.txt"
        assert r.specifier.contains(pins[r.name.lower()]), (r, pins[r.name.lower()])
    assert "trajopt" not in pins


def test_ci_runs_the_readme_test_command_verbatim_and_the_two_other_legs():
    readme = (ROOT / "README.md").read_text()
    block = readme.split("```bash\n", 1)[1].split("```", 1)[0].strip().splitlines()
    assert len(block) == 2
    ci = (ROOT / ".ci" / "run").read_text()
    assert block[1] in ci.splitlines()
    assert "requirements-lock.txt" in ci and "requirements-min.txt" in ci
