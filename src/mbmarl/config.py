"""Config dataclasses from YAML or TOML files, with dotted ``key=value`` overrides.

A file mirrors the dataclass: top-level keys are fields, sections are nested configs, e.g.

    seeds = 3
    [selector]
    comm_loss = 0.2
    [offline.bcq]
    tau = 0.5

Unknown keys and wrong types are errors that name the key.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
from pathlib import Path

import yaml

from mbmarl.errors import INT_LIMIT, MbmarlError


def load_config_file(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise MbmarlError(f"{path}: no such config file")
    text = path.read_text(encoding="utf-8", errors="replace")
    try:
        if path.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        elif path.suffix.lower() in (".yaml", ".yml"):
            data = yaml.safe_load(text) or {}
        elif path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            raise MbmarlError(f"{path}: config must be .toml, .yaml, .yml or .json")
    except (tomllib.TOMLDecodeError, yaml.YAMLError, json.JSONDecodeError) as exc:
        msg = str(exc).splitlines()[0]
        raise MbmarlError(f"{path}: malformed config ({msg})") from None
    if not isinstance(data, dict):
        raise MbmarlError(f"{path}: a config file must hold a mapping of options")
    return data


def parse_override(text: str) -> tuple[list[str], object]:
    """``selector.comm_loss=0.2`` -> (["selector", "comm_loss"], 0.2) (values parsed as YAML)."""
    if "=" not in text:
        raise MbmarlError(f"override {text!r} must look like key=value")
    key, value = text.split("=", 1)
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError:
        parsed = value
    return key.strip().split("."), parsed


def merge(base: dict, path: list[str], value) -> dict:
    node = base
    for p in path[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise MbmarlError(f"override {'.'.join(path)}: {p} is not a section")
    node[path[-1]] = value
    return base


def build(cls, data: dict, where: str = ""):
    """Instantiate dataclass ``cls`` from nested ``data`` (missing keys keep defaults)."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kw = {}
    for key, value in data.items():
        name = f"{where}{key}"
        if key not in fields:
            raise MbmarlError(f"unknown option {name!r} (valid: {', '.join(fields)})")
        kind = hints[key]
        if dataclasses.is_dataclass(kind):
            if not isinstance(value, dict):
                raise MbmarlError(f"option {name!r} is a section, not a value")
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
        return tuple(_scalar(v, item, name) for v in value)
    optional = origin in (typing.Union, types.UnionType) and type(None) in typing.get_args(kind)
    if value is None:
        if optional:
            return None
        raise MbmarlError(f"option {name!r} needs a value (got nothing or null)")
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(kind) if a is not type(None)]
        return _scalar(value, options[0], name)
    return _scalar(value, kind, name)


def _scalar(value, kind, name):
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise MbmarlError(f"option {name!r} must be true or false, got {value!r}")
    if kind in (int, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise MbmarlError(f"option {name!r} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise MbmarlError(f"option {name!r} must be finite, got {value!r}")
        if kind is int and float(value) != int(value):
            raise MbmarlError(f"option {name!r} must be an integer, got {value!r}")
        if kind is int and abs(value) >= INT_LIMIT:
            raise MbmarlError(f"option {name!r} must be below 2**31 in size, got {value!r}")
        return kind(value)
    if kind is str:
        if isinstance(value, dict | list):
            raise MbmarlError(f"option {name!r} must be a text value, got {value!r}")
        return str(value)
    return value
