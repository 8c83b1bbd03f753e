"""Shared helper of the benchmark scripts: write one section of docs/BENCHMARKS.md.

Each script owns the section between ``<!-- BEGIN <name> -->`` and ``<!-- END <name> -->``
and rewrites only that, stamped with the machine and the date, so scripts can be rerun
independently.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "BENCHMARKS.md"
#: the thesis's published numbers, with their provenance (shared with the tests)
THESIS = Path(__file__).resolve().parent.parent / "tests" / "data" / "thesis_experiments.json"

HEADER = """# Benchmarks

Every number here is written by a script in `benchmarks/`; rerun it to refresh its
section (`python benchmarks/<script>.py`). Each section says the machine and the date.
Timings are wall-clock seconds on that machine; they are goals to watch, never test asserts.
"""


def machine() -> str:
    """A one-line description of this machine."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"{platform.system()} {platform.release()}")


def thesis_reference(key: str) -> dict:
    """The numbers the thesis prints for experiment ``key`` (``tests/data``); a missing
    file or key raises, so a published figure is never silently left out of a table."""
    import json

    data = json.loads(THESIS.read_text())
    if key not in data:
        raise KeyError(f"no thesis reference '{key}' in {THESIS}")
    return data[key]


def write_section(name: str, title: str, body: str) -> None:
    """Replace (or append) the section ``name`` of docs/BENCHMARKS.md."""
    DOC.parent.mkdir(parents=True, exist_ok=True)
    text = DOC.read_text() if DOC.exists() else HEADER
    stamp = f"_Machine: {machine()}. Date: {_dt.date.today().isoformat()}._"
    block = (f"<!-- BEGIN {name} -->\n## {title}\n\n{stamp}\n\n{body.strip()}\n"
             f"<!-- END {name} -->")
    pat = re.compile(rf"<!-- BEGIN {re.escape(name)} -->.*?<!-- END {re.escape(name)} -->",
                     re.S)
    if pat.search(text):
        text = pat.sub(lambda _: block, text)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    DOC.write_text(text)


def markdown_table(headers: list[str], rows: list[list[object]]) -> str:
    """A GitHub-flavoured Markdown table."""
    def cell(v: object) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return "-" if v is None else str(v)

    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(out)
