"""Shared fixtures: the bundled problems, a scratch problem writer."""

from __future__ import annotations

import os
import textwrap
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import settings

from trajopt.io.bundled import bundled_problems

# Hypothesis profiles (issue 24: a test that can fail by chance is a defect, so every
# property test must pass for any seed; the profiles only choose which seeds are tried):
# - "ci" (CI=true): a fixed derandomised search and no example database, so a run never
#   depends on what an earlier run left in .hypothesis/;
# - "random" (TRAJOPT_HYPOTHESIS=random, CI's second leg): fresh examples, no database;
#   pytest prints the seed it used (`--hypothesis-seed=N` replays it);
# - "local" otherwise: new examples every time, with the example database.
# None of them has a deadline: a test's examples take what the machine gives them (a
# loaded machine is no failure; hypothesis's 200 ms default failed the README command).
# TRAJOPT_HYPOTHESIS_STRESS=K multiplies every property test's example count by K (a
# search for tests that can fail by chance; not for CI).
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True,
                          database=None)
# explicit derandomize=False: under CI=true hypothesis makes its own "ci" profile the default,
# and a profile registered without it would inherit derandomize=True (no random seed)
settings.register_profile("random", deadline=None, print_blob=True, database=None,
                          derandomize=False)
settings.register_profile("local", deadline=None)
_PROFILE = os.environ.get("TRAJOPT_HYPOTHESIS") or ("ci" if os.environ.get("CI") else "local")
settings.load_profile(_PROFILE)
_STRESS = int(os.environ.get("TRAJOPT_HYPOTHESIS_STRESS", "0") or 0)

ROOT = Path(__file__).resolve().parent.parent
PROBLEMS = ROOT / "problems"


@pytest.fixture
def write_problem(tmp_path: Path) -> Callable[[str, str], Path]:
    """Write TOML text (dedented) to ``tmp_path/<name>.toml`` and return the path."""

    def _write(text: str, name: str = "p") -> Path:
        p = tmp_path / f"{name}.toml"
        p.write_text(textwrap.dedent(text))
        return p

    return _write


def bundled(family: str | None = None) -> list[str]:
    """Names of bundled problems (of one family)."""
    from trajopt.io.bundled import describe

    return [n for n, p in bundled_problems().items() if family is None or describe(p)[0] == family]


def pytest_collection_modifyitems(config, items):
    """Tests marked ``slow`` run only with TRAJOPT_SLOW=1 (skipped visibly otherwise);
    each must have a fast test covering the same code in the default run."""
    if _STRESS > 1:
        for item in items:
            fn = getattr(item, "obj", None)
            inner = getattr(getattr(fn, "hypothesis", None), "inner_test", None)
            own = getattr(fn, "_hypothesis_internal_use_settings", None)
            if inner is not None and own is not None:
                fn._hypothesis_internal_use_settings = settings(
                    own, max_examples=own.max_examples * _STRESS, database=None)
    if os.environ.get("TRAJOPT_SLOW"):
        return
    skip = pytest.mark.skip(reason="slow: set TRAJOPT_SLOW=1 to run")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
