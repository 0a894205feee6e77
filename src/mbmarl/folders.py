"""Artifact folders written atomically, and their JSON: shared by data sets, behavior sets, runs."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from mbmarl import interrupts
from mbmarl.errors import MbmarlError


def check_writable(out) -> None:
    """Fail before any work if ``out`` cannot be created: the nearest existing folder above it
    must be a writable folder (not a file)."""
    out = Path(out).absolute()
    probe = out.parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise MbmarlError(f"{out}: cannot be created, {probe} is a file")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise MbmarlError(f"{out}: cannot be created, {probe} is not writable")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


MARK = ".mbmarl-partial"  # inside every temporary folder this process made


def partial_folders(out) -> list[Path]:
    """The temporary folders :func:`atomic_folder` left for ``out`` (a killed process), newest
    first."""
    out = Path(out)
    found = [p for p in out.parent.glob(f".{out.name}.part-*") if (p / MARK).is_file()]
    return sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)


@contextmanager
def atomic_folder(out, overwrite: bool = False, reuse: Path | None = None):
    """Yield a temporary sibling folder that replaces ``out`` only when the block succeeds, so
    a half-written artifact never appears. ``out`` must not exist or be empty, unless
    ``overwrite`` (then it is replaced whole at the end). The temporary folder is new and
    unique to this call (``.<name>.part-XXXX``), so it never touches a folder it did not make;
    ``reuse`` continues one that a killed process left (:func:`partial_folders`)."""
    out = Path(out)
    if not overwrite and out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise MbmarlError(f"{out}: output folder exists and is not empty")
    check_writable(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if reuse is not None:
        tmp = Path(reuse)
    else:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.part-", dir=out.parent))
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it private; the artifact is not
        (tmp / MARK).touch()
    try:
        yield tmp
        interrupts.check()  # an interrupted process never commits its output
        (tmp / MARK).unlink()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.is_dir():
        shutil.rmtree(out)
    elif out.exists():
        out.unlink()
    os.replace(tmp, out)


@contextmanager
def name_lock(folder, name: str):
    """Hold ``<folder>/.<name>.lock`` for the block; a second holder fails at once. The lock
    dies with its process (flock), so a killed run never blocks the next one."""
    import fcntl

    folder = Path(folder)
    check_writable(folder / name)
    folder.mkdir(parents=True, exist_ok=True)
    fh = open(folder / f".{name}.lock", "w")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise MbmarlError(f"{folder / name}: another process is writing this run now") from None
    try:
        yield
    finally:
        fh.close()


def jsonable(x):
    """``json.dumps(default=...)`` for numpy and JAX values and paths."""
    if isinstance(x, np.ndarray) or hasattr(x, "__array__"):
        return np.asarray(x).tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON-able: {type(x)}")


def strict(obj):
    """``obj`` with NaN and infinities as ``None`` (JSON has no such tokens) and numpy values
    as plain Python ones."""
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.ndarray) or hasattr(obj, "__array__"):
        return strict(np.asarray(obj).tolist())
    if isinstance(obj, np.generic):
        return strict(obj.item())
    return obj


def dumps(obj, **kw) -> str:
    """Strict JSON (no NaN or Infinity tokens)."""
    return json.dumps(strict(obj), allow_nan=False, default=jsonable, **kw)


def write_json(path, obj) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dumps(obj, indent=2))


def read_json_dict(path, fmt: str, what: str) -> dict:
    """Read an artifact's JSON and check its ``format``; errors name the file."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MbmarlError(f"{path}: malformed JSON ({exc})") from None
    except OSError as exc:
        why = exc.strerror or exc.__class__.__name__
        raise MbmarlError(f"{path}: unreadable ({why})") from None
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise MbmarlError(f"{path.parent}: not an mbmarl {what} (format {got!r})")
    return meta
