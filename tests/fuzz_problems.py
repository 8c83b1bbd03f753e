"""A seeded generator of malformed and adversarial problem files (issues 11 and 28), and a
runner that drives ``trajopt`` on them under a time and memory cap.

Each file is a mutation of a bundled problem: a leaf replaced by a value of the wrong
type, NaN, an infinity, a huge or tiny number, an integer too large for a float or a
string with a unit (``"1e999 km"``); a key removed, added or written twice; an entry of
an array of tables duplicated; a table swapped with another or turned into an array; the
``units`` table changed; a vector made huge; a method option (of any method of the
family) set out of its range; the default method renamed; the file's bytes truncated,
cut into or made non-UTF-8; arrays, inline tables, dotted keys or table headers nested
thousands deep; a big file; a big team (a generator's ``n`` or a copied agents list).
:func:`mutants` yields ``(label, bytes)`` reproducibly from a seed, so a failing case is
rerun by its label alone.

:class:`CappedRunner` runs ``trajopt check|solve|compare`` on a file in a child process
forked from a clean server (a fresh interpreter that imports trajopt once, so a run
costs no interpreter start-up) under ``RLIMIT_AS`` and a timeout, and
:func:`judge_run` sorts the outcome: a proper end (exit 0, 1 or 2), an internal error
(exit 3 or a traceback), a hang (no end within the timeout), an over-limit run (out of
memory under the cap), a lost file (the input, a file beside the output, or a user's
file in an ``--out`` folder gone) or a non-finite ``reached`` (a result judged reached
whose trajectory holds NaN or inf).

Used by tests/test_fuzz_inputs.py and benchmarks/fuzz.py; run ``python
tests/fuzz_problems.py N SEED`` to write N files to ./fuzz-out for a look by hand.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import os
import random
import resource
import shutil
import subprocess
import sys
import time
import tomllib
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
PROBLEMS = ROOT / "problems"

#: values a numeric field or option is set to
NUMBERS: tuple[Any, ...] = (
    0, -1, 1, 2, -0.0, 0.5, 1e-12, 1e-300, 5e-324, -1e-12, 1e12, 1e308, -1e308, 1.7e308,
    math.nan, math.inf, -math.inf, 10**6, 10**9, 10**18, 2**63, -(2**63), 10**400,
    -(10**400), 3, 1000000, 0.999999, 1.000001, 100, 360, 720, -360,
)
#: numbers written as strings with a unit (some overflow once converted)
UNIT_STRINGS = ("5 nmi", "35000 ft", "1e999 km", "1e300 nmi", "-3 ft", "0 m", "nan km",
                "inf m", "1e-300 mm", "2e9 km", "10 parsec", "10km", " 7 cm ")
#: the ``units`` a mutant may choose (known and unknown)
UNIT_CHOICES = {"length": ["m", "mm", "km", "nmi", "ft", "cm", "parsec", ""],
                "angle": ["deg", "rad", "grad"], "time": ["s", "ms", "min", "h"]}
#: values of another type
OTHERS: tuple[Any, ...] = (
    "", "bogus", "nan", "1e308", "\u00e9\u00e8\U0001f680", "1e999 ft", "5 nmi", "x" * 1000,
    True, False, [], [1],
    [math.nan], [1, "a"], [[1, 2], [3]], {}, {"a": 1}, [{}], [[[]]],
)


def _toml_key(k: str) -> str:
    if k and all(c.isalnum() or c in "_-" for c in k):
        return k
    return json.dumps(k, ensure_ascii=False)


def toml_value(v: Any) -> str:
    """``v`` as an inline TOML value (tables inline, so any nesting stays one line)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(e) for e in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {toml_value(e)}" for k, e in v.items()) + "}"
    raise TypeError(type(v))


def dumps(doc: dict[str, Any]) -> str:
    """A TOML document: every top-level key as ``key = <inline value>``."""
    return "".join(f"{_toml_key(k)} = {toml_value(v)}\n" for k, v in doc.items())


def _leaves(node: Any, path: tuple = ()) -> list[tuple]:
    """Paths (tuples of keys and indices) of every value below ``node``."""
    out = [path] if path else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _leaves(v, path + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node[:8]):
            out += _leaves(v, path + (i,))
    return out


def _set(doc: Any, path: tuple, value: Any) -> None:
    for k in path[:-1]:
        doc = doc[k]
    doc[path[-1]] = value


def _delete(doc: Any, path: tuple) -> None:
    for k in path[:-1]:
        doc = doc[k]
    del doc[path[-1]]


def _get(doc: Any, path: tuple) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def _method_options() -> dict[str, dict[str, dict[str, Any]]]:
    """Every family's methods and their option defaults, from the registry."""
    from trajopt.families import names
    from trajopt.planners import methods

    return {f: {m.name: dict(m.defaults) for m in methods(f)} for f in names()}


def _option_value(rng: random.Random, default: Any) -> Any:
    if isinstance(default, bool) or rng.random() < 0.15:
        return rng.choice(OTHERS + NUMBERS)
    if isinstance(default, int | float):
        v = rng.choice(NUMBERS)
        if rng.random() < 0.3 and isinstance(default, int | float) and default:
            v = type(default)(default * rng.choice([-1, 0, 10, 1000, 1e6]))
        return v
    if isinstance(default, str):
        return rng.choice(["bogus", "", default.upper(), default + " ", "auto", "on", "off",
                           "ipopt", "scp", "soc", "lmi", "psd", "osqp", "scs", "superscs",
                           "clarabel", "decentralized", "slerp", "relax"])
    return rng.choice(OTHERS + NUMBERS)


class Mutator:
    """The mutation operators over the bundled problems."""

    def __init__(self, seed: int, options_only: bool = False) -> None:
        self.rng = random.Random(seed)
        self.options_only = options_only
        self.sources, self.docs = {}, {}
        for p in sorted(PROBLEMS.glob("*.toml")):
            raw = p.read_bytes()
            try:  # a problem being written in the working tree is no seed
                self.docs[p.stem] = tomllib.loads(raw.decode())
            except (UnicodeDecodeError, tomllib.TOMLDecodeError):
                continue
            self.sources[p.stem] = raw
        self.options = _method_options()

    # -- data mutations (the document is valid TOML) ------------------------------------
    def leaf(self, doc: dict) -> str:
        path = self.rng.choice(_leaves(doc))
        old = _get(doc, path)
        if isinstance(old, int | float) and not isinstance(old, bool):
            new = self.rng.choice(NUMBERS)
        else:
            new = self.rng.choice(NUMBERS + OTHERS)
        if isinstance(old, list) and old and self.rng.random() < 0.5:
            i = self.rng.randrange(len(old))  # an entry of a vector
            path, new = path + (i,), self.rng.choice(NUMBERS + OTHERS)
        _set(doc, path, new)
        return f"leaf {path}={new!r:.40}"

    def delete(self, doc: dict) -> str:
        path = self.rng.choice(_leaves(doc))
        _delete(doc, path)
        return f"delete {path}"

    def add_key(self, doc: dict) -> str:
        tables = [p for p in _leaves(doc) if isinstance(_get(doc, p), dict)] + [()]
        path = self.rng.choice(tables)
        key = self.rng.choice(["bogus", "radiuss", "max_steps", "n", "default", "seed", ""])
        _get(doc, path)[key] = self.rng.choice(NUMBERS + OTHERS)
        return f"add {path + (key,)}"

    def option(self, doc: dict) -> str:
        fam = doc.get("family")
        methods = self.options.get(fam) if isinstance(fam, str) else None
        if not methods:
            return self.leaf(doc)
        name = self.rng.choice(sorted(methods))
        table = doc.setdefault("method", {})
        if not isinstance(table, dict):
            return "option (method not a table)"
        sub = table.setdefault(name, {})
        for _ in range(self.rng.choice([1, 1, 1, 2, 3])):
            if methods[name] and self.rng.random() < 0.95:
                key = self.rng.choice(sorted(methods[name]))
                sub[key] = _option_value(self.rng, methods[name][key])
            else:
                sub["bogus_option"] = 1
        if self.rng.random() < 0.5:
            table["default"] = name
        return f"option method.{name}={sub!r:.80}"

    def default_method(self, doc: dict) -> str:
        table = doc.setdefault("method", {})
        if not isinstance(table, dict):
            return "method.default (method not a table)"
        table["default"] = self.rng.choice(["bogus", "", "RELAX", "nlp", "scp", "crowd",
                                            "consensus", 1, [], {}])
        return f"method.default={table['default']!r}"

    def generator(self, doc: dict) -> str:
        """A generator's team size (or any of its parameters) at an extreme."""
        gen = doc.get("generate")
        if not isinstance(gen, dict):
            return self.leaf(doc)
        key = self.rng.choice(["n"] * 3 + sorted(gen))
        gen[key] = self.rng.choice([0, 1, 2, 3000, 10**4, 10**6, 10**9, 10**30, -5, 1.5,
                                    math.nan, 1e308, 1e-300, "100"])
        return f"generate.{key}={gen[key]!r}"

    def consensus(self, doc: dict) -> str:
        """The step budget, time step or another [consensus]/[sim] number at an extreme."""
        for table in ("consensus", "sim", "team", "sphere"):
            if isinstance(doc.get(table), dict):
                break
        else:
            return self.leaf(doc)
        t = doc[table]
        key = self.rng.choice(["max_steps", "dt", "max_step", "gain", "goal_tolerance",
                               "radius", "separation", "safety"])
        t[key] = self.rng.choice([10**6, 10**9, 10**12, 1e-12, 1e-300, 1e12, 1e308, 0.5, 1,
                                  100, 360])
        return f"{table}.{key}={t[key]!r}"

    def big_team(self, doc: dict) -> str:
        """The agents (spacecraft) list copied to thousands, with shifted starts."""
        for key in ("agents", "spacecraft"):
            if isinstance(doc.get(key), list) and doc[key]:
                break
        else:
            return self.generator(doc)
        n = self.rng.choice([200, 1000, 3000, 20000])
        base = doc[key]
        team = []
        for i in range(n):
            a = copy.deepcopy(base[i % len(base)])
            a["name"] = f"a{i}"
            if isinstance(a.get("start"), list):
                a["start"] = [float(x) + 1e-3 * (i // len(base)) if isinstance(x, int | float)
                              else x for x in a["start"]]
            team.append(a)
        doc[key] = team
        return f"big_team {key} x{n}"

    def unit_string(self, doc: dict) -> str:
        """A number written as a string with a unit, some of them overflowing once
        converted (``"1e999 km"`` is inf metres)."""
        paths = [p for p in _leaves(doc) if isinstance(_get(doc, p), int | float)
                 and not isinstance(_get(doc, p), bool)]
        if not paths:
            return self.leaf(doc)
        path = self.rng.choice(paths)
        value = self.rng.choice(UNIT_STRINGS)
        _set(doc, path, value)
        return f"unit_string {path}={value!r}"

    def units(self, doc: dict) -> str:
        """The file's ``units`` table set to other (or unknown) units."""
        doc["units"] = {k: self.rng.choice(v) for k, v in UNIT_CHOICES.items()
                        if self.rng.random() < 0.7}
        return f"units={doc['units']!r}"

    def duplicate(self, doc: dict) -> str:
        """An entry of an array of tables written twice (two agents of one name, or at
        one start)."""
        lists = [p for p in _leaves(doc) if isinstance(_get(doc, p), list) and _get(doc, p)
                 and all(isinstance(e, dict) for e in _get(doc, p))]
        if not lists:
            return self.leaf(doc)
        path = self.rng.choice(lists)
        entries = _get(doc, path)
        entries.append(copy.deepcopy(self.rng.choice(entries)))
        return f"duplicate {path}"

    def wrong_table(self, doc: dict) -> str:
        """A table given another table's contents, a table turned into an array of
        tables (or an array of tables into one table), or a table into a scalar."""
        tables = [k for k, v in doc.items() if isinstance(v, dict)]
        arrays = [k for k, v in doc.items() if isinstance(v, list) and v
                  and all(isinstance(e, dict) for e in v)]
        kind = self.rng.choice(["swap", "to_array", "to_table", "to_scalar"])
        if kind == "swap" and len(tables) >= 2:
            a, b = self.rng.sample(tables, 2)
            doc[a], doc[b] = doc[b], doc[a]
            return f"wrong_table swap {a}<->{b}"
        if kind == "to_array" and tables:
            k = self.rng.choice(tables)
            doc[k] = [doc[k]]
            return f"wrong_table [[{k}]]"
        if kind == "to_table" and arrays:
            k = self.rng.choice(arrays)
            doc[k] = doc[k][0]
            return f"wrong_table [{k}]"
        if tables or arrays:
            k = self.rng.choice(tables + arrays)
            doc[k] = self.rng.choice([1, "x", True, 1.5])
            return f"wrong_table {k}={doc[k]!r}"
        return self.leaf(doc)

    def huge_array(self, doc: dict) -> str:
        """A vector (or matrix) replaced by one of 10^4 - 10^5 numbers."""
        paths = [p for p in _leaves(doc) if isinstance(_get(doc, p), list)]
        if not paths:
            return self.leaf(doc)
        path = self.rng.choice(paths)
        n = self.rng.choice([10**4, 10**5])
        if self.rng.random() < 0.5:
            value: list = [self.rng.random() for _ in range(n)]
        else:
            value = [[0.0, 0.0] for _ in range(n // 2)]
        _set(doc, path, value)
        return f"huge_array {path} x{n}"

    def data(self, doc: dict) -> str:
        ops = [self.leaf] * 4 + [self.option] * 6 + [
            self.delete, self.add_key, self.default_method, self.generator, self.consensus,
            self.consensus, self.unit_string, self.units, self.duplicate, self.wrong_table]
        return self.rng.choice(ops)(doc)

    # -- byte mutations (the file may not be TOML, or not text) -------------------------
    def bytes_(self, raw: bytes) -> tuple[str, bytes]:
        rng = self.rng
        kind = rng.choice(["truncate", "splice", "latin1", "bom", "nul", "flip", "crlf"])
        if kind == "truncate":
            return kind, raw[: rng.randrange(len(raw))]
        if kind == "splice":
            i = rng.randrange(len(raw))
            junk = rng.choice([b"[[", b"]]", b"=", b'"', b"'''", b"\\u", b"{", b"\n[method]\n",
                               b"\n[[agents]]\n", b"inf", b"1e99999", b"0x", b"\t", b"#"])
            return kind, raw[:i] + junk + raw[i:]
        if kind == "latin1":
            i = rng.randrange(len(raw))
            return kind, raw[:i] + bytes([rng.randrange(0x80, 0x100)]) + raw[i:]
        if kind == "bom":
            return kind, b"\xef\xbb\xbf" + raw
        if kind == "nul":
            return kind, raw.replace(b"\n", b"\n\x00", 1)
        if kind == "flip":
            b = bytearray(raw)
            for _ in range(rng.randrange(1, 4)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            return kind, bytes(b)
        return kind, raw.replace(b"\n", b"\r\n")

    def nesting(self) -> tuple[str, bytes]:
        """Arrays, inline tables, dotted keys or a table header nested ``depth`` deep
        (dotted keys 100 000 deep made tomllib grow past 23 GB)."""
        depth = self.rng.choice([20, 50, 500, 1000, 5000, 100000])
        base = self.sources[self.rng.choice(sorted(self.sources))]
        kind = self.rng.choice(["array", "inline", "dotted", "header"])
        if kind == "array":
            text = b"deep = " + b"[" * depth + b"1" + b"]" * depth + b"\n"
        elif kind == "inline":
            text = b"deep = " + b"{a = " * depth + b"1" + b"}" * depth + b"\n"
        elif kind == "dotted":
            text = b"deep." + b"a." * depth + b"a = 1\n"
        else:
            return f"nesting header {depth}", base + b"\n[deep." + b"a." * depth + b"a]\n"
        return f"nesting {kind} {depth}", text + base

    def duplicate_key(self, raw: bytes) -> tuple[str, bytes]:
        """A line of ``key = value`` written twice (TOML forbids it)."""
        lines = raw.split(b"\n")
        keyed = [i for i, ln in enumerate(lines) if b"=" in ln and not ln.startswith(b"#")]
        if not keyed:
            return "duplicate_key (none)", raw
        i = self.rng.choice(keyed)
        return "duplicate_key", b"\n".join(lines[:i + 1] + [lines[i]] + lines[i + 1:])

    def big_file(self) -> tuple[str, bytes]:
        base = self.sources[self.rng.choice(sorted(self.sources))]
        size = self.rng.choice([10**6, 5 * 10**6, 60 * 10**6])
        kind = self.rng.choice(["comment", "string", "array"])
        if kind == "comment":
            pad = b"#" + b"x" * size + b"\n"
        elif kind == "string":
            pad = b'padding = "' + b"x" * size + b'"\n'
        else:
            pad = b"padding = [" + b"1.0, " * (size // 5) + b"]\n"
        return f"big_file {kind} {size}", pad + base

    def one(self) -> tuple[str, bytes]:
        """One mutant: (label, file bytes)."""
        rng = self.rng
        name = rng.choice(sorted(self.sources))
        r = rng.random()
        if self.options_only:  # what solve sees: option values and step budgets
            doc = copy.deepcopy(self.docs[name])
            op = self.option if r < 0.8 else self.consensus
            return f"{name}: {op(doc)}", dumps(doc).encode("utf-8", "surrogatepass")
        if r < 0.11:
            kind, raw = self.bytes_(self.sources[name])
            return f"{name}: bytes {kind}", raw
        if r < 0.12:
            kind, raw = self.duplicate_key(self.sources[name])
            return f"{name}: {kind}", raw
        if r < 0.125:
            doc = copy.deepcopy(self.docs[name])
            return f"{name}: {self.huge_array(doc)}", dumps(doc).encode("utf-8",
                                                                         "surrogatepass")
        if r < 0.14:
            label, raw = self.nesting()
            return f"{name}: {label}", raw
        if r < 0.15:
            label, raw = self.big_file()
            return f"{name}: {label}", raw
        doc = copy.deepcopy(self.docs[name])
        if r < 0.18:
            labels = [self.big_team(doc)]
        else:
            labels = []
            for _ in range(rng.choice([1, 1, 1, 2, 3])):
                try:
                    labels.append(self.data(doc))
                except (KeyError, IndexError, TypeError, AttributeError):
                    labels.append("(skipped: an earlier mutation removed the place)")
        return f"{name}: " + "; ".join(labels), dumps(doc).encode("utf-8", "surrogatepass")


def mutants(n: int, seed: int = 0, *, big: bool = True, options_only: bool = False
            ) -> Iterator[tuple[str, bytes]]:
    """``n`` mutants, reproducibly from ``seed``; ``big=False`` leaves out files over 2 MB
    and copied teams (slow to write and read, not to refuse); ``options_only``
    mutates only method options and step budgets (what reaches ``solve``)."""
    m = Mutator(seed, options_only)
    made = 0
    while made < n:
        label, raw = m.one()
        if not big and (len(raw) > 2 * 10**6 or "big_team" in label):
            continue
        made += 1
        yield f"seed {seed} #{made}: {label}", raw


# -- running trajopt under a time and memory cap -----------------------------------------

#: address space a run may add to its (preloaded) server's, bytes: several times the
#: planners' own estimate limit (TRAJOPT_MAX_MEMORY_GB, set to :data:`RUN_ESTIMATE_GB` in
#: the runs), so only a run that allocates far past what check promised hits it
RUN_MEMORY_BYTES = 3_000_000_000
#: the estimate limit the runs get (TRAJOPT_MAX_MEMORY_GB), GB
RUN_ESTIMATE_GB = "1"
#: time limit given to each solve (and to each method of a compare), s
RUN_TIME_LIMIT_S = 3.0
#: a run that has not ended this long after its time limit is a hang, s (a liveness
#: bound, far above the T + max(2 s, 5 %) a run should end by)
HANG_SLACK_S = 90.0
#: a check has no time limit: it is a hang after this, s
CHECK_HANG_S = 60.0
#: methods a compare without --methods may run (the most any family has)
COMPARE_METHODS_MAX = 5
#: what a user keeps beside (or in) an output folder, which no run may touch
KEEP = "keep.txt"
#: the verdicts of :func:`judge_run`, the failures after "ok"
VERDICTS = ("ok", "internal", "hang", "over_limit", "lost_files", "non_finite_reached")
#: modules the fork server imports once (its children then start in milliseconds)
PRELOAD = ("numpy", "scipy.sparse", "scipy.spatial", "casadi", "trajopt.cli",
           "trajopt.api", "trajopt.metrics", "trajopt.record")


def _vm_bytes() -> int:
    """This process's address space, bytes (``VmSize`` of /proc/self/status)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    return 0


def _child(argv: Sequence[str], job: str, budget: int, env: dict[str, str]) -> None:
    """Run ``trajopt argv`` in this (forked) child under an address-space cap of its
    current size plus ``budget``; write rc/stdout/stderr to ``job``/result.json."""
    os.environ.update(env)
    out = os.open(os.path.join(job, "stdout"), os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    err = os.open(os.path.join(job, "stderr"), os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(out, 1)
    os.dup2(err, 2)
    sys.stdout = open(1, "w", closefd=False)  # the child's own fds
    sys.stderr = open(2, "w", closefd=False)
    cap = _vm_bytes() + budget
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    from trajopt.cli import main

    try:
        rc: Any = main(list(argv))
    except SystemExit as e:  # argparse
        rc = e.code if isinstance(e.code, int) else 2
    except MemoryError:
        rc, note = 3, "MemoryError (escaped main)"
        print(note, file=sys.stderr)
    except BaseException:  # anything that escapes main is a finding
        rc = 3
        traceback.print_exc()
    sys.stdout.flush()
    sys.stderr.flush()
    Path(job, "result.json").write_text(json.dumps({"rc": rc}))


@dataclass
class Run:
    """One capped run of ``trajopt``: what it was and how it ended."""

    command: str  #: check | solve | compare
    label: str  #: the mutant's label
    rc: int | None  #: exit code (None: killed at the timeout)
    stdout: str
    stderr: str
    wall_s: float
    time_limit_s: float | None  #: the --time-limit given (None for check)
    n_methods: int = 1  #: methods the run solves with (a compare's --methods)
    verdict: str = "ok"  #: one of :data:`VERDICTS`
    detail: str = ""


class CappedRunner:
    """Runs ``trajopt`` commands in children of a clean fork server (module docstring:
    a fresh interpreter that imports trajopt once and forks one child per run), each
    under ``RLIMIT_AS`` (``memory_bytes`` beyond the server's size) and a timeout, in
    folders under ``workdir``. Use as a context manager (it stops the server)."""

    def __init__(self, workdir: Path, memory_bytes: int = RUN_MEMORY_BYTES) -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.memory_bytes = memory_bytes
        self.count = 0
        self.env = {"TRAJOPT_MAX_MEMORY_GB": RUN_ESTIMATE_GB, "OMP_NUM_THREADS": "1",
                    "OPENBLAS_NUM_THREADS": "1"}
        path = os.pathsep.join([str(ROOT)] + [e for e in os.environ.get(
            "PYTHONPATH", "").split(os.pathsep) if e])
        self.server = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--serve"], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, text=True, cwd=str(self.workdir),
            env={**os.environ, **self.env, "PYTHONPATH": path})

    def __enter__(self) -> CappedRunner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the server (its children have all ended)."""
        if self.server.poll() is None:
            self.server.stdin.close()
            try:
                self.server.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.server.kill()
                self.server.wait()

    def job(self) -> Path:
        """A fresh folder for one run."""
        self.count += 1
        d = self.workdir / f"run{self.count:05d}"
        d.mkdir(parents=True)
        return d

    def run(self, argv: Sequence[str], job: Path, timeout_s: float
            ) -> tuple[int | None, str, str, float]:
        """``trajopt argv`` in a child: (exit code or None on timeout, stdout, stderr,
        wall seconds). A child killed by a signal reports ``-signal``."""
        request = {"argv": list(argv), "job": str(job), "budget": self.memory_bytes,
                   "env": self.env, "timeout": timeout_s}
        self.server.stdin.write(json.dumps(request) + "\n")
        self.server.stdin.flush()
        reply = self.server.stdout.readline()
        if not reply:
            raise RuntimeError("the fuzz fork server ended")
        answer = json.loads(reply)
        res = job / "result.json"
        rc = None if answer["timeout"] else (
            json.loads(res.read_text())["rc"] if res.exists() else answer["status"])

        def read(name: str) -> str:
            f = job / name
            return f.read_text(errors="replace")[-20000:] if f.exists() else ""

        return rc, read("stdout"), read("stderr"), answer["wall"]

    def fuzz(self, command: str, label: str, raw: bytes, *, time_limit_s: float =
             RUN_TIME_LIMIT_S, out_existing: bool = False, methods: str | None = None,
             method: str | None = None, keep_job: bool = False) -> Run:
        """Write mutant ``raw`` and run ``trajopt command`` on it (``solve`` and
        ``compare`` with ``--time-limit`` and ``--out``; ``method`` is solve's
        ``--method``, ``methods`` compare's ``--methods``); judged by :func:`judge_run`.
        ``out_existing`` points ``--out`` at an existing folder holding a user's file."""
        job = self.job()
        src = job / "problem.toml"
        src.write_bytes(raw)
        (job / KEEP).write_text("beside the output\n")
        out = job / "out"
        argv = [command, str(src)]
        limit: float | None = None
        if command in ("solve", "compare"):
            limit = time_limit_s
            if out_existing:
                out.mkdir()
                (out / KEEP).write_text("the user's own file\n")
            argv += ["--time-limit", f"{time_limit_s:g}", "--out", str(out)]
            if methods and command == "compare":
                argv += ["--methods", methods]
            if method and command == "solve":
                argv += ["--method", method]
        n_methods = (len(methods.split(",")) if methods else COMPARE_METHODS_MAX
                     ) if command == "compare" else 1
        timeout = CHECK_HANG_S if limit is None else limit * n_methods + HANG_SLACK_S
        rc, stdout, stderr, wall = self.run(argv, job, timeout)
        run = Run(command, label, rc, stdout, stderr, wall, limit, n_methods)
        judge_run(run, src, raw, job, out, out_existing)
        if run.verdict == "ok" and not keep_job:
            shutil.rmtree(job, ignore_errors=True)
        return run


#: what an out-of-memory run prints (Python's MemoryError, C++'s std::bad_alloc)
_OOM = ("MemoryError", "bad_alloc", "Cannot allocate memory", "Unable to allocate")


def judge_run(run: Run, src: Path, raw: bytes, job: Path, out: Path, out_existing: bool
              ) -> None:
    """Set ``run.verdict`` (:data:`VERDICTS`) and ``run.detail``."""
    tail = run.stderr.strip()[-400:]
    if run.rc is None:
        run.verdict, run.detail = "hang", f"no end within the timeout ({run.wall_s:.0f} s)"
        return
    if any(m in run.stderr for m in _OOM) or run.rc == -9:
        run.verdict, run.detail = "over_limit", tail or f"killed (exit {run.rc})"
        return
    if run.rc not in (0, 1, 2) or "Traceback" in run.stderr or "internal error" in run.stderr:
        run.verdict, run.detail = "internal", f"exit {run.rc}: {tail}"
        return
    lost = []
    if not src.exists() or src.read_bytes() != raw:
        lost.append("the input file")
    if not (job / KEEP).exists():
        lost.append("a file beside --out")
    if out_existing and not (out / KEEP).exists():
        lost.append("the user's file in the --out folder")
    if lost:
        run.verdict, run.detail = "lost_files", ", ".join(lost) + " gone"
        return
    bad = non_finite_reached(out) if out.exists() else []
    if bad:
        run.verdict, run.detail = "non_finite_reached", "; ".join(bad)


def non_finite_reached(out: Path) -> list[str]:
    """The results under ``out`` judged ``reached`` whose trajectory.npz holds a NaN or
    an infinity (each as "folder: array")."""
    import numpy as np

    bad = []
    for summary in sorted(out.rglob("summary.json")):
        try:
            status = json.loads(summary.read_text()).get("status")
        except (OSError, ValueError, AttributeError):
            continue
        traj = summary.parent / "trajectory.npz"
        if status != "reached" or not traj.exists():
            continue
        with np.load(traj, allow_pickle=False) as z:
            for k in z.files:
                a = z[k]
                if a.dtype.kind in "fc" and not np.isfinite(a).all():
                    bad.append(f"{summary.parent.name}: {k}")
    return bad


#: share of solves whose --out is an existing folder holding a user's file (``drive``)
OUT_EXISTING_SHARE = 0.2
#: share of solves with another method than the file's default
OTHER_METHOD_SHARE = 1 / 3
#: every this many accepted mutants, one compare on two methods
COMPARE_EVERY = 10


def _family_of(raw: bytes) -> str | None:
    try:
        fam = tomllib.loads(raw.decode("utf-8")).get("family")
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError, ValueError):
        return None
    return fam if isinstance(fam, str) else None


def drive(runner: CappedRunner, runs: int, seed: int, *, time_limit_s: float =
          RUN_TIME_LIMIT_S, out_existing_share: float = OUT_EXISTING_SHARE,
          big: bool = True, on_run: Any = None) -> list[Run]:
    """``runs`` capped runs from the mutants of ``seed``: each mutant through ``check``;
    one that check accepts through ``solve`` (a share of them with another method of
    the family, a share into an existing ``--out`` folder holding a user's file), and
    every :data:`COMPARE_EVERY`-th accepted one through ``compare`` on two methods.
    ``on_run(runs_so_far)`` is called after each run."""
    rng = random.Random(seed)
    methods = {f: sorted(m) for f, m in _method_options().items()}
    done: list[Run] = []
    accepted = 0

    def add(run: Run) -> None:
        done.append(run)
        if on_run is not None:
            on_run(done)

    for label, raw in mutants(10**9, seed, big=big):
        if len(done) >= runs:
            break
        check = runner.fuzz("check", label, raw)
        add(check)
        if check.rc != 0 or len(done) >= runs:
            continue
        accepted += 1
        options = methods.get(_family_of(raw) or "", [])
        other = rng.choice(options) if options and rng.random() < OTHER_METHOD_SHARE else None
        add(runner.fuzz("solve", label, raw, time_limit_s=time_limit_s, method=other,
                        out_existing=rng.random() < out_existing_share))
        if accepted % COMPARE_EVERY == 0 and len(options) >= 2 and len(done) < runs:
            add(runner.fuzz("compare", label, raw, time_limit_s=time_limit_s,
                            methods=",".join(rng.sample(options, 2))))
    return done


def fuzz_seed(default: int | None = None) -> tuple[int, str]:
    """The seed of a fuzz run and where it came from: ``TRAJOPT_FUZZ_SEED`` if set, else
    ``default`` under CI (``CI`` set: the same files every run), else a fresh random one
    (printed by the caller, so a failure is replayed with TRAJOPT_FUZZ_SEED=<seed>)."""
    text = os.environ.get("TRAJOPT_FUZZ_SEED", "").strip()
    if text:
        return int(text), "TRAJOPT_FUZZ_SEED"
    if os.environ.get("CI") and default is not None:
        return default, "CI"
    return random.SystemRandom().randrange(10**6), "random"


#: how often the server looks whether a child has ended, s
_POLL_S = 0.02


def serve() -> None:
    """The fork server (``python tests/fuzz_problems.py --serve``): import trajopt once,
    then for each JSON request on stdin fork a child that runs it (:func:`_child`) in its
    own process group, kill the group at the request's timeout, and answer one JSON line
    (``status``: the exit code or -signal, ``timeout``, ``wall``)."""
    import importlib
    import signal

    for m in PRELOAD:
        importlib.import_module(m)
    from trajopt import planners

    for f in _method_options():  # import every planner module once, here
        planners.methods(f)
    for line in sys.stdin:
        req = json.loads(line)
        t0 = time.perf_counter()
        pid = os.fork()
        if pid == 0:  # the child
            code = 0
            try:
                os.setpgid(0, 0)
                _child(req["argv"], req["job"], req["budget"], req["env"])
            except BaseException:  # anything here is the runner's own bug: say it
                traceback.print_exc()
                code = 70
            finally:
                os._exit(code)
        deadline = t0 + float(req["timeout"])
        timed_out = False
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if time.perf_counter() > deadline:
                timed_out = True
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(pid, signal.SIGKILL)
                _, status = os.waitpid(pid, 0)
                break
            time.sleep(_POLL_S)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pid, signal.SIGKILL)  # what the child left running
        code = os.waitstatus_to_exitcode(status)
        sys.stdout.write(json.dumps({"status": code, "timeout": timed_out,
                                     "wall": time.perf_counter() - t0}) + "\n")
        sys.stdout.flush()


if __name__ == "__main__":
    if sys.argv[1:] == ["--serve"]:
        sys.path.insert(0, str(ROOT))
        serve()
        sys.exit(0)
    count, seed = int(sys.argv[1]), int(sys.argv[2])
    out = Path("fuzz-out")
    out.mkdir(exist_ok=True)
    for i, (label, raw) in enumerate(mutants(count, seed)):
        (out / f"{i:04d}.toml").write_bytes(raw)
        print(f"{i:04d} {label}")
