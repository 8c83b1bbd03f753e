"""Issue 28.3: a problem file's nesting is bounded before the TOML parser runs.

The pre-scan (trajopt/io/toml_depth.py) must count exactly what the parsed document
nests (trajopt.core.limits.nesting_depth) for every TOML text, whichever way the text
writes its tables (headers, arrays of tables, dotted keys, inline tables, arrays), never
less for any text the parser accepts, and refuse the files that made tomllib grow past
23 GB (dotted keys 100 000 deep) with exit 2 in a few MB.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trajopt.core import limits
from trajopt.core.errors import ProblemError
from trajopt.io.tables import read_toml
from trajopt.io.toml_depth import nesting_depth

ROOT = Path(__file__).resolve().parent.parent
#: address space of a ``check`` that must refuse a hostile file (tomllib needs > 23 GB)
CHECK_MEMORY_BYTES = 1_500_000_000
#: wall-clock bound of that ``check`` (start-up included), s
CHECK_TIMEOUT_S = 120
#: a level far beyond any document here, so the scan never stops early
NO_LIMIT = 10**9

#: Keys, some spelling one name several ways (a, "a", 'a', "\u0061"): TOML compares names.
KEYS = st.sampled_from(["a", "b", "x_1", "k-2", "3", '"q.uoted"', "'lit'", '""', '"a"', "'a'",
                        '"\\u0061"'])


def _scalar() -> st.SearchStrategy[str]:
    return st.sampled_from(["1", "1.5", "-0.0", "true", '"s [ { #"', "'l ] }'",
                            '"""m\n[[\n"""', "'''m\n{{'''", "1979-05-27T07:32:00Z", "inf",
                            '"esc \\" ["'])


@st.composite
def _inline(draw: st.DrawFn, depth: int) -> str:
    """An inline value: scalar, array or inline table, nested up to ``depth``."""
    kind = draw(st.sampled_from(["scalar", "array", "table"]) if depth else st.just("scalar"))
    if kind == "scalar":
        return draw(_scalar())
    if kind == "array":
        items = draw(st.lists(_inline(depth - 1), max_size=3))
        return "[" + ", ".join(items) + "]"
    keys = draw(st.lists(st.lists(KEYS, min_size=1, max_size=3), max_size=3,
                         unique_by=lambda p: p[0]))
    return "{" + ", ".join(".".join(p) + " = " + draw(_inline(depth - 1)) for p in keys) + "}"


@st.composite
def documents(draw: st.DrawFn) -> str:
    """TOML texts mixing headers, arrays of tables, dotted keys and inline values (some
    are not valid TOML: duplicate keys; the parser decides)."""
    lines = []
    for _ in range(draw(st.integers(1, 6))):
        form = draw(st.sampled_from(["key", "key", "header", "aot", "comment"]))
        path = ".".join(draw(st.lists(KEYS, min_size=1, max_size=4)))
        if form == "key":
            lines.append(f"{path} = {draw(_inline(3))}")
        elif form == "header":
            lines.append(f"[{path}]")
        elif form == "aot":
            lines.append(f"[[{path}]]")
        else:
            lines.append("# [[ { a.b.c")
    return "\n".join(lines) + "\n"


def _parsed_depth(text: str) -> int | None:
    try:
        return limits.nesting_depth(tomllib.loads(text))
    except (tomllib.TOMLDecodeError, RecursionError):
        return None


def test_bundled_files_count_exactly():
    files = sorted((ROOT / "problems").glob("*.toml")) + sorted((ROOT / "sweeps").glob("*.toml"))
    assert files
    for f in files:
        text = f.read_text(encoding="utf-8")
        assert nesting_depth(text, NO_LIMIT).depth == _parsed_depth(text), f


@pytest.mark.parametrize("text, depth", [
    ("a = 1", 1), ("a.b.c = 1", 3), ("[a.b]\nx = [1, [2]]", 5),
    ("[[a]]\n[a.b]\nc = {d = {e = 1}}", 6), ("[[a]]\n[[a]]\n[[a.b]]\nx = 1", 5),
    ('t = {a.b = {c = 1}}', 4), ('a = """x\n[[[[\n"""\nb = 1', 1), ("a = '''x'''''\nb = [[1]]", 3),
    ('a = "\\"[[["\nb = 2', 1), ("x = [ # c [[\n 1,\n [2, {a = 1}],\n]\n", 4),
    ('"a.b".c = 1', 2), ("['a'.b]\nc.d = 1", 4), ('a = """a\\\\"""\nb = [[1]]', 3),
    # an array of tables named bare, then quoted (or escaped): the same array
    ('[[a]]\n[["a".b]]\nx = 1', 5), ("[[a]]\n[['a'.b]]\nx = 1", 5),
    ('[["a"]]\n[a.b]\nc = {d = 1}', 5), ('[[a]]\n[["\\u0061".b]]\nx = 1', 5),
])
def test_known_depths(text, depth):
    assert _parsed_depth(text) == depth
    assert nesting_depth(text, NO_LIMIT).depth == depth


@settings(max_examples=300, deadline=None)
@given(documents())
def test_scan_counts_what_the_parser_builds(text):
    parsed = _parsed_depth(text)
    if parsed is not None:
        assert nesting_depth(text, NO_LIMIT).depth == parsed


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.sampled_from(list('ab.=[]{}"\'#,\n 1\\')), max_size=60))
def test_scan_never_counts_less_than_the_parser_on_any_text(text):
    got = nesting_depth(text, NO_LIMIT).depth  # never raises, whatever the text
    parsed = _parsed_depth(text)
    if parsed is not None:
        assert got >= parsed


@pytest.mark.parametrize("body", [
    "deep." + "a." * 100_000 + "a = 1\n",            # the 200 KB file of the issue
    "[" + "a." * 100_000 + "a]\n",                   # the same as a header
    "x = " + "[" * 100_000 + "]" * 100_000 + "\n",   # arrays
    "x = " + "{a = " * 100_000 + "1" + "}" * 100_000 + "\n",   # inline tables
    "x = {" + "a." * 100_000 + "a = 1}\n",           # dotted keys in an inline table
    "x = [" + "{a = [" * 20 + "1" + "]}" * 20 + "]\n",  # mixed, 42 levels
], ids=["dotted", "header", "arrays", "inline", "inline-dotted", "mixed"])
def test_deep_text_is_refused_before_parsing(tmp_path, body):
    assert nesting_depth(body, limits.MAX_DEPTH).depth > limits.MAX_DEPTH
    path = tmp_path / "deep.toml"
    path.write_text(body + (ROOT / "problems" / "head_on_2.toml").read_text())
    with pytest.raises(ProblemError, match="levels deep") as e:
        read_toml(path)
    assert str(e.value.file) == str(path) and "line 1" in str(e.value)


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (CHECK_MEMORY_BYTES, CHECK_MEMORY_BYTES))


def test_check_of_the_23_gb_file_ends_in_exit_2_within_a_small_memory_cap(tmp_path):
    path = tmp_path / "dotted.toml"
    text = (ROOT / "problems" / "head_on_2.toml").read_text()
    path.write_text(text.replace("[team]", "deep." + "a." * 100_000 + "a = 1\n[team]"))
    cp = subprocess.run([sys.executable, "-m", "trajopt", "check", str(path)],
                        capture_output=True, text=True, timeout=CHECK_TIMEOUT_S,
                        preexec_fn=_limit_memory, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert cp.returncode == 2, cp.stderr
    assert "field 'deep'" in cp.stderr and "levels deep" in cp.stderr and str(path) in cp.stderr


def test_unreadable_kinds_of_file_are_input_errors(tmp_path):
    base = (ROOT / "problems" / "head_on_2.toml").read_text()
    big_int = tmp_path / "bigint.toml"
    big_int.write_text(base + "\nextra = " + "1" * 5000 + "\n")  # int() refuses > 4300 digits
    with pytest.raises(ProblemError, match="cannot read") as e:
        read_toml(big_int)
    assert str(e.value.file) == str(big_int) and e.value.fix
    with pytest.raises(ProblemError, match="folder"):
        read_toml(tmp_path)
    if Path("/dev/zero").exists():  # a device is never read (it has no end)
        with pytest.raises(ProblemError, match="not a regular file"):
            read_toml(Path("/dev/zero"))


def test_file_size_is_capped_while_reading(tmp_path, monkeypatch):
    monkeypatch.setenv("TRAJOPT_MAX_FILE_MB", "0.001")  # 1000 bytes
    path = tmp_path / "big.toml"
    path.write_text("# " + "x" * 2000 + "\n")
    with pytest.raises(ProblemError, match="MB") as e:
        read_toml(path)
    assert "TRAJOPT_MAX_FILE_MB" in e.value.fix
    path.write_text("a = 1\n")
    assert read_toml(path) == {"a": 1}
