"""The README starts with the two set-up commands, and CI runs the second verbatim."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```bash\n(.*?)```", text, re.S)
    assert block, "README has no bash block"
    assert text.index(block.group(0)) < text.index("## "), "the commands must come first"
    return [line for line in block.group(1).splitlines() if line.strip()]


def test_readme_opens_with_two_commands():
    cmds = _readme_commands()
    assert len(cmds) == 2
    assert cmds[0].startswith("pip install") and "trajopt solve" in cmds[0]
    assert cmds[1].startswith("pip install") and "pytest" in cmds[1]


def test_ci_runs_the_readme_test_command_verbatim():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert _readme_commands()[1] in ci


def test_readme_main_command_names_a_bundled_problem():
    from trajopt.io.bundled import bundled_problems

    name = _readme_commands()[0].split("trajopt solve", 1)[1].split()[0]
    assert name in bundled_problems()


def _headline():
    """benchmarks/headline.py, loaded by path (benchmarks/ is not a package)."""
    import importlib.util
    import sys

    if "trajopt_bench_headline" in sys.modules:
        return sys.modules["trajopt_bench_headline"]
    spec = importlib.util.spec_from_file_location("trajopt_bench_headline",
                                                  ROOT / "benchmarks" / "headline.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_readme_figures_are_the_benchmarks():
    """Issue 24: every figure of the README's headline table is computed from
    docs/BENCHMARKS.md; a benchmark rerun without `python benchmarks/headline.py` fails."""
    h = _headline()
    assert h.current() == h.render(), (
        "README.md's headline table differs from docs/BENCHMARKS.md: run "
        "`python benchmarks/headline.py`")


def test_headline_reads_the_benchmark_tables():
    """The generator reads the cells, not a cached copy: a changed figure in a benchmark
    section changes the README block, and a missing section is an error."""
    import pytest

    h = _headline()
    text = h.BENCHMARKS.read_text()
    row = next(r for r in h.tables(h.section(text, "soccer"))[0] if r["mode"] == "centralized")
    old = f"| {row['collisions']} | {row['min clearance (mm)']} |"
    assert old in text
    changed = text.replace(old, f"| 7 | {row['min clearance (mm)']} |", 1)
    assert "7 collisions" in h.render(changed) and "7 collisions" not in h.render(text)
    start = text.index("<!-- BEGIN soccer -->")
    with pytest.raises(KeyError, match="soccer"):
        h.render(text[:start] + text[text.index("<!-- END soccer -->") + 20:])


def test_readme_python_example_runs(tmp_path, monkeypatch, capsys):
    """The README's "From Python" block runs as written (in a scratch folder: it saves a
    result) and prints what it says it prints."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert blocks, "README has no python block"
    monkeypatch.chdir(tmp_path)
    exec(compile(blocks[0], "README.md", "exec"), {"__name__": "readme"})
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[0] == "reached"  # rendezvous_10, its default method
    assert (tmp_path / "runs" / "rendezvous_10" / "summary.json").exists()
    assert out[-1].split()[0] == "reached"  # the tracked flight (seeded noise: deterministic)
