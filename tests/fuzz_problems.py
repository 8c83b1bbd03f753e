"""A seeded generator of malformed and adversarial problem files (issue 11).

Each file is a mutation of a bundled problem: a leaf replaced by a value of the wrong
type, NaN, an infinity, a huge or tiny number or an integer too large for a float; a key
removed or added; a method option (of any method of the family) set out of its range; the
default method renamed; the file's bytes truncated, cut into or made non-UTF-8; arrays or
tables nested thousands deep; a big file; a big team (a generator's ``n`` or a copied
agents list). :func:`mutants` yields ``(label, bytes)`` reproducibly from a seed, so a
failing case is rerun by its label alone.

Used by tests/test_fuzz_inputs.py; run ``python tests/fuzz_problems.py N SEED`` to write
N files to ./fuzz-out for a look by hand.
"""

from __future__ import annotations

import copy
import json
import math
import random
import sys
import tomllib
from collections.abc import Iterator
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

    def data(self, doc: dict) -> str:
        ops = [self.leaf] * 4 + [self.option] * 6 + [self.delete, self.add_key,
                                                     self.default_method, self.generator,
                                                     self.consensus, self.consensus]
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
        depth = self.rng.choice([50, 500, 1000, 5000, 100000])
        base = self.sources[self.rng.choice(sorted(self.sources))]
        if self.rng.random() < 0.5:
            text = b"deep = " + b"[" * depth + b"1" + b"]" * depth + b"\n"
        else:
            text = b"deep = " + b"{a = " * depth + b"1" + b"}" * depth + b"\n"
        return f"nesting {depth}", text + base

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
        if r < 0.12:
            kind, raw = self.bytes_(self.sources[name])
            return f"{name}: bytes {kind}", raw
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


if __name__ == "__main__":
    count, seed = int(sys.argv[1]), int(sys.argv[2])
    out = Path("fuzz-out")
    out.mkdir(exist_ok=True)
    for i, (label, raw) in enumerate(mutants(count, seed)):
        (out / f"{i:04d}.toml").write_bytes(raw)
        print(f"{i:04d} {label}")
