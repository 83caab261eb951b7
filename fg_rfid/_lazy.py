"""Lazy re-exports for package ``__init__`` modules (PEP 562), so that a command loads only the
modules it uses.

``fg-rfid info`` needs numpy and the MCAP reader; importing every submodule of ``fg_rfid.sim``,
``fg_rfid.factors`` or ``fg_rfid.importers`` for the names on the command line's parser
(scenario names, reader formats) or for one factor would load scipy, the MCAP writer and the
simulators too, several tenths of a second (issue 14: ``info`` under 0.5 s). A package lists
where each public name lives; the submodule is imported on the first access of one of its names.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(
    package: str, exports: Mapping[str, tuple[str, ...]], namespace: dict[str, Any]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of a package whose names load on first use.

    Args:
        package: the package's ``__name__``.
        exports: submodule (relative to the package) -> the public names it defines.
        namespace: the package's ``globals()``; a loaded name is stored there, so the next
            access is an ordinary attribute lookup.

    Returns:
        ``(__getattr__, __dir__)`` to assign in the package.
    """
    where = {name: module for module, names in exports.items() for name in names}

    def __getattr__(name: str) -> Any:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(where))

    return __getattr__, __dir__
