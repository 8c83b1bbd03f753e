"""The one way trajopt finds its plug-ins: a :class:`Registry` of declared objects.

Every kind of plug-in (problem families, methods, solver backends, judges, recorders,
CLI subcommands) is an object that *declares* what it is (a ``Family``, a ``Method``, a
``Backend``, ...) and joins its kind's registry with :meth:`Registry.add`, from any module
(a family, method or backend outside trajopt does the same). The bundled plug-ins live in
the registry's own package: the first lookup imports every public module of that package
once (one scan, :meth:`Registry.load`), and those modules add their objects as they are
imported. Nothing is found by a naming convention, a module attribute read through
``sys.modules`` or a hard-coded list of modules; this module is the only one in trajopt that
imports modules by name (tests/test_architecture.py holds that), and it imports only
modules of the registry's own package, so no lookup points up the layers.

>>> BACKENDS = Registry("solver backend", "trajopt.backends", key=lambda b: b.name)
>>> BACKENDS.add(Backend(name="mine", ...))          # in trajopt/backends/mine.py
>>> BACKENDS.get("mine")                               # scans trajopt.backends once
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Hashable, Iterator, MutableMapping
from typing import Any, Generic, TypeVar

T = TypeVar("T")


def _name(obj: Any) -> Hashable:
    """The default key of a declared object: its ``name``."""
    return obj.name


class Registry(MutableMapping[Hashable, T], Generic[T]):
    """Declared plug-ins of one kind, by key, found by one scan of their package.

    Parameters
    ----------
    kind
        What the entries are, for messages ("problem family", "method").
    package
        The package whose public modules (names not starting with ``_``) declare the
        bundled entries; imported once, on the first read (None: no bundled entries).
    key
        The key of an object given to :meth:`add` (default: its ``name`` attribute).

    The registry is a mutable mapping (tests may ``monkeypatch.setitem`` an entry); every
    read first loads the package, writes do not (a module being scanned adds to it).
    Iteration follows the order of addition.
    """

    def __init__(self, kind: str, package: str | None,
                 key: Callable[[T], Hashable] | None = None) -> None:
        self.kind = kind
        self.package = package
        self._key = key if key is not None else _name
        self._entries: dict[Hashable, T] = {}
        self._loaded = package is None

    # -- declaring ------------------------------------------------------------------------
    def add(self, obj: T) -> T:
        """Make ``obj`` known under its key (replacing an entry of the same key); returns
        ``obj``, so that a module can write ``THING = REGISTRY.add(Thing(...))``."""
        self._entries[self._key(obj)] = obj
        return obj

    def remove(self, key: Hashable) -> None:
        """Forget the entry ``key`` if there is one (tests, plug-ins that withdraw)."""
        self._entries.pop(key, None)

    # -- the one scan -----------------------------------------------------------------------
    def load(self) -> None:
        """Import every public module of :attr:`package` once, so that the bundled
        entries have joined. An error inside a module is raised, never taken for the
        module's absence (and the next read scans again)."""
        if self._loaded:
            return
        self._loaded = True  # before importing: a module that reads the registry sees it
        try:
            package = importlib.import_module(self.package)  # type: ignore[arg-type]
            for m in pkgutil.iter_modules(package.__path__):
                if not m.name.startswith("_"):
                    importlib.import_module(f"{self.package}.{m.name}")
        except BaseException:
            self._loaded = False
            raise

    # -- reading (the mapping) --------------------------------------------------------------
    def __getitem__(self, key: Hashable) -> T:
        self.load()
        return self._entries[key]

    def get(self, key: Hashable, default: T | None = None) -> T | None:  # type: ignore[override]
        """The entry ``key``, or ``default`` (the fast path of every lookup)."""
        if not self._loaded:
            self.load()
        return self._entries.get(key, default)

    def __setitem__(self, key: Hashable, obj: T) -> None:
        self._entries[key] = obj

    def __delitem__(self, key: Hashable) -> None:
        del self._entries[key]

    def __iter__(self) -> Iterator[Hashable]:
        self.load()
        return iter(list(self._entries))

    def __len__(self) -> int:
        self.load()
        return len(self._entries)

    def __contains__(self, key: object) -> bool:
        self.load()
        return key in self._entries

    def __repr__(self) -> str:
        return f"<registry of {self.kind}s: {', '.join(map(str, self._entries))}>"
