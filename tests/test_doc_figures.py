"""Issue 24.2, figures with one source: every benchmark figure in docs/*.md stands in a
generated block that benchmarks/headline.py renders from docs/BENCHMARKS.md, and these
tests fail when a doc and BENCHMARKS.md disagree (the README's headline table, the same
mechanism, is tests/test_readme.py's)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from test_readme import _headline

ROOT = Path(__file__).resolve().parent.parent


def test_every_doc_figure_block_is_the_benchmarks():
    h = _headline()
    assert h.stale() == [], "run `python benchmarks/headline.py`"


def test_every_renderer_has_its_block_and_every_block_its_renderer():
    h = _headline()
    names = {b.begin for b in h.blocks()}
    for doc in sorted((ROOT / "docs").glob("*.md")):
        text = doc.read_text()
        begins = [m.group(0) for m in h.DOC_MARKER.finditer(text) if m.group(1) == "BEGIN"]
        ends = [m.group(0) for m in h.DOC_MARKER.finditer(text) if m.group(1) == "END"]
        assert [b.replace("BEGIN", "END") for b in begins] == ends, doc.name
        assert set(begins) <= names, f"{doc.name}: a block no renderer writes"
    for b in h.blocks():
        h.block_text(b, (ROOT / b.path).read_text())  # raises if the markers are missing


def _row_line(text: str, section_name: str, *cells: str) -> str:
    """The first table line of a section that starts with ``cells``."""
    h = _headline()
    body = h.section(text, section_name)
    head = "| " + " | ".join(cells) + " |"
    line = next((x for x in body.splitlines() if x.startswith(head)), None)
    assert line, f"no row {head} in section {section_name}"
    return line


def _replace_cell(line: str, index: int, value: str) -> str:
    cells = line.split("|")
    cells[index + 1] = f" {value} "
    return "|".join(cells)


# (block, section it reads, the row's leading cells, cell index, new value, expected text)
CASES = [
    # the Ctrl-C latency of the first interrupted run, in docs/results.md
    ("interrupts", "interrupts", ("soccer_play_off", "nlp"), 4, "1.12 / 3.5",
     "3.5 s at worst"),
    # the reached count of the NLP's teams of 20, in docs/attitudes.md
    ("attitude-teams", "attitude-teams", ("20", "30", "nlp"), 4, "13 (26 %)", "13/50"),
    # one SCP crowd's path ratio, in docs/scp.md's table
    ("scp-measured", "crowds", ("antipodal 2d", "100", "scp"), 6, "1.777", "| 1.777 |"),
]


@pytest.mark.parametrize("name, section_name, lead, index, value, changed", CASES,
                         ids=[c[0] for c in CASES])
def test_a_doc_block_follows_its_cells(name, section_name, lead, index, value, changed):
    """A block reads the cells, not a copy: change one cell of its section and the block
    changes; remove the section and rendering is an error naming it."""
    h = _headline()
    from _doc_figures import DOC_BLOCKS

    text = h.BENCHMARKS.read_text()
    render = DOC_BLOCKS[name][1]
    line = _row_line(text, section_name, *lead)
    assert changed not in render(text)
    assert changed in render(text.replace(line, _replace_cell(line, index, value), 1))
    begin, end = f"<!-- BEGIN {section_name} -->", f"<!-- END {section_name} -->"
    cut = text[:text.index(begin)] + text[text.index(end) + len(end):]
    with pytest.raises(KeyError, match=section_name):
        render(cut)


def _cut(text: str, name: str) -> str:
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    return text[:text.index(begin)] + text[text.index(end) + len(end):]


def test_every_block_reads_the_sections_it_names():
    """Each block is rendered from BENCHMARKS.md: without any one of its sections it is an
    error naming that section (a block that typed its figures would render regardless)."""
    h = _headline()
    from _doc_figures import DOC_BLOCKS, DOC_SECTIONS

    text = h.BENCHMARKS.read_text()
    assert set(DOC_SECTIONS) == set(DOC_BLOCKS)
    for name, (_, render) in DOC_BLOCKS.items():
        assert DOC_SECTIONS[name], name
        for sec in DOC_SECTIONS[name]:
            with pytest.raises(KeyError, match=re.escape(sec)):
                render(_cut(text, sec))


# -- facts the docs read from the code and pyproject.toml ---------------------------------

def _toml_block_with(doc: str, table: str) -> str:
    """The fenced ```toml block of ``doc`` that holds ``[table]``."""
    text = (ROOT / "docs" / doc).read_text()
    for block in re.findall(r"```toml\n(.*?)```", text, re.S):
        if re.search(rf"^\[{re.escape(table)}\]", block, re.M):
            return block
    raise AssertionError(f"docs/{doc} has no toml block with [{table}]")


def test_the_documented_pid_table_shows_the_defaults(tmp_path):
    """docs/problem-format.md's tracking example says its [pid] values are the defaults:
    the file loads to the same gains and switches as the file without the table."""
    from trajopt.io.loader import load

    block = _toml_block_with("problem-format.md", "pid")
    with_pid = tmp_path / "with_pid.toml"
    with_pid.write_text(block)
    start = block.index("\n[pid]")
    end = block.index("\n[", start + 1)
    without = tmp_path / "without_pid.toml"
    without.write_text(block[:start] + block[end:])
    documented, default = load(with_pid).pid, load(without).pid
    for field in ("kp", "ki", "kd", "command_limit", "anti_windup", "derivative_filter",
                  "feedforward"):
        a, b = getattr(documented, field), getattr(default, field)
        assert np.array_equal(np.asarray(a), np.asarray(b)), (field, a, b)


def test_recordings_doc_names_the_pinned_rerun_sdk():
    import tomllib

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pin = next(d for d in deps if d.replace(" ", "").startswith("rerun-sdk"))
    text = (ROOT / "docs" / "recordings.md").read_text()
    assert f"`{pin.replace(' ', '')}`" in text, f"docs/recordings.md must quote {pin}"
