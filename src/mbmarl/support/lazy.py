"""PEP 562 lazy names for a package's ``__init__``: importing one light module of a package
(a config the command line reads while it builds its parser) must not import JAX or scipy."""

from __future__ import annotations

import importlib


def lazy_names(package: str, homes: dict[str, str], namespace: dict, exported):
    """``(__getattr__, __dir__)`` for ``package``: a name of ``homes`` loads from its module on
    first use and is then kept in ``namespace`` (the package's globals)."""

    def __getattr__(name: str):
        if name not in homes:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(homes[name]), name)
        namespace[name] = value
        return value

    def __dir__():
        return sorted(set(namespace) | set(exported))

    return __getattr__, __dir__
