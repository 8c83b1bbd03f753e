"""Reading the tables of docs/BENCHMARKS.md: the cells every generated figure comes from.

Shared by the one figures generator, ``benchmarks/headline.py`` (the README's headline
table and the generated blocks of docs/*.md, ``benchmarks/_doc_figures.py``). A section or
column that is missing raises ``KeyError``, so a renamed column is a failing test, not a
stale figure.
"""

from __future__ import annotations

import re

Row = dict[str, str]


def section(text: str, name: str) -> str:
    """The body of section ``name`` of a BENCHMARKS.md text; raises KeyError if absent."""
    m = re.search(rf"<!-- BEGIN {re.escape(name)} -->(.*?)<!-- END {re.escape(name)} -->",
                  text, re.S)
    if not m:
        raise KeyError(f"docs/BENCHMARKS.md has no section '{name}': run its benchmark")
    return m.group(1)


def anchor(body: str) -> str:
    """The GitHub anchor of a section's ``## title`` line."""
    m = re.search(r"^## (.+)$", body, re.M)
    if not m:
        raise KeyError("section without a '## ' title")
    slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower())
    return slug.replace(" ", "-")


def tables(body: str) -> list[list[Row]]:
    """The Markdown tables of a section, each a list of rows keyed by the header cells."""
    out: list[list[Row]] = []
    block: list[str] = []
    for line in body.splitlines() + [""]:
        if line.startswith("|"):
            block.append(line)
            continue
        if len(block) >= 2:
            cells = [[c.strip() for c in r.strip().strip("|").split("|")] for r in block]
            head = cells[0]
            out.append([dict(zip(head, r, strict=False)) for r in cells[2:]])
        block = []
    return out


def table_with(body: str, *columns: str) -> list[Row]:
    """The first table of ``body`` that has every one of ``columns``."""
    for t in tables(body):
        if t and all(c in t[0] for c in columns):
            return t
    raise KeyError(f"no table with columns {columns}")


def pick(rows: list[Row], **match: str) -> list[Row]:
    """The rows whose cells equal ``match`` (column name: value; ``_`` stands for a space
    in a column name); raises when none does."""
    keys = {k.replace("_", " "): v for k, v in match.items()}
    got = [r for r in rows if all(r.get(k) == v for k, v in keys.items())]
    if not got:
        raise KeyError(f"no row with {keys}")
    return got


def num(cell: str) -> float:
    """The first number in a cell ("2.56 (worst 13.6)" -> 2.56, "50 (100 %)" -> 50)."""
    m = re.search(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", cell)
    if not m:
        raise ValueError(f"no number in cell {cell!r}")
    return float(m.group(0))


def g(v: float, digits: int = 3) -> str:
    """A figure with ``digits`` significant digits, no exponent for everyday sizes."""
    return f"{v:.{digits}g}"


def span(values: list[float], digits: int = 2, unit: str = "") -> str:
    """"a–b unit" over values (one value when they agree to the digits shown)."""
    lo, hi = g(min(values), digits), g(max(values), digits)
    return (lo if lo == hi else f"{lo}–{hi}") + unit
