"""The thesis's published numbers, from ``tests/data/thesis_experiments.json``.

Every oracle a test compares against lives in the repository, with its provenance (the
``_provenance`` entry of the file: the thesis, and which section each key comes from). A
missing file or key fails the test loudly: an oracle is never replaced by a weaker check.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

DATA = Path(__file__).resolve().parent / "data"
THESIS = DATA / "thesis_experiments.json"


@cache
def _experiments() -> dict[str, Any]:
    if not THESIS.is_file():
        raise FileNotFoundError(f"the thesis oracles are missing: {THESIS} (restore it from git)")
    return json.loads(THESIS.read_text())


def thesis(key: str) -> dict[str, Any]:
    """The numbers the thesis prints for experiment ``key`` (e.g. ``"5.6.1_sphere_rendezvous"``).

    Raises ``KeyError`` naming the available keys when ``key`` is not there.
    """
    data = _experiments()
    if key not in data or key.startswith("_"):
        known = ", ".join(k for k in data if not k.startswith("_"))
        raise KeyError(f"no thesis oracle '{key}' in {THESIS.name}; known: {known}")
    return data[key]
