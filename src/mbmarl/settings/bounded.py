"""Bounded parsing of the text a user or a stranger hands us: config files (TOML, YAML, JSON),
``--set`` values (YAML) and artifacts' JSON metadata.

Every parser here refuses, with one :class:`InputError` line, what would otherwise end in a
traceback or exhaust the machine: a file over a size limit (checked before reading it whole),
nesting deeper than :data:`MAX_DEPTH` (checked before the recursive parsers see it: a cheap
bracket pre-scan for JSON and TOML, the parser's events for YAML; and again on the parsed
value, for TOML's dotted keys), integer literals of more than :data:`MAX_DIGITS` digits
(Python refuses to convert 4300) and YAML anchors and aliases (a few hundred bytes of aliases
can expand to gigabytes: configs have no use for them).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from mbmarl.support.errors import InputError

MAX_DEPTH = 64  # nesting of lists and mappings; our configs and artifacts need fewer than 10
MAX_DIGITS = 100  # digits of one integer literal (ours fit in 10: int32)
MAX_CONFIG_BYTES = 4 << 20  # a config file or one --set value
MAX_JSON_BYTES = 32 << 20  # an artifact's JSON metadata (the largest of ours: under 1 MiB)


class Refused(ValueError):
    """A bound was exceeded (the message says which); callers add the file or option."""


# ---- pre-scans -------------------------------------------------------------------------------

# a string runs to its closing quote, or to the end of the text: an unclosed one is the
# parser's error, and matching it whole keeps the scan linear
_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*(?:"|\\?\Z)', re.S)
# TOML's strings (multi-line first) and comments: the brackets inside them do not nest
_TOML_SKIP = re.compile(
    r'"""(?:[^\\]|\\.)*?(?:"""|\Z)|\'\'\'.*?(?:\'\'\'|\Z)'
    r'|"(?:[^"\\\n]|\\.)*(?:"|$)|\'[^\'\n]*(?:\'|$)|#[^\n]*',
    re.S | re.M,
)
# a dotted key (``a.b.c = 1``, ``[a.b.c]``) nests a table per dot (strings read as ``s``)
_LONG_KEY = re.compile(rf"(?:[A-Za-z0-9_-]+[ \t]*\.[ \t]*){{{MAX_DEPTH},}}")
_LONG_DIGITS = re.compile(rf"[0-9_]{{{MAX_DIGITS + 1},}}")


def bracket_depth(text: str) -> int:
    """The deepest nesting of ``[`` / ``{`` in ``text`` (strings already removed)."""
    import numpy as np  # here: the command line reads this module while it builds its parser

    b = np.frombuffer(text.encode("utf-8", errors="replace"), np.uint8)
    step = np.zeros(len(b), np.int64)
    step[(b == ord("[")) | (b == ord("{"))] = 1
    step[(b == ord("]")) | (b == ord("}"))] = -1
    return int(np.cumsum(step).max(initial=0))


def _check_brackets(code: str) -> None:
    depth = bracket_depth(code)
    if depth > MAX_DEPTH:
        raise Refused(f"nested {depth} deep, more than the maximum of {MAX_DEPTH}")


def _check_digits(code: str) -> None:
    if _LONG_DIGITS.search(code):
        raise Refused(f"a number literal has more than {MAX_DIGITS} digits")


def check_depth(obj) -> None:
    """Refuse a parsed value nested deeper than :data:`MAX_DEPTH` (iterative: any depth)."""
    stack = [(obj, 0)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list | tuple):
            if depth >= MAX_DEPTH:
                raise Refused(f"nested more than the maximum of {MAX_DEPTH} deep")
            items = node.values() if isinstance(node, dict) else node
            stack.extend((v, depth + 1) for v in items)


def _int(text: str) -> int:
    if len(text.lstrip("-+")) > MAX_DIGITS:
        raise Refused(f"an integer has more than {MAX_DIGITS} digits")
    return int(text)


# ---- the parsers (text) --------------------------------------------------------------------


def loads_json(text: str):
    """JSON within the bounds; raises :class:`Refused` or :class:`json.JSONDecodeError`."""
    _check_brackets(_JSON_STRING.sub('""', text))
    try:
        out = json.loads(text, parse_int=_int)
    except RecursionError:
        raise Refused(f"nested more than the maximum of {MAX_DEPTH} deep") from None
    check_depth(out)
    return out


def loads_toml(text: str):
    import tomllib

    code = _TOML_SKIP.sub(" s ", text)
    _check_brackets(code)
    _check_digits(code)
    if _LONG_KEY.search(code):  # tomllib's memory grows with the square of a key's depth
        raise Refused(f"a dotted key nests more than the maximum of {MAX_DEPTH} deep")
    try:
        out = tomllib.loads(text)
    except RecursionError:
        raise Refused(f"nested more than the maximum of {MAX_DEPTH} deep") from None
    check_depth(out)
    return out


def _yaml_loader():
    import yaml

    return getattr(yaml, "CSafeLoader", yaml.SafeLoader)


INT_TAG = "tag:yaml.org,2002:int"


def loads_yaml(text: str):
    """YAML (safe) within the bounds, without anchors or aliases."""
    import yaml

    loader = _yaml_loader()
    resolver = yaml.resolver.Resolver()
    depth = 0
    for ev in yaml.parse(text, Loader=loader):
        if isinstance(ev, yaml.AliasEvent) or getattr(ev, "anchor", None) is not None:
            raise Refused("uses YAML anchors or aliases (&, *), which configs may not")
        if isinstance(ev, yaml.MappingStartEvent | yaml.SequenceStartEvent):
            depth += 1
            if depth > MAX_DEPTH:
                raise Refused(f"nested more than the maximum of {MAX_DEPTH} deep")
        elif isinstance(ev, yaml.MappingEndEvent | yaml.SequenceEndEvent):
            depth -= 1
        elif isinstance(ev, yaml.ScalarEvent) and len(ev.value) > MAX_DIGITS:
            tag = ev.tag
            if tag in (None, "!") and ev.implicit[0]:
                tag = resolver.resolve(yaml.ScalarNode, ev.value, (True, False))
            if tag == INT_TAG:
                raise Refused(f"an integer has more than {MAX_DIGITS} digits")
    try:
        out = yaml.load(text, Loader=loader)
    except (RecursionError, ValueError, OverflowError) as exc:
        raise Refused(f"cannot be read ({exc.__class__.__name__})") from None
    check_depth(out)
    return out


# ---- files -----------------------------------------------------------------------------------


def read_text(path, limit: int) -> str:
    """The text of ``path``, refused (before reading it) when over ``limit`` bytes."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > limit:
            raise InputError(
                f"{path}: {size} bytes, larger than the maximum of {limit >> 20} MiB"
            )
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        why = exc.strerror or exc.__class__.__name__
        raise InputError(f"{path}: unreadable ({why})") from None
    if len(data) > limit:  # grew, or not a regular file
        raise InputError(f"{path}: larger than the maximum of {limit >> 20} MiB")
    # -sig: a UTF-8 byte-order mark (Windows editors write one) is no part of the text;
    # tomllib and json would report it as a bad first character
    return data.decode("utf-8-sig", errors="strict")


def load_json_file(path, limit: int = MAX_JSON_BYTES):
    """An artifact's JSON, bounded; errors name the file."""
    path = Path(path)
    try:
        text = read_text(path, limit)
        return loads_json(text)
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: malformed JSON (not UTF-8: {exc.reason})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: malformed JSON ({exc})") from None
    except Refused as exc:
        raise InputError(f"{path}: refused: {exc}") from None
