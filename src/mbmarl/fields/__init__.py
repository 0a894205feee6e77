"""Concentration fields: the container, its nearest-point lookup, synthesis, loaders, statistics."""

from mbmarl.fields.field import Field, Lookup, build_lookup

__all__ = ["Field", "Lookup", "build_lookup"]
