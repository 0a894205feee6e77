"""Artifact folders written atomically, and their JSON: shared by data sets, behavior sets, runs."""

from __future__ import annotations

import json
import os
import shutil
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from mbmarl.errors import MbmarlError


@contextmanager
def atomic_folder(out, overwrite: bool = False):
    """Yield a temporary sibling folder that replaces ``out`` only when the block succeeds, so
    a half-written artifact never appears. ``out`` must not exist or be empty, unless
    ``overwrite`` (then it is replaced whole at the end)."""
    out = Path(out)
    if not overwrite and out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise MbmarlError(f"{out}: output folder exists and is not empty")
    tmp = out.with_name(out.name + ".part")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.is_dir():
        shutil.rmtree(out)
    elif out.exists():
        out.unlink()
    os.replace(tmp, out)


def jsonable(x):
    """``json.dumps(default=...)`` for numpy and JAX values and paths."""
    if isinstance(x, np.ndarray) or hasattr(x, "__array__"):
        return np.asarray(x).tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON-able: {type(x)}")


def write_json(path, obj) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2, default=jsonable))


def read_json_dict(path, fmt: str, what: str) -> dict:
    """Read an artifact's JSON and check its ``format``; errors name the file."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MbmarlError(f"{path}: malformed JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise MbmarlError(f"{path.parent}: not an mbmarl {what} (format {got!r})")
    return meta
