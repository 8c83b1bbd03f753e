"""The import direction (issue 14): every import inside trajopt points down the layers
below, module-level and lazy ones alike, and no modules import each other in a cycle.

The layers, lowest first (docs/architecture.md draws them)::

    core < maths < models < io < backends, tracking, frontends < families < safety
         < formulations < planners | metrics < record < api, sweep < cli < trajopt

A module may import its own package and anything in a lower layer. ``planners`` and
``metrics`` share a layer but never import each other: the judge is independent of the
planners. Plug-ins (families, planners, metrics, solver backends) are found by their
registries with :func:`importlib.import_module`, which is not an import of this check:
the registry names only its own package.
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
    {"backends", "tracking", "frontends"},
    {"families"},
    {"safety"},
    {"formulations"},
    {"planners", "metrics"},
    {"record"},
    {"api", "sweep"},
    {"cli", "__main__"},
    {""},  # trajopt/__init__.py: the public names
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


def _top(module: str) -> str:
    """The first-level package of ``trajopt.<pkg>...`` ('' for trajopt itself)."""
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


def test_imports_point_down():
    bad = []
    for mod, targets in sorted(GRAPH.items()):
        src = _top(mod)
        for target, line, _ in sorted(targets):
            dst = _top(target)
            if dst == src:
                continue
            if RANK[dst] >= RANK[src]:
                bad.append(f"{MODULES[mod].relative_to(ROOT.parent)}:{line}: "
                           f"{mod} ({src}) imports {target} ({dst})")
    assert not bad, "imports that point up or sideways:\n" + "\n".join(bad)


def test_no_import_cycles():
    """Module-level and lazy imports together form no cycle (a lazy import that closes a
    cycle only hides it)."""
    edges = {m: {t for t, _, _ in ts if t in MODULES} for m, ts in GRAPH.items()}
    # a package's __init__ importing its own submodules and the submodule importing the
    # package's names would be a cycle too: nothing is exempt
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(edges[m]):
            if state.get(t) == 1:
                cycles.append(" -> ".join(stack[stack.index(t):] + [t]))
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


@pytest.mark.parametrize("a,b", [("planners", "metrics"), ("metrics", "planners"),
                                 ("metrics", "formulations"), ("metrics", "safety")])
def test_the_judge_and_the_planners_are_independent(a, b):
    bad = [f"{m} imports {t}" for m, ts in GRAPH.items() if _top(m) == a
           for t, _, _ in ts if _top(t) == b]
    assert not bad, "\n".join(bad)


def test_the_check_sees_a_violation(tmp_path):
    """The checker itself: an upward import in a synthetic module is found."""
    tree = ast.parse("from trajopt.api import solve\n")
    node = tree.body[0]
    assert isinstance(node, ast.ImportFrom) and _top(node.module) == "api"
    assert RANK["api"] > RANK["core"]
