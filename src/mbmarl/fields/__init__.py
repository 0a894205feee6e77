"""Concentration fields: the container, its nearest-point lookup, synthesis, loaders, statistics."""

from mbmarl.fields.field import Field, Lookup, build_lookup
from mbmarl.fields.io import load_field, save_field
from mbmarl.fields.synth import PlumeConfig, default_field, generate_plume, steady_plume


def resolve_field(path=None) -> Field:
    """``--field FILE`` if given, else the built-in default field."""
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
