"""Every benchmark figure of the README and of docs/*.md, computed from docs/BENCHMARKS.md
(issue 24: one source).

One mechanism: a generated *block* is the text between two markers in a Markdown file,
rewritten from the cells of the tables that benchmark scripts wrote into
docs/BENCHMARKS.md; nothing in a block is typed by hand but the wording (and the thesis's
own published numbers, labelled as the thesis's). The blocks are

- the README's "Measured" table, between ``<!-- BEGIN headline -->`` and
  ``<!-- END headline -->`` (its rows: ``ROWS`` below);
- every ``<!-- BEGIN figures NAME -->`` ... ``<!-- END figures NAME -->`` in docs/*.md
  (their renderers: ``benchmarks/_doc_figures.py``, ``DOC_BLOCKS``), inline in a sentence
  or whole tables.

``python benchmarks/headline.py`` rewrites every block (rerun it after a benchmark);
tests/test_readme.py (the README's block) and tests/test_doc_figures.py (every block) fail
when a block differs from what docs/BENCHMARKS.md gives, when a doc holds a figures marker
no renderer knows, or when a renderer's block is missing.

Each renderer names the sections (``<!-- BEGIN name -->``) it reads; a section or column
that is missing raises, so a renamed column is a failing test, not a stale figure.
"""

from __future__ import annotations

import re
import statistics
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _cells import (  # noqa: E402  (re-exported: the tests read the cells through here)
    Row,
    anchor,
    g,
    num,
    pick,
    section,
    span,
    table_with,
    tables,
)

ROOT = Path(__file__).resolve().parent.parent
BENCHMARKS = ROOT / "docs" / "BENCHMARKS.md"
README = ROOT / "README.md"
BEGIN, END = "<!-- BEGIN headline -->", "<!-- END headline -->"


@dataclass(frozen=True)
class Headline:
    """One row of the README table: what, trajopt's figures (from ``sections``), thesis."""

    what: str
    sections: tuple[str, ...]
    figures: Callable[..., str]
    thesis: Callable[..., str] | str = "–"


def _soccer(s: str) -> str:
    rows = pick(tables(s)[0], mode="centralized")
    walls = [num(r["wall (s)"]) for r in rows]
    step = statistics.mean(num(r["step mean (ms)"]) for r in rows)
    col = sum(int(num(r["collisions"])) for r in rows)
    return f"{span(walls, unit=' s')}, {g(step, 2)} ms/step, {col} collisions"


def _soccer_thesis(s: str) -> str:
    rows = pick(tables(s)[0], mode="centralized")
    return span([num(r["thesis wall (s)"]) for r in rows], unit=" s")


def _soccer_nlp(s: str) -> str:
    rows = [r for r in table_with(s, "path gap %", "method")
            if r["problem"].startswith("soccer_") and r["method"] == "nlp"]
    if not rows:
        raise KeyError("no soccer nlp rows in the compare section")
    walls = [num(r["wall s"]) for r in rows]
    gaps = [-num(r["path gap %"]) for r in rows]
    reached = sum(r["status"] == "reached" for r in rows)
    return (f"{span(walls, 2, ' s')}, {span(gaps, 2, ' %')} shorter paths than relax, "
            f"{reached} of {len(rows)} reached")


def _scale(s: str) -> str:
    t = table_with(s, "wall s (median)", "reached %")
    rows = [pick(t, dim="2D", n=n, mode="centralized")[0] for n in ("100", "200")]
    walls = " / ".join(g(num(r["wall s (median)"]), 2) + " s" for r in rows)
    ok = all(num(r["reached %"]) == 100 for r in rows)
    col = sum(int(num(r["collided"])) for r in rows)
    return f"{walls}, {'all reached' if ok else 'not all reached'}, {col} collided"


def _table41(s: str) -> str:
    t = table_with(s, "approach", "t", "notes")
    r = pick(t, approach="trajopt relax (CURR, Clarabel)")[0]
    return f"{r['t']} ({r['notes'].split(';')[0]})"


def _table41_thesis(s: str) -> str:
    t = table_with(s, "approach", "t")
    return pick(t, approach="CURR (thesis, Matlab/Sedumi, Core 2 Duo)")[0]["t"]


def _sphere(s: str) -> str:
    t = table_with(s, "relax wall s (median)")
    r = pick(t, problem="sphere_formation_t2")[0]
    return f"{g(num(r['relax wall s (median)']), 2)} s, {r['relax status']}"


def _crowd_rows(s: str, method: str) -> tuple[list[Row], list[Row]]:
    t = table_with(s, "case", "N", "method", "path ratio", "makespan (s)")
    ours = [pick(t, case=c, N="100", method=method)[0] for c in ("antipodal 2d", "antipodal 3d")]
    orca = [pick(t, case=c, N="100", method="orca")[0] for c in ("antipodal 2d", "antipodal 3d")]
    return ours, orca


def _both(rows: list[Row], col: str, digits: int = 4, unit: str = "") -> str:
    return " / ".join(g(num(r[col]), digits) for r in rows) + unit


def _safety_rows(body: str, case: str, n: str) -> tuple[Row, Row]:
    t = table_with(body, "case", "N", "method", "safety radius r* + E", "path ratio")
    return (pick(t, case=case, N=n, method="crowd")[0], pick(t, case=case, N=n,
                                                             method="orca")[0])


def _kept(r: Row) -> str:
    return "kept" if r["safety radius r* + E"] == "kept" else r["safety radius r* + E"]


def _crowd(s2: str, s3: str) -> str:
    c2, o2 = _safety_rows(s2, "antipodal 2d", "100")
    c3, o3 = _safety_rows(s3, "antipodal 3d", "100")
    k2, q2 = _safety_rows(s2, "antipodal 2d", "1000")
    both = [c2, c3]
    orca = [o2, o3]
    return (f"path ratio {_both(both, 'path ratio')} (ORCA {_both(orca, 'path ratio')}), "
            f"makespan {_both(both, 'makespan (s)', 3, ' s')} "
            f"(ORCA {_both(orca, 'makespan (s)', 3, ' s')}), "
            f"wall {_both(both, 'wall (s)', 2, ' s')} (ORCA {_both(orca, 'wall (s)', 2, ' s')}); "
            f"r* + E {_kept(c2)} / {_kept(c3)} (ORCA: {_kept(o2)} / {_kept(o3)}); "
            f"at 1000 in 2D: {k2['status']}, ratio {g(num(k2['path ratio']), 4)}, "
            f"makespan {g(num(k2['makespan (s)']), 3)} s, wall {g(num(k2['wall (s)']), 3)} s "
            f"(ORCA {q2['status']}, {g(num(q2['path ratio']), 4)}, "
            f"{g(num(q2['makespan (s)']), 3)} s, {g(num(q2['wall (s)']), 3)} s)")


def _random_swaps(s2: str, s3: str) -> str:
    """Random swaps at 35 % fill, N = 100 and 1000, 2D / 3D, against ORCA."""
    parts = []
    for n in ("100", "1000"):
        c2, o2 = _safety_rows(s2, "random35 2d", n)
        c3, o3 = _safety_rows(s3, "random35 3d", n)
        ours, orca = [c2, c3], [o2, o3]
        span = _both(ours, "makespan (s)", 3, " s")
        o_span = _both(orca, "makespan (s)", 3, " s")
        parts.append(
            f"N = {n}: {c2['status']} / {c3['status']}, path ratio "
            f"{_both(ours, 'path ratio', 3)} (ORCA {_both(orca, 'path ratio', 3)}), makespan "
            f"{span} (ORCA {o_span}), "
            f"wall {_both(ours, 'wall (s)', 3, ' s')} (ORCA {_both(orca, 'wall (s)', 3, ' s')})")
    kept = all(_safety_rows(b, c, n)[0]["safety radius r* + E"] == "kept"
               for b, c in ((s2, "random35 2d"), (s3, "random35 3d")) for n in ("100", "1000"))
    return "; ".join(parts) + ("; r* + E kept in every case" if kept else
                               "; r* + E entered (see the sections)")


def _scp(s: str) -> str:
    ours, _ = _crowd_rows(s, "scp")
    col = sum(int(num(r["collisions"])) for r in ours)
    return (f"path ratio {_both(ours, 'path ratio')}, makespan "
            f"{_both(ours, 'makespan (s)', 3, ' s')}, wall {_both(ours, 'wall (s)', 3, ' s')}, "
            f"{col} collisions, statuses {' / '.join(r['status'] for r in ours)}")


def _airspace(s: str) -> str:
    t = table_with(s, "airspace", "method", "ms/step", "violations")
    parts, viol, reached, total = [], 0, 0, 0
    for n in ("100", "200"):
        rows = [r for r in t if r["airspace"].startswith(f"{n} (seed") and r["method"] == "relax"]
        if not rows:
            raise KeyError(f"no relax rows for {n} aircraft")
        parts.append(g(statistics.mean(num(r["ms/step"]) for r in rows), 2))
        viol += sum(int(num(r["violations"])) for r in rows)
        reached += sum(r["status"] == "reached" for r in rows)
        total += len(rows)
    return (f"{reached} of {total} reached, {' / '.join(parts)} ms per step, {viol} "
            "separation violations on the arcs")


def _teams(s: str) -> str:
    t = table_with(s, "keep-out (deg)", "method", "reached", "cone entered")
    rows = [pick(t, n=n, **{"keep-out_(deg)": k}, method="relax")[0]
            for n, k in (("6", "45"), ("10", "30"))]
    got = " / ".join(f"{int(num(r['reached']))} of {r['teams']}" for r in rows)
    cones = sum(int(num(r["cone entered"])) for r in rows)
    return f"{got} reached, {cones} entered a cone"


def _loss(s: str) -> str:
    t = table_with(s, "loss", "reached", "min clearance (mm)")
    ok = sum(int(r["reached"].split("/")[0]) for r in t)
    runs = sum(int(r["reached"].split("/")[1]) for r in t)
    col = sum(int(num(r["collisions"])) for r in t)
    clear = min(num(r["min clearance (mm)"]) for r in t)
    return f"{ok} of {runs} reached, {col} collisions, clearance ≥ {g(clear, 4)} mm"


def _room(s: str) -> str:
    held = table_with(s, "path/shortest median", "reached")
    one, four = (pick(held, problem=p)[0] for p in ("room_windows_1", "room_windows_4"))
    others = [r for r in table_with(s, "path / shortest", "method")
              if r["problem"].startswith("room_windows") and r["method"] != "relax"]
    ratios = [num(r["path / shortest"]) for r in others if r["status"] == "reached"]
    col = int(num(one["collisions"])) + int(num(four["collisions"]))
    return (f"{one['reached']} and {four['reached']} reached, {col} collisions, path "
            f"{one['path/shortest median']} / {four['path/shortest median']} × a lower bound "
            "of the shortest path through the windows (not `path_ratio`, which divides by "
            "the straight line through the walls); whole plan "
            f"{one['CPU median (s)']} / {four['CPU median (s)']} s CPU median; "
            f"{', '.join(sorted({r['method'] for r in others}))} reach it too "
            f"({span(ratios, 3)})")


def _assigned(s: str) -> str:
    t = table_with(s, "avoidance attempts", "assignment cost")
    plain = [r for r in t if not r["problem"].endswith("_assigned")]
    assigned = [r for r in t if r["problem"].endswith("_assigned")]
    p0 = span([num(r["path (m)"]) for r in plain], 2, " m")
    p1 = span([num(r["path (m)"]) for r in assigned], 2, " m")
    a0 = span([num(r["avoidance attempts"]) for r in plain], 3)
    a1 = span([num(r["avoidance attempts"]) for r in assigned], 3)
    return f"total path {p0} → {p1}, avoidance attempts {a0} → {a1}"


def _flown(s: str) -> str:
    t = table_with(s, "plan clearance vs r* + E (m)", "flights with contact")
    ours = [r for r in t if r["method"] != "orca" and r["plan clearance vs r* + E (m)"] != "-"]
    orca = [r for r in t if r["method"] == "orca" and r["flights with contact"] != "-"]
    entered = sum(num(r["plan clearance vs r* + E (m)"]) < -1e-6 for r in ours)
    flights = sum(int(r["flights with contact"].split("/")[1]) for r in ours)
    touched = sum(int(r["flights with contact"].split("/")[0]) for r in ours)
    o_entered = sum(num(r["plan clearance vs r* + E (m)"]) < -1e-6 for r in orca)
    o_touched = sum(int(r["flights with contact"].split("/")[0]) for r in orca)
    o_flights = sum(int(r["flights with contact"].split("/")[1]) for r in orca)
    methods = ", ".join(sorted({r["method"] for r in ours}))
    return (f"{methods}: {entered} of {len(ours)} plans enter r* + E, {touched} of {flights} "
            f"flights touch; ORCA at the same radius: {o_entered} of {len(orca)} plans enter "
            f"it, {o_touched} of {o_flights} flights touch")


ROWS: tuple[Headline, ...] = (
    Headline("11 soccer robots across the pitch, Q-CAC relaxation (centralized)",
             ("soccer",), _soccer, _soccer_thesis),
    Headline("the same problems as one Ipopt NLP (warm-started from relax)",
             ("compare",), _soccer_nlp),
    Headline("random teams of 100 / 200 vehicles (2D, relax; median over seeds)",
             ("scale",), _scale),
    Headline("spacecraft plume avoidance, Table 4.1 (exp. 4.5.4)", ("attitudes-table41",),
             _table41, _table41_thesis),
    Headline("ten vehicles on a sphere with all 45 pairwise cones (5.6.2)",
             ("sphere-formation",), _sphere),
    Headline("100-vehicle antipodal swap at 3 r* spacing, `crowd` keeping the safety radius "
             "r* + E = 0.12 m (2D / 3D; ORCA at the same radius in the same run)",
             ("crowds_safety_radius_2d", "crowds_safety_radius_3d"), _crowd),
    Headline("the same swaps, `scp` (horizon SCP warm-started from crowd)", ("crowds",), _scp),
    Headline("random swaps at 35 % fill of 1.5 r* discs (reporting seed 100), `crowd` keeping "
             "r* + E = 0.12 m (2D / 3D; ORCA at the same radius in the same run)",
             ("crowds_random_swaps_2d", "crowds_random_swaps_3d"), _random_swaps),
    Headline("swaps of 20 and 100 (antipodal and random, 2D / 3D) planned at r* + E = 0.12 m, "
             "retimed within E/4 and flown by the PID tracker with noise (3 seeds)",
             ("flown",), _flown),
    Headline("airspaces of 100 / 200 aircraft on the sphere, `relax` (filter)",
             ("airspace",), _airspace),
    Headline("random teams of 6 / 10 spacecraft, 45° / 30° plume keep-out, `relax`",
             ("attitude-teams",), _teams),
    Headline("the soccer problems over lossy links (0–90 % of messages lost, 20 seeds "
             "each), `relax`", ("network_loss",), _loss),
    Headline("fig. 3.28's room (two walls with 1 m windows), 1 / 4 vehicles, OMPL front end "
             "+ taut pass + `relax` (held-out seeds 200–209)", ("cluttered",), _room,
             "its planner could not cross it"),
    Headline("the soccer problems with interchangeable field players (goal assignment), "
             "`relax`", ("cluttered",), _assigned),
)


def render(text: str | None = None) -> str:
    """The README block (markers included) from a BENCHMARKS.md text (default: the file)."""
    text = BENCHMARKS.read_text() if text is None else text
    lines = [BEGIN, "<!-- generated by benchmarks/headline.py from docs/BENCHMARKS.md: "
             "edit the benchmarks, not this table -->",
             "| what | trajopt | thesis (Matlab, 2012) | source |", "|---|---|---|---|"]
    for h in ROWS:
        bodies = [section(text, name) for name in h.sections]
        thesis = h.thesis if isinstance(h.thesis, str) else h.thesis(*bodies)
        src = ", ".join(f"[{n}](docs/BENCHMARKS.md#{anchor(b)})"
                        for n, b in zip(h.sections, bodies, strict=True))
        lines.append(f"| {h.what} | {h.figures(*bodies)} | {thesis} | {src} |")
    lines.append(END)
    return "\n".join(lines)


def current(readme: str | None = None) -> str:
    """The block as it stands in README.md."""
    readme = README.read_text() if readme is None else readme
    i, j = readme.find(BEGIN), readme.find(END)
    if i < 0 or j < 0:
        raise KeyError(f"README.md has no {BEGIN} ... {END} block")
    return readme[i:j + len(END)]


@dataclass(frozen=True)
class Block:
    """One generated block: ``path`` (relative to the repository) holds ``begin`` +
    ``render(BENCHMARKS.md text)`` + ``end``."""

    path: str
    begin: str
    end: str
    render: Callable[[str], str]


def doc_markers(name: str) -> tuple[str, str]:
    """The markers of the docs block ``name``."""
    return f"<!-- BEGIN figures {name} -->", f"<!-- END figures {name} -->"


#: a figures marker in a doc: its name (one quoted in inline code, `<!-- ... -->`, is
#: text about the markers, not a marker)
DOC_MARKER = re.compile(r"(?<!`)<!-- (BEGIN|END) figures (\S+) -->")


def blocks() -> list[Block]:
    """Every generated block: the README's headline table, then the docs' blocks."""
    from _doc_figures import DOC_BLOCKS

    out = [Block("README.md", BEGIN, END, lambda text: render(text)[len(BEGIN):-len(END)])]
    for name, (path, fn) in DOC_BLOCKS.items():
        b, e = doc_markers(name)
        out.append(Block(path, b, e, fn))
    return out


def block_text(block: Block, doc: str) -> str:
    """What stands between ``block``'s markers in the text ``doc``; KeyError if the
    markers are missing or not once each."""
    if doc.count(block.begin) != 1 or doc.count(block.end) != 1:
        raise KeyError(f"{block.path} must hold {block.begin} ... {block.end} once")
    i, j = doc.index(block.begin) + len(block.begin), doc.index(block.end)
    if j < i:
        raise KeyError(f"{block.path}: {block.end} before {block.begin}")
    return doc[i:j]


def stale(text: str | None = None) -> list[str]:
    """The blocks whose file differs from what ``text`` (default: docs/BENCHMARKS.md)
    gives, and the figures markers of docs/*.md that no renderer knows: one line each
    (empty: every figure is the benchmarks')."""
    text = BENCHMARKS.read_text() if text is None else text
    out = []
    known = set()
    for b in blocks():
        known.add((b.path, b.begin))
        if block_text(b, (ROOT / b.path).read_text()) != b.render(text):
            out.append(f"{b.path}: {b.begin} differs from docs/BENCHMARKS.md")
    for doc in sorted((ROOT / "docs").glob("*.md")):
        rel = doc.relative_to(ROOT).as_posix()
        for m in DOC_MARKER.finditer(doc.read_text()):
            if m.group(1) == "BEGIN" and (rel, m.group(0)) not in known:
                out.append(f"{rel}: {m.group(0)} has no renderer in benchmarks/_doc_figures.py")
    return out


def main() -> int:
    text = BENCHMARKS.read_text()
    changed = []
    for b in blocks():
        path = ROOT / b.path
        doc = path.read_text()
        old = b.begin + block_text(b, doc) + b.end
        new = b.begin + b.render(text) + b.end
        if old != new:
            path.write_text(doc.replace(old, new, 1))
            changed.append(f"{b.path} ({b.begin})")
    print("rewritten from docs/BENCHMARKS.md: " + ", ".join(changed) if changed
          else "every generated block already matches docs/BENCHMARKS.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
