"""The import direction (issue 14): every import inside trajopt points down the layers
below, module-level and lazy ones alike, and no modules import each other in a cycle.

The layers, lowest first (docs/architecture.md draws them)::

    core < maths < models < io < backends < tracking, frontends < families < io.loader
         < safety < formulations < planners | metrics < record < api, scenarios < sweep
         < cli < trajopt, __main__

A module may import its own package and anything in a lower layer. ``io.loader`` is the
one module ranked apart from its package: it dispatches a file to its family, so it sits
above the families, which read their tables with the rest of ``io`` below them.
``planners`` and ``metrics`` share a layer but never import each other: the judge is
independent of the planners. Plug-ins (families, methods, judges, recorders, solver
backends, CLI subcommands) are found by one registry, :class:`trajopt.core.plugins.Registry`,
whose scan imports the public modules of the registry's own package by name: not an import
of this check, and the only lookup by name in trajopt (:func:`test_one_lookup_mechanism`).

Every solver call goes through the backend registry (``trajopt.backends``: answers vetted,
counted, stoppable by the time limit, fault-injectable): no module outside
``trajopt/backends`` imports a solver package or an adapter module
(``trajopt.backends.<name>``), or builds a CasADi solver (``nlpsol``/``qpsol``/``conic``)
itself.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "trajopt"

LAYERS: list[set[str]] = [
    {"core"},
    {"maths"},
    {"models"},
    {"io"},
    {"backends"},
    {"tracking", "frontends"},
    {"families"},
    {"io.loader"},
    {"safety"},
    {"formulations"},
    {"planners", "metrics"},
    {"record"},
    {"api", "scenarios"},
    {"sweep"},
    {"cli"},
    {"", "__main__"},  # trajopt/__init__.py (the public names) and python -m trajopt
]
RANK = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}


def _modules() -> dict[str, Path]:
    out = {}
    for p in ROOT.rglob("*.py"):
        parts = list(p.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = p
    return out


#: Modules ranked apart from their package (see the module docstring).
APART = {"trajopt.io.loader": "io.loader"}


def _top(module: str) -> str:
    """The layer name of a module: its first-level package under ``trajopt`` ('' for
    trajopt itself), or its entry in :data:`APART`."""
    if module in APART:
        return APART[module]
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _imports(modules: dict[str, Path]) -> dict[str, set[tuple[str, int, bool]]]:
    """Module -> {(imported trajopt module, line, at module level)}."""
    graph: dict[str, set[tuple[str, int, bool]]] = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), str(path))
        top_level = {id(n) for n in tree.body}
        found = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"{path}:{node.lineno}: relative import; write it absolute"
                if not (node.module or "").startswith("trajopt"):
                    continue
                targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules
                           else node.module for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names if a.name.startswith("trajopt")]
            else:
                continue
            for t in targets:
                if t != name:
                    found.add((t, node.lineno, id(node) in top_level))
        graph[name] = found
    return graph


MODULES = _modules()
GRAPH = _imports(MODULES)


def test_every_package_has_a_layer():
    missing = sorted({_top(m) for m in MODULES} - set(RANK))
    assert not missing, f"packages without a layer in LAYERS: {missing}"


def _upward(graph: dict[str, set[tuple[str, int, bool]]]) -> list[str]:
    """Every import of ``graph`` that points to the same or a higher layer of another
    package."""
    bad = []
    for mod, targets in sorted(graph.items()):
        src = _top(mod)
        for target, line, _ in sorted(targets):
            dst = _top(target)
            if dst != src and RANK[dst] >= RANK[src]:
                bad.append(f"{mod}:{line} ({src}) imports {target} ({dst})")
    return bad


def _cycles(edges: dict[str, set[str]]) -> list[str]:
    """The import cycles found by a depth-first search over ``edges``."""
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(edges.get(m, ())):
            if state.get(t) == 1:
                cycles.append(" -> ".join(stack[stack.index(t):] + [t]))
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)
    return cycles


def test_imports_point_down():
    bad = _upward(GRAPH)
    assert not bad, "imports that point up or sideways:\n" + "\n".join(bad)


def test_no_import_cycles():
    """Module-level and lazy imports together form no cycle (a lazy import that closes a
    cycle only hides it); a package's ``__init__`` is a module like any other."""
    cycles = _cycles({m: {t for t, _, _ in ts if t in MODULES} for m, ts in GRAPH.items()})
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


@pytest.mark.parametrize("a,b", [("planners", "metrics"), ("metrics", "planners"),
                                 ("metrics", "formulations"), ("metrics", "safety"),
                                 # a recording shows what the judge measured, with its
                                 # geometry, never a planner's
                                 ("record", "planners"), ("record", "formulations"),
                                 ("record", "safety")])
def test_the_judge_and_the_planners_are_independent(a, b):
    bad = [f"{m} imports {t}" for m, ts in GRAPH.items() if _top(m) == a
           for t, _, _ in ts if _top(t) == b]
    assert not bad, "\n".join(bad)


def test_planners_never_use_the_judges_keep_out_geometry():
    """The reference keep-out geometry (maths.keep_out) serves the judge and the loader's
    checks; a planner or formulation that used it would certify plans with the judge's
    code."""
    bad = [f"{m} imports {t}" for m, ts in GRAPH.items()
           if _top(m) in ("planners", "formulations", "safety")
           for t, _, _ in ts if t == "trajopt.maths.keep_out"]
    assert not bad, "\n".join(bad)


def test_the_checks_find_what_they_look_for():
    """The checkers themselves, on synthetic graphs: an upward import, a sideways one
    between planners and metrics, a lazy cycle, and a clean graph."""
    up = {"trajopt.core.x": {("trajopt.api", 3, False)}}
    assert _upward(up) == ["trajopt.core.x:3 (core) imports trajopt.api (api)"]
    side = {"trajopt.planners.a": {("trajopt.metrics.b", 1, True)}}
    assert len(_upward(side)) == 1
    down = {"trajopt.api": {("trajopt.core.errors", 1, True), ("trajopt.api", 2, True)}}
    assert _upward(down) == []
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a -> b -> c -> a"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_no_module_imports_another_modules_private_names():
    """A name that starts with ``_`` stays in its module, except in a private module
    (``_x.py``) shared inside its own package, whose names its package may use; helpers
    two modules need live where both can import them by a public name."""
    bad = []
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if not (isinstance(node, ast.ImportFrom) and (node.module or "").startswith("trajopt")):
                continue
            private_module = node.module.rsplit(".", 1)[-1].startswith("_")
            same_package = node.module.rsplit(".", 1)[0] == name.rsplit(".", 1)[0]
            for a in node.names:
                if a.name.startswith("_") and not (private_module and same_package):
                    bad.append(f"{path.relative_to(ROOT.parent)}:{node.lineno}: "
                               f"{a.name} from {node.module}")
    assert not bad, "private names imported across modules:\n" + "\n".join(bad)


#: Solver packages only the adapters of ``trajopt/backends`` import.
SOLVER_PACKAGES = {"osqp", "clarabel", "scs", "superscs", "cvxpy", "ecos", "qpsolvers",
                   "gurobipy", "mosek", "highspy", "proxsuite", "piqp", "daqp", "quadprog"}
#: CasADi's solver constructors: only the adapters call them.
CASADI_SOLVERS = {"nlpsol", "qpsol", "conic"}


def _solver_bypasses(name: str, tree: ast.AST, adapters: set[str]) -> list[str]:
    """The places where module ``name`` reaches a solver without the registry: an import
    of a solver package, of an adapter module (``trajopt.backends.<name>``, also as
    ``from trajopt.backends import <name>``), or a call of CasADi's solver constructors.
    Modules of ``trajopt.backends`` may do all of it."""
    if name == "trajopt.backends" or name.startswith("trajopt.backends."):
        return []
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            mods = [mod] + ([f"{mod}.{a.name}" for a in node.names]
                            if mod == "trajopt.backends" else [])
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                and node.func.attr in CASADI_SOLVERS:
            bad.append(f"{name}:{node.lineno} calls {node.func.attr}()")
            continue
        else:
            continue
        for m in mods:
            if m.split(".")[0] in SOLVER_PACKAGES or m in adapters:
                bad.append(f"{name}:{node.lineno} imports {m}")
    return bad


def test_every_solver_call_goes_through_the_registry():
    adapters = {m for m in MODULES if m.startswith("trajopt.backends.")}
    bad = [b for name, path in sorted(MODULES.items())
           for b in _solver_bypasses(name, ast.parse(path.read_text(), str(path)), adapters)]
    assert not bad, "solver calls that skip the backend registry:\n" + "\n".join(bad)


def test_the_solver_check_finds_what_it_looks_for():
    adapters = {"trajopt.backends.osqp"}
    cases = {"import osqp": 1, "from clarabel import DefaultSolver": 1,
             "def f():\n    import scs": 1, "from trajopt.backends.osqp import setup": 1,
             "from trajopt.backends import osqp, get_backend": 1,
             "import casadi as ca\nS = ca.nlpsol('s', 'ipopt', {})": 1,
             "from trajopt.backends import open_session, get_backend": 0,
             "import numpy": 0, "import casadi as ca\nx = ca.MX.sym('x')": 0}
    for src, want in cases.items():
        got = _solver_bypasses("trajopt.planners.x", ast.parse(src), adapters)
        assert len(got) == want, (src, got)
        assert _solver_bypasses("trajopt.backends.y", ast.parse(src), adapters) == []


#: The one module that imports modules by name: the plug-in registry (it scans a
#: registry's own package once, so no lookup points up the layers).
PLUGIN_LOOKUP = "trajopt.core.plugins"
#: Ways to reach a module by its name, bypassing an import statement this check sees:
#: attribute chains (``sys.modules``, ``importlib.import_module``, ``pkgutil.*``) and the
#: builtin ``__import__``.
LOOKUPS = (("sys", "modules"), ("importlib", "import_module"), ("pkgutil", None))


def _lookups(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, what) of every by-name module lookup in ``tree`` (see :data:`LOOKUPS`)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id == "__import__":
            found.append((node.lineno, "__import__"))
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            for mod, attr in LOOKUPS:
                if node.value.id == mod and attr in (None, node.attr):
                    found.append((node.lineno, f"{mod}.{node.attr}"))
        elif isinstance(node, ast.Import | ast.ImportFrom):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [
                f"{node.module}.{a.name}" for a in node.names]
            found += [(node.lineno, n) for n in names
                      if n == "pkgutil" or n.startswith(("pkgutil.", "importlib.import_module"))]
    return found


def test_one_lookup_mechanism():
    """Families, methods, backends, judges, recorders and CLI subcommands are declared
    objects found by one registry (:class:`trajopt.core.plugins.Registry`): no other module
    finds a module by its name (``sys.modules``, ``__import__``, ``importlib.import_module``,
    ``pkgutil``), and every registry is that class."""
    bad = [f"{MODULES[name].relative_to(ROOT.parent)}:{line}: {what}"
           for name in sorted(MODULES) if name != PLUGIN_LOOKUP
           for line, what in _lookups(ast.parse(MODULES[name].read_text()))]
    assert not bad, "module lookups outside the plug-in registry:\n" + "\n".join(bad)
    from trajopt import backends, families, metrics, planners, record
    from trajopt.cli import SUBCOMMANDS
    from trajopt.core.plugins import Registry

    registries = [families.FAMILIES, planners.METHODS, backends._REGISTRY, metrics.JUDGES,
                  record.RECORDERS, SUBCOMMANDS]
    assert all(isinstance(r, Registry) and len(r) for r in registries)


def test_the_lookup_check_finds_what_it_looks_for():
    src = ("import sys, pkgutil\nimport importlib\nm = sys.modules['x']\n"
           "importlib.import_module('y')\nz = __import__('z')\nimportlib.util.find_spec('w')\n")
    assert [w for _, w in _lookups(ast.parse(src))] == [
        "pkgutil", "sys.modules", "importlib.import_module", "__import__"]


#: The front ends (the ``trajopt`` command and the sweep) reach the layers below through
#: ``trajopt.api`` (check, solve, compare, track: options resolved once per solve, the
#: track flow in one place); besides it they import only ``core``, their own package and
#: these, each for a reason that is not solving: (front, imported module) -> why.
FRONT_ALLOWED = {
    ("cli", "trajopt.io.bundled"): "`trajopt list` shows the bundled problems and what "
                                   "each is expected to reach",
    ("cli", "trajopt.record"): "recordings (--record, --stream) and `trajopt view`, "
                               "which the api does not make",
    ("cli", "trajopt.models.result"): "the Result type and a result folder's layout "
                                      "(RESULT_FILES, not_a_result) that --out checks",
    ("cli", "trajopt.sweep"): "`trajopt sweep` and `trajopt report` run the sweep, "
                              "itself through the api",
    ("sweep", "trajopt.models.result"): "whole-or-nothing writes (write_whole) of the "
                                        "table, the meta file and the report",
    ("sweep", "trajopt.io.tables"): "the bounded TOML read (size limit, nesting "
                                    "pre-scan) every input file shares",
    ("sweep", "trajopt.io.bundled"): "a bundled sweep's name resolves to its file",
}
#: The front-end packages held to :data:`FRONT_ALLOWED`.
FRONTS = ("cli", "sweep")


def _front_reaches(graph: dict[str, set[tuple[str, int, bool]]],
                   allowed: dict[tuple[str, str], str]) -> tuple[list[str], set[tuple[str, str]]]:
    """The imports of the front ends that go below the api unexplained, and the
    allow-list entries they used."""
    bad, used = [], set()
    for mod, targets in sorted(graph.items()):
        front = _top(mod)
        if front not in FRONTS:
            continue
        for target, line, _ in sorted(targets):
            if _top(target) in {"api", "core", front}:
                continue
            entry = next((k for k in allowed if k[0] == front and (
                target == k[1] or target.startswith(k[1] + "."))), None)
            if entry is None:
                bad.append(f"{mod}:{line} imports {target}")
            else:
                used.add(entry)
    return bad, used


def test_the_front_goes_through_the_api():
    """``trajopt/cli`` and ``trajopt/sweep`` import nothing of trajopt but ``api``,
    ``core``, their own package and :data:`FRONT_ALLOWED` (issue 29, deliverable 5: the
    CLI's check, solve, compare and track are calls of the api, not copies of it); every
    allow-list entry is still needed."""
    bad, used = _front_reaches(GRAPH, FRONT_ALLOWED)
    assert not bad, ("front-end imports below the api (call trajopt.api, or add the module "
                     "to FRONT_ALLOWED with a reason):\n" + "\n".join(bad))
    stale = sorted(set(FRONT_ALLOWED) - used)
    assert not stale, f"allow-list entries no front end uses any more: {stale}"


def test_the_front_check_finds_what_it_looks_for():
    graph = {"trajopt.cli": {("trajopt.planners", 3, True), ("trajopt.api", 4, True),
                             ("trajopt.core.errors", 5, True), ("trajopt.cli.outputs", 6, True),
                             ("trajopt.record.read", 7, False)},
             "trajopt.sweep.expand": {("trajopt.io.loader", 9, False),
                                      ("trajopt.io.bundled", 10, False)},
             "trajopt.planners.x": {("trajopt.metrics", 1, True)}}  # not a front end
    allowed = {("cli", "trajopt.record"): "r", ("sweep", "trajopt.io.bundled"): "b",
               ("cli", "trajopt.io.bundled"): "unused"}
    bad, used = _front_reaches(graph, allowed)
    assert bad == ["trajopt.cli:3 imports trajopt.planners",
                   "trajopt.sweep.expand:9 imports trajopt.io.loader"]
    assert used == {("cli", "trajopt.record"), ("sweep", "trajopt.io.bundled")}


def test_a_family_is_spelt_one_way():
    """A module that belongs to a family is named by the family's registered name
    (``attitudes_nlp``, ``positions_crowd``), never by another spelling of it (the
    formulations once said ``attitude_*`` where everything else said ``attitudes_*``)."""
    from trajopt import families

    names = families.names()
    variants = {f[:-1] for f in names if f.endswith("s")} - set(names)
    bad = [m for m in MODULES for part in [m.rsplit(".", 1)[-1].lstrip("_")]
           if any(part == v or part.startswith(v + "_") for v in variants)]
    assert not bad, f"modules named by another spelling of a family: {bad}"
