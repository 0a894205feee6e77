"""Concentration fields: the container, its nearest-point lookup, synthesis, loaders, statistics.

The names below load on first use (PEP 562), so that importing one light module of the package
(the plume's knobs, read by the command line while it builds its parser) does not import numpy
and scipy."""

from __future__ import annotations

import importlib

_HOMES = {"Field": "mbmarl.fields.field", "Lookup": "mbmarl.fields.field",
          "build_lookup": "mbmarl.fields.field", "load_field": "mbmarl.fields.io",
          "save_field": "mbmarl.fields.io", "PlumeConfig": "mbmarl.fields.plume_config",
          "default_field": "mbmarl.fields.synth", "generate_plume": "mbmarl.fields.synth",
          "steady_plume": "mbmarl.fields.synth"}


def resolve_field(path=None):
    """``--field FILE`` if given, else the built-in default field."""
    from mbmarl.fields.io import load_field
    from mbmarl.fields.synth import default_field

    return load_field(path) if path else default_field()


__all__ = [
    "Field",
    "Lookup",
    "PlumeConfig",
    "build_lookup",
    "default_field",
    "generate_plume",
    "load_field",
    "resolve_field",
    "save_field",
    "steady_plume",
]


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_HOMES[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
