"""docs/architecture.md's "One path of a solve" names the code it walks through: every
dotted name there (``api.check``, ``core.deadline.process_started``, ...) must be a module
or an attribute of trajopt, so the page cannot drift from the code unnoticed."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "architecture.md"
#: The packages a dotted name of the page starts with.
ROOTS = ("cli", "api", "io", "families", "planners", "core", "safety", "backends", "metrics",
         "models", "record", "formulations", "maths", "sweep", "tracking")
NAME = re.compile(r"\b((?:" + "|".join(ROOTS) + r")(?:\.\w+)+)")


def _section(text: str, title: str) -> str:
    start = text.index(f"## {title}")
    end = text.find("\n## ", start + 1)
    return text[start:end if end > 0 else None]


def _resolves(dotted: str) -> bool:
    """Whether ``trajopt.<dotted>`` is a module or a chain of attributes of one."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module("trajopt." + ".".join(parts[:k]))
        except ModuleNotFoundError:
            continue
        try:
            for attr in parts[k:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return False
        return True
    return False


def test_the_path_of_a_solve_names_real_code():
    names = sorted(set(NAME.findall(_section(DOC.read_text(), "One path of a solve"))))
    assert len(names) >= 15, names  # the walk names the code, it does not paraphrase it
    missing = [n for n in names if not _resolves(n)]
    assert not missing, f"docs/architecture.md names code that does not exist: {missing}"


def test_the_check_finds_a_name_that_does_not_exist():
    assert _resolves("api.check") and _resolves("core.deadline.FINISH_SHARE")
    assert not _resolves("api.no_such_entry") and not _resolves("nosuch.module")
