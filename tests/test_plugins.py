"""The one plug-in registry (trajopt/core/plugins.py), on a package made for the test:
declared objects join it when their module is imported, the first read scans the package
once (public modules only), an error inside a module is raised (and the next read scans
again), and entries can be replaced, removed and patched like a mapping's."""

from __future__ import annotations

import importlib
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

from trajopt.core.plugins import Registry


@dataclass(frozen=True)
class Thing:
    name: str


def _package(root: Path, name: str, modules: dict[str, str]) -> None:
    pkg = root / name
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent("""
        from trajopt.core.plugins import Registry
        THINGS = Registry("thing", __name__)
        IMPORTS = []
    """))
    for mod, body in modules.items():
        (pkg / f"{mod}.py").write_text(textwrap.dedent(body))


DECLARE = """
    from {pkg} import IMPORTS, THINGS
    from test_plugins import Thing
    IMPORTS.append("{mod}")
    THING = THINGS.add(Thing("{thing}"))
"""


@pytest.fixture
def package(tmp_path, monkeypatch):
    """A fresh package name on sys.path, forgotten after the test."""
    monkeypatch.syspath_prepend(str(tmp_path))
    names = []

    def make(name: str, modules: dict[str, str]):
        names.append(name)
        _package(tmp_path, name, modules)
        return importlib.import_module(name)

    yield make
    for mod in [m for m in sys.modules if m.split(".")[0] in names]:
        del sys.modules[mod]


def test_declared_objects_join_on_the_first_read_by_one_scan(package):
    pkg = package("plug_a", {
        "one": DECLARE.format(pkg="plug_a", mod="one", thing="alpha"),
        "two": DECLARE.format(pkg="plug_a", mod="two", thing="beta"),
        "_private": DECLARE.format(pkg="plug_a", mod="_private", thing="hidden"),
    })
    assert pkg.IMPORTS == []  # nothing imported before a read
    assert pkg.THINGS.get("alpha") == Thing("alpha")
    assert sorted(pkg.THINGS) == ["alpha", "beta"]  # not the private module's
    assert sorted(pkg.IMPORTS) == ["one", "two"]
    assert "beta" in pkg.THINGS and len(pkg.THINGS) == 2
    list(pkg.THINGS.values())
    assert sorted(pkg.IMPORTS) == ["one", "two"]  # scanned once
    pkg.THINGS.add(Thing("alpha"))  # a declaration from elsewhere replaces by key
    pkg.THINGS.remove("beta")
    pkg.THINGS.remove("no such thing")
    assert list(pkg.THINGS) == ["alpha"] and pkg.THINGS.get("beta") is None


def test_an_error_inside_a_module_is_raised_and_the_next_read_scans_again(package):
    pkg = package("plug_b", {"bad": "import no_such_dependency_here\n",
                             "good": DECLARE.format(pkg="plug_b", mod="good", thing="g")})
    with pytest.raises(ModuleNotFoundError, match="no_such_dependency_here"):
        pkg.THINGS.get("g")
    with pytest.raises(ModuleNotFoundError):
        len(pkg.THINGS)  # not taken for an empty registry


def test_a_registry_without_a_package_and_with_its_own_key():
    reg: Registry[Thing] = Registry("thing", None, key=lambda t: t.name.upper())
    reg.add(Thing("x"))
    reg["Y"] = Thing("y")
    assert dict(reg) == {"X": Thing("x"), "Y": Thing("y")}
    del reg["Y"]
    assert list(reg) == ["X"] and "thing" in repr(reg)
