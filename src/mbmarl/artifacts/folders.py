"""Artifact folders written atomically, and their JSON: shared by data sets, behavior sets, runs."""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from mbmarl.artifacts.files import (
    _umask,
    check_regular,
    identity,
    make_parents,
    plain_tree,
    remove_made,
    write_file,
)
from mbmarl.support import interrupts
from mbmarl.support.errors import InputError


def check_writable(out) -> None:
    """Fail before any work if ``out`` cannot be created: the nearest existing folder above it
    must be a writable folder (not a file)."""
    out = Path(out).absolute()
    probe = out.parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(f"{out}: cannot be created, {probe} is a file")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"{out}: cannot be created, {probe} is not writable")


NAME_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+=-]{0,127}")


def safe_name(text, what: str) -> str:
    """``text`` if it is one path component of safe characters (letters, digits, ``_.+=-``, at
    most 128, not starting with a dot), else one line naming the rule: a name from the user
    becomes a file or folder name, so it must not reach outside the folder it is put in."""
    if not isinstance(text, str) or not NAME_PATTERN.fullmatch(text):
        shown = text if not isinstance(text, str) or len(text) <= 40 else text[:40] + "..."
        raise InputError(
            f"{what} {shown!r} must be a plain name: letters, digits and _ . + = - "
            "(not starting with '.' or '-'), at most 128 characters"
        )
    return text


def inside(root, *parts) -> Path:
    """``root/parts...`` resolved, refused unless it stays inside ``root`` (links followed)."""
    base = Path(root).resolve()
    path = base.joinpath(*parts).resolve()
    if path != base and base not in path.parents:
        raise InputError(f"{Path(root)}: a member points outside this folder")
    return path


def artifact_format(folder) -> str | None:
    """The ``format`` of the mbmarl artifact ``folder`` is (its top-level JSON files are read,
    small ones only), or ``None`` when it is not recognisably ours."""
    folder = Path(folder)
    if folder.is_symlink() or not folder.is_dir():
        return None
    for p in sorted(folder.glob("*.json")):
        try:
            if p.is_symlink() or not p.is_file() or p.stat().st_size > 1 << 20:
                continue
            meta = json.loads(p.read_text())
        except (OSError, ValueError, RecursionError):
            continue
        fmt = meta.get("format") if isinstance(meta, dict) else None
        if isinstance(fmt, str) and fmt.startswith("mbmarl."):
            return fmt
    return None


def check_folder_out(out, overwrite: bool = False, kind: str | None = None) -> None:
    """Fail before any work if the folder ``out`` cannot be written: not a link or a file, not
    a non-empty folder unless ``overwrite``, and then only a folder that is an artifact of ours
    of the same ``kind`` (its ``format``): ``--overwrite`` never deletes a user's folder, a
    seed folder, or the run an export reads from."""
    out = Path(out)
    if out.is_symlink():
        raise InputError(f"{out}: is a symbolic link; give the folder it points to")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise InputError(f"{out}: output folder exists and is not empty")
        found = artifact_format(out)
        if found is None or (kind is not None and found != kind):
            what = f"a {found} folder" if found else "not a folder mbmarl wrote"
            want = f" ({kind})" if kind else ""
            raise InputError(f"{out}: --overwrite refused, it is {what}{want}")
    check_writable(out)


MARK = ".mbmarl-partial"  # inside every temporary folder this process made


def partial_folders(out) -> list[Path]:
    """The temporary folders :func:`atomic_folder` left for ``out`` (a killed process), newest
    first."""
    out = Path(out)
    found = [p for p in out.parent.glob(f".{out.name}.part-*")
             if not p.is_symlink() and (p / MARK).is_file()]
    return sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)


@contextmanager
def atomic_folder(out, overwrite: bool = False, reuse: Path | None = None,
                  kind: str | None = None):
    """Yield a temporary sibling folder that replaces ``out`` only when the block succeeds, so
    a half-written artifact never appears. ``out`` must not exist or be empty, unless
    ``overwrite`` (then it is replaced whole at the end, and only if it is an artifact of ours
    of ``kind``: :func:`check_folder_out`). The temporary folder is new and unique to this call
    (``.<name>.part-XXXX``, marked), so it never touches a folder it did not make. ``reuse``
    continues one that a killed process left (:func:`partial_folders`); a reused folder is
    resumable work, so an error or interrupt leaves it as it is instead of removing it."""
    out = Path(out)
    check_folder_out(out, overwrite, kind)
    made = make_parents(out)
    if reuse is not None:
        tmp = Path(reuse)
        if tmp.is_symlink() or not (tmp / MARK).is_file() or tmp.parent != out.parent:
            raise InputError(f"{tmp}: not an interrupted folder of {out.name}")
        plain_tree(tmp, owned=True)  # a link planted inside would carry our writes out of it
    else:
        try:
            tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.part-", dir=out.parent))
        except OSError as exc:
            remove_made(made)
            raise InputError(f"{out}: cannot be written ({exc.strerror})") from None
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it private; the artifact is not
        (tmp / MARK).touch()
    made_as = identity(tmp)
    try:
        yield tmp
        interrupts.check()  # an interrupted process never commits its output
        check_folder_out(out, overwrite, kind)  # what is there now may differ from the start
        if identity(tmp) != made_as:  # swapped for another folder or a link meanwhile
            raise InputError(f"{tmp}: was replaced while it was written; nothing committed")
        (tmp / MARK).unlink()
    except BaseException:
        if reuse is None and _identity_or_none(tmp) == made_as:  # only the folder we made
            shutil.rmtree(tmp, ignore_errors=True)
            remove_made(made)
        raise
    if out.is_dir():
        shutil.rmtree(out)
    os.replace(tmp, out)


def _identity_or_none(path):
    try:
        return identity(path)
    except OSError:
        return None


def check_file_out(out, overwrite: bool = False) -> None:
    """Fail before any work if the file ``out`` cannot be written: not a folder (or a link to
    one), not an existing file unless ``overwrite``, and its folder creatable."""
    out = Path(out)
    if out.is_dir():
        raise InputError(f"{out}: is a folder; give a file name")
    if out.is_symlink() and not out.exists():
        raise InputError(f"{out}: is a dangling symbolic link")
    if out.exists() and not overwrite:
        raise InputError(f"{out}: exists (pass --overwrite to replace it)")
    check_writable(out)


@contextmanager
def atomic_file(out, overwrite: bool = False):
    """Yield a new, unique temporary path beside the file ``out`` (``.<name>.part-XXXX<suffix>``,
    never a name a user's file could already have) that replaces ``out`` only when the block
    succeeds; on any error or interrupt the temporary file is removed and ``out`` is untouched."""
    out = Path(out)
    check_file_out(out, overwrite)
    made = make_parents(out)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.part-", suffix=out.suffix, dir=out.parent)
    except OSError as exc:
        remove_made(made)
        raise InputError(f"{out}: cannot be written ({exc.strerror})") from None
    os.close(fd)
    tmp = Path(tmp)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; the artifact is not
    try:
        yield tmp
        interrupts.check()
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        remove_made(made)
        raise


@contextmanager
def name_lock(folder, name: str):
    """Hold ``<folder>/.<name>.lock`` for the block; a second holder fails at once. The lock
    dies with its process (flock), so a killed run never blocks the next one."""
    import fcntl

    folder = Path(folder)
    if name in ("", ".", "..") or "/" in name or "\0" in name:
        raise InputError(f"{name!r}: not a plain name")
    check_writable(folder / name)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f".{name}.lock"
    try:  # never truncated, never through a link: the lock may only ever be a file of ours
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise InputError(f"{path}: cannot be used as a lock ({exc.strerror})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise InputError(f"{folder / name}: another process is writing this run now") from None
    try:
        yield
    finally:
        os.close(fd)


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


def write_json(path, obj, indent: int = 2) -> None:
    """``obj`` as strict JSON at ``path``, atomically: a signal during the write (a resumed
    run rewrites its config.json first thing) leaves the old file or the new, never an empty
    one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = dumps(obj, indent=indent).encode()
    write_file(path, lambda fh: fh.write(text))


def read_json_dict(path, fmt: str, what: str) -> dict:
    """Read an artifact's JSON and check its ``format``; errors name the file. Bounded
    (:func:`mbmarl.settings.bounded.load_json_file`: size, nesting, integer digits)."""
    from mbmarl.settings.bounded import load_json_file

    path = Path(path)
    check_regular(path)
    meta = load_json_file(path)
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise InputError(f"{path.parent}: not an mbmarl {what} (format {repr(got)[:80]})")
    return meta
