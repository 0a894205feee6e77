"""Config dataclasses from YAML or TOML files, with dotted ``key=value`` overrides.

A file mirrors the dataclass: top-level keys are fields, sections are nested configs, e.g.

    seeds = 3
    [comm]
    loss = 0.2
    [selector]
    switch_interval = 5
    [offline.bcq]
    tau = 0.5

Unknown keys and wrong types are errors that name the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import tomllib
import types
import typing
from pathlib import Path

import yaml

from mbmarl.settings import bounded
from mbmarl.support.errors import INT_LIMIT, InputError


def load_config_file(path) -> dict:
    """A config file (TOML, YAML or JSON), refused in one line when over the bounds of
    :mod:`mbmarl.settings.bounded` (size, nesting, integer digits, YAML anchors and aliases)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such config file")
    suffix = path.suffix.lower()
    parse = {".toml": bounded.loads_toml, ".yaml": bounded.loads_yaml,
             ".yml": bounded.loads_yaml, ".json": bounded.loads_json}.get(suffix)
    if parse is None:
        raise InputError(f"{path}: config must be .toml, .yaml, .yml or .json")
    try:
        text = bounded.read_text(path, bounded.MAX_CONFIG_BYTES)
    except UnicodeDecodeError:
        raise InputError(f"{path}: malformed config (not UTF-8 text)") from None
    try:
        data = parse(text)
    except bounded.Refused as exc:
        raise InputError(f"{path}: config refused: {exc}") from None
    except (tomllib.TOMLDecodeError, yaml.YAMLError, json.JSONDecodeError) as exc:
        msg = str(exc).splitlines()[0]
        raise InputError(f"{path}: malformed config ({msg})") from None
    if suffix in (".yaml", ".yml") and data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError(f"{path}: a config file must hold a mapping of options")
    return data


def parse_override(text: str) -> tuple[list[str], object]:
    """``comm.loss=0.2`` -> (["comm", "loss"], 0.2) (values parsed as YAML,
    within the bounds of config files; text that is not YAML stays text)."""
    if "=" not in text:
        raise InputError(f"override {text!r} must look like key=value")
    key, value = text.split("=", 1)
    path = key.strip().split(".")
    shown = key.strip()[:80]
    if len(path) > bounded.MAX_DEPTH:
        raise InputError(f"override {shown}: key nested more than {bounded.MAX_DEPTH} deep")
    if len(value) > bounded.MAX_CONFIG_BYTES:
        raise InputError(f"override {shown}: value longer than the maximum of "
                          f"{bounded.MAX_CONFIG_BYTES >> 20} MiB")
    try:
        parsed = bounded.loads_yaml(value)
    except bounded.Refused as exc:
        raise InputError(f"override {shown}: value refused: {exc}") from None
    except yaml.YAMLError:
        parsed = value
    return path, parsed


def merge(base: dict, path: list[str], value) -> dict:
    node = base
    for p in path[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise InputError(f"override {'.'.join(path)}: {p} is not a section")
    node[path[-1]] = value
    return base


def default(cls, dotted: str):
    """The default of a config class's field, ``"a.b"`` through nested sections, read from the
    fields (no instance is built: a class whose ``__post_init__`` loads more is not run)."""
    obj = cls
    for part in dotted.split("."):
        if isinstance(obj, type) and dataclasses.is_dataclass(obj):
            fields = {f.name: f for f in dataclasses.fields(obj)}
            if part not in fields:
                raise KeyError(f"{obj.__name__} has no field {part!r}")
            f = fields[part]
            obj = f.default_factory() if f.default is dataclasses.MISSING else f.default
        else:
            obj = getattr(obj, part)
    return obj


def build(cls, data: dict, where: str = "", more=(), hidden=()):
    """Instantiate dataclass ``cls`` from nested ``data`` (missing keys keep defaults). An
    unknown key is refused naming the nearest valid one; ``more`` are valid names handled
    elsewhere (the registry's sections), ``hidden`` fields no user sets."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in hidden}
    kw = {}
    for key, value in data.items():
        name = f"{where}{key}"
        if key not in fields:
            valid = [*fields, *more]
            near = difflib.get_close_matches(str(key), valid, n=1, cutoff=0.6)
            hint = f"did you mean '{where}{near[0]}'? " if near else ""
            raise InputError(f"unknown option {name!r} ({hint}valid: {', '.join(valid)})")
        kind = hints[key]
        if dataclasses.is_dataclass(kind):
            if not isinstance(value, dict):
                raise InputError(f"option {name!r} is a section, not a value")
            kw[key] = build(kind, value, f"{name}.")
        else:
            kw[key] = _coerce(value, kind, fields[key].default, name)
    return cls(**kw)


def _coerce(value, kind, default, name):
    origin = typing.get_origin(kind)
    if origin is tuple or isinstance(default, tuple):
        if not isinstance(value, list | tuple):
            value = [value]
        args = typing.get_args(kind)
        item = args[0] if args else type(default[0]) if default else float
        fixed = len(args) if args and Ellipsis not in args else None  # tuple[float, float]
        if fixed is not None and len(value) != fixed:
            raise InputError(f"option {name!r} takes {fixed} values, got {len(value)}")
        return tuple(_scalar(v, item, name) for v in value)
    optional = origin in (typing.Union, types.UnionType) and type(None) in typing.get_args(kind)
    if value is None:
        if optional:
            return None
        raise InputError(f"option {name!r} needs a value (got nothing or null)")
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(kind) if a is not type(None)]
        return _scalar(value, options[0], name)
    return _scalar(value, kind, name)


def _scalar(value, kind, name):
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise InputError(f"option {name!r} must be true or false, got {_short(value)}")
    if kind in (int, float):
        if isinstance(value, str):  # YAML 1.1 reads 1e-4 (no dot) as text
            value = _number(value)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InputError(f"option {name!r} must be a number, got {_short(value)}")
        if not math.isfinite(value):
            raise InputError(f"option {name!r} must be finite, got {_short(value)}")
        if kind is int and float(value) != int(value):
            raise InputError(f"option {name!r} must be an integer, got {_short(value)}")
        if kind is int and abs(value) >= INT_LIMIT:
            raise InputError(
                f"option {name!r} must be below 2**31 in size, got {_short(value)}"
            )
        return kind(value)
    if kind is str:
        if isinstance(value, dict | list):
            raise InputError(f"option {name!r} must be a text value, got {_short(value)}")
        return str(value)
    return value


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:60]}... ({len(text)} characters)"


def _number(text: str):
    """A number written as text in any notation Python reads (``1e-4``, ``1_000``, ``.5``);
    the text itself where it is none (the caller refuses it)."""
    s = text.strip()
    if not s or len(s) > bounded.MAX_DIGITS:
        return text
    try:
        return int(s)
    except ValueError:
        pass
    try:
        return float(s)
    except ValueError:
        return text
