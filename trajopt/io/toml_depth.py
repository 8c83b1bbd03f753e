"""A pre-scan of a TOML text that bounds its nesting before any parser sees it.

Python's ``tomllib`` holds the path of every dotted key: a 200 KB file of dotted keys
100 000 deep (``a.a.a. ... = 1``) grows it past 23 GB, and arrays or inline tables a few
hundred deep exhaust its recursion. :func:`nesting_depth` reads the text once, in linear
time and constant memory per level, and returns the depth of the deepest array or table
the document would build, counted as :func:`trajopt.core.limits.nesting_depth` counts the
parsed document (the document itself is level 1): a table header ``[a.b]`` is level 3,
``[[a.b]]`` level 4 (the array and its element), a dotted key ``x.y.z = 1`` in it adds
two levels, and every ``[`` or ``{`` of a value one more. It stops as soon as the depth
passes ``limit``, so a hostile file costs no more than the bytes it has up to there.

The scan knows TOML's lexical rules (comments, the four kinds of strings and their
escapes, bare and quoted keys, headers, inline tables and arrays); where a text is not
TOML it keeps counting brackets and dotted runs conservatively (it may then report more
depth than a parser would reach, never less) and leaves the syntax error to the parser.
"""

from __future__ import annotations

import re
from typing import NamedTuple

#: Characters of a bare key (TOML 1.0).
_BARE = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-")
#: Characters of a key shown in :attr:`Depth.key`.
_KEY_SHOWN = 40
#: A bare key.
_BARE_RUN = re.compile(r"[A-Za-z0-9_-]+")
#: A run of value characters that open, close or separate nothing (numbers, dates, ...).
_PLAIN = re.compile(r"[^\[\]{}\"'#,\n]+")
#: The same inside an array, where commas and newlines separate values of one level, with
#: the one-line strings that hold no escape (not the opening of a multi-line string).
_IN_ARRAY = re.compile(r"""(?:[^\[\]{}"'#]+|"(?!"")[^"\\\n]*"|'(?!'')[^'\n]*')+""")
#: Lines ``key = value`` of a bare key and a plain value (no bracket, string or comment):
#: no level beyond their table's, read at once.
_SIMPLE_LINES = re.compile(r"(?:[ \t]*[A-Za-z0-9_-]+[ \t]*=[^\[\]{}\"'#\n]*\n)+")
#: The tokens the crude bound counts: brackets and dotted runs of words.
_CRUDE = re.compile(r"[\[\]{}]|[\w\"'-]+(?:[ \t]*\.[ \t]*[\w\"'-]+)*")
#: Whitespace inside a line, and blank space across lines.
_SPACE_RUN = re.compile(r"[ \t\r]*")
_BLANK_RUN = re.compile(r"[ \t\r\n]*")


class Depth(NamedTuple):
    """What :func:`nesting_depth` found: the deepest level and where it starts."""

    depth: int  #: deepest level (1: a document of scalars only)
    line: int  #: 1-based line of the deepest level's opening (or where the scan passed ``limit``)
    key: str | None = None  #: the top-level key (or header's first key) it is under


class _Scan:
    """The scanner's state over one text (see the module docstring)."""

    def __init__(self, text: str, limit: int) -> None:
        self.s, self.n, self.i, self.limit = text, len(text), 0, limit
        self.line = 1
        self.best = Depth(1, 1)
        self.top: str | None = None  # first key of the current header or top-level key
        self.aot: set[tuple[str, ...]] = set()  # headers [[...]] seen (their raw keys)

    # -- plumbing ---------------------------------------------------------------------
    def seen(self, depth: int) -> bool:
        """Record ``depth`` at the current line; True when it passes the limit."""
        if depth > self.best.depth:
            key = self.top if self.top is None or len(self.top) <= _KEY_SHOWN else (
                self.top[:_KEY_SHOWN] + "...")
            self.best = Depth(depth, self.line, key)
        return depth > self.limit

    def peek(self, k: int = 0) -> str:
        j = self.i + k
        return self.s[j] if j < self.n else ""

    def skip_space(self) -> None:
        self.i = _SPACE_RUN.match(self.s, self.i).end()

    def skip_comment(self) -> None:
        k = self.s.find("\n", self.i)
        self.i = self.n if k < 0 else k

    def string(self) -> bool:
        """Skip the string starting at ``i`` (a quote); False when it is not closed."""
        s, q = self.s, self.s[self.i]
        if s.startswith(q * 3, self.i):  # multi-line: may hold newlines
            j = self.i + 3
            while True:
                k = s.find(q * 3, j)
                if k < 0:
                    return False
                if q == '"' and _escaped(s, k, j):
                    j = k + 1
                    continue
                end = k + 3
                while end < self.n and s[end] == q:  # """a"""" holds a": the last 3 close
                    end += 1
                self.line += s.count("\n", self.i, end)
                self.i = end
                return True
        j = self.i + 1
        while True:  # one line: an escaped quote (basic strings) does not close it
            k = s.find(q, j)
            if k < 0 or s.find("\n", j, k) >= 0:
                return False
            if q == '"' and _escaped(s, k, self.i + 1):
                j = k + 1
                continue
            self.i = k + 1
            return True

    def key(self) -> list[str] | None:
        """A dotted key at ``i``: its raw parts, or None when there is none."""
        parts: list[str] = []
        while True:
            self.skip_space()
            start = self.i
            c = self.peek()
            if c in ('"', "'"):
                if not self.string():
                    return None
            elif c and c in _BARE:
                self.i = _BARE_RUN.match(self.s, self.i).end()
            else:
                return None
            parts.append(self.s[start:self.i])
            if len(parts) > self.limit:  # deep enough to refuse: stop reading it
                return parts
            self.skip_space()
            if self.peek() != ".":
                return parts
            self.i += 1

    # -- the scan ---------------------------------------------------------------------
    def run(self) -> Depth:
        base = 1  # level of the table the current header opened
        while self.i < self.n:
            end = _BLANK_RUN.match(self.s, self.i).end()  # blank lines at once
            self.line += self.s.count("\n", self.i, end)
            self.i = end
            simple = _SIMPLE_LINES.match(self.s, self.i)
            if simple:
                self.line += self.s.count("\n", self.i, simple.end())
                self.i = simple.end()
                continue
            c = self.peek()
            if c == "#":
                self.skip_comment()
            elif c == "[":
                b = self.header()
                if b is None:
                    return self.crude(base)
                base = b
                if self.seen(base):
                    return self.best
            elif not c:
                break
            else:
                parts = self.key()
                if parts is None:
                    return self.crude(base)
                if base == 1:
                    self.top = parts[0]
                if self.seen(base + len(parts) - 1):
                    return self.best
                self.skip_space()
                if self.peek() != "=":
                    return self.crude(base)
                self.i += 1
                if not self.value(base + len(parts) - 1):
                    return self.crude(base)
                if self.best.depth > self.limit:
                    return self.best
        return self.best

    def header(self) -> int | None:
        """A ``[table]`` or ``[[array]]`` header at ``i``: the level of its table."""
        aot = self.peek(1) == "["
        self.i += 2 if aot else 1
        parts = self.key()
        if parts is None:
            return None
        self.top = parts[0]
        if len(parts) > self.limit:
            return len(parts) + 1
        self.skip_space()
        close = "]]" if aot else "]"
        if not self.s.startswith(close, self.i):
            return None
        self.i += len(close)
        # each key of the path that names an array of tables adds its element's level
        # (keys compared by name: [[a]] and ["a".b] or ['a'.b] share the array a)
        names = tuple(_key_name(k) for k in parts)
        through = sum(names[:k] in self.aot for k in range(1, len(names)))
        if aot:
            self.aot.add(names)
        return 1 + len(parts) + through + aot

    def value(self, level: int) -> bool:
        """The value after ``=`` (the key's table at ``level``), up to its line's end;
        False where the text is not TOML."""
        stack: list[tuple[str, int]] = []  # open "[" / "{" and their levels
        ctx = level  # level of the container the next value goes into
        expect_key = False
        while self.i < self.n:
            self.skip_space()
            c = self.peek()
            if not c:
                break
            if expect_key:  # inside { }, after "{" or ","
                expect_key = False
                if c == "}":
                    continue
                parts = self.key()
                if parts is None:
                    return False
                ctx = stack[-1][1] + len(parts) - 1
                if self.seen(ctx):
                    return True
                self.skip_space()
                if self.peek() != "=":
                    return False
                self.i += 1
                continue
            if stack and stack[-1][0] == "[":  # values, commas, simple strings of an array
                m = _IN_ARRAY.match(self.s, self.i)
                if m:
                    self.line += self.s.count("\n", self.i, m.end())
                    self.i = m.end()
                    continue
            if c == "\n":
                self.i += 1
                self.line += 1
                if not stack:
                    return True
            elif c == "#":
                self.skip_comment()
            elif c in ('"', "'"):
                if not self.string():
                    return False
            elif c in "[{":
                self.i += 1
                ctx += 1
                stack.append((c, ctx))
                if self.seen(ctx):
                    return True
                expect_key = c == "{"
            elif c in "]}":
                self.i += 1
                if not stack or stack[-1][0] != ("[" if c == "]" else "{"):
                    return False
                stack.pop()
                ctx = stack[-1][1] if stack else level
            elif c == ",":
                self.i += 1
                if not stack:
                    return False
                kind, ctx = stack[-1]
                expect_key = kind == "{"
            else:  # a number, boolean or date: no nesting
                self.i = _PLAIN.match(self.s, self.i).end()
        return not stack

    def crude(self, base: int) -> Depth:
        """Where the text is not TOML: a bound from the rest, counting every bracket and
        every run of dot-separated words (strings and comments are not skipped)."""
        depth, start, line = base, self.i, self.line
        for m in _CRUDE.finditer(self.s, self.i):
            tok = m.group()
            if tok in "]}":
                depth = max(base, depth - 1)
                continue
            here = depth + 1 if tok in "[{" else depth + tok.count(".")
            if here > self.best.depth:  # the line only where a new deepest level opens
                self.line = line + self.s.count("\n", start, m.start())
            if tok in "[{":
                depth += 1
            if self.seen(here):
                break
        return self.best


def _key_name(raw: str) -> str:
    """The name a raw key part spells: a bare key as it is, a quoted one decoded (escapes
    included) by the TOML parser itself (a short string; a part it cannot read is
    compared raw, and the parser reports the file's error later)."""
    if raw[:1] not in ('"', "'"):
        return raw
    import tomllib

    try:
        return str(tomllib.loads(f"k = {raw}")["k"])
    except (tomllib.TOMLDecodeError, KeyError):
        return raw


def _escaped(s: str, k: int, start: int) -> bool:
    """True when the quote at ``s[k]`` is escaped by an odd run of backslashes."""
    j, count = k - 1, 0
    while j >= start and s[j] == "\\":
        count += 1
        j -= 1
    return count % 2 == 1


def nesting_depth(text: str, limit: int) -> Depth:
    """The nesting depth of the TOML ``text`` (see the module docstring), read without a
    parser; the scan stops once the depth passes ``limit``.

    Parameters
    ----------
    text
        The file's text.
    limit
        The deepest level the caller accepts (:data:`trajopt.core.limits.MAX_DEPTH`).

    Returns
    -------
    Depth
        The deepest level seen (at least 1) and the line where it opens; a depth above
        ``limit`` means the text nests deeper than that.
    """
    return _Scan(text, limit).run()
