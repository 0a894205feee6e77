"""Concentration fields: the container, its nearest-point lookup, synthesis, loaders, statistics.

The names below load on first use (PEP 562), so that importing one light module of the package
(the plume's knobs, read by the command line while it builds its parser) does not import numpy
and scipy."""

from __future__ import annotations

from mbmarl.support.lazy import lazy_names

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

__getattr__, __dir__ = lazy_names(__name__, _HOMES, globals(), __all__)
