"""Finding the plug-in module of a registry: the judge ``trajopt.metrics.<family>``, the
recorder ``trajopt.record.<family>`` and the like, imported by name (the registry's own
package), never by an import statement that would point up the layers."""

from __future__ import annotations

import importlib
from types import ModuleType


def optional_module(package: str, name: str) -> ModuleType | None:
    """The module ``<package>.<name>``, or None when there is no such module (``name``
    not an identifier, or no file for it). An import error *inside* that module is
    raised, never mistaken for its absence."""
    if not isinstance(name, str) or not name.isidentifier():
        return None
    module_name = f"{package}.{name}"
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        if e.name != module_name:
            raise
        return None
