"""Shared fixtures: the bundled problems, a scratch problem writer."""

from __future__ import annotations

import os
import textwrap
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import settings

from trajopt.io.bundled import bundled_problems

# CI runs the property tests with a fixed derandomised search, so that a green main stays
# green; local runs explore new examples every time (set CI=1 to reproduce CI's search).
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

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
    if os.environ.get("TRAJOPT_SLOW"):
        return
    skip = pytest.mark.skip(reason="slow: set TRAJOPT_SLOW=1 to run")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
