"""The problems bundled with trajopt (the repository's ``problems/`` folder)."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

from trajopt.io.reader import Reader
from trajopt.io.tables import parse_expect
from trajopt.models.problem import Expectation

#: The ``trajopt`` package folder (this module sits in ``trajopt/io``).
_HERE = Path(__file__).resolve().parents[1]


def problems_dir() -> Path:
    """Folder of the bundled problem files.

    ``$TRAJOPT_PROBLEMS`` overrides it; an installed wheel carries them as
    ``trajopt/_problems``; a source checkout has them in ``problems/``.
    """
    env = os.environ.get("TRAJOPT_PROBLEMS")
    if env:
        return Path(env)
    for cand in (_HERE / "_problems", _HERE.parent / "problems"):
        if cand.is_dir():
            return cand
    return _HERE.parent / "problems"


def bundled_problems() -> dict[str, Path]:
    """Bundled problems by name (file stem), sorted by name."""
    d = problems_dir()
    return {p.stem: p for p in sorted(d.glob("*.toml"))} if d.is_dir() else {}


def resolve(name_or_path: str | Path) -> Path:
    """A path as given when it exists or looks like a path, else the bundled problem
    of that name (``"rendezvous_10"`` -> ``problems/rendezvous_10.toml``)."""
    p = Path(name_or_path)
    if p.exists() or p.suffix == ".toml" or len(p.parts) > 1:
        return p
    return bundled_problems().get(str(name_or_path), p)


def describe(path: Path) -> tuple[str, str]:
    """(family, title) of a problem file without validating it (for listings)."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return ("?", "(unreadable)")
    return (str(data.get("family", "?")), str(data.get("title", "")))


def expected(path: Path) -> Expectation | None:
    """The ``[expect]`` table of a problem file, validated as the loader does, without
    loading the problem (for listings); None when the file declares none.

    Raises
    ------
    ProblemError
        For an unreadable file or an invalid ``[expect]`` table.
    """
    from trajopt.io.tables import read_toml

    return parse_expect(Reader(read_toml(path), path))
