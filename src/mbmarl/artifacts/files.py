"""Files and folders that are ours: written only under new, unique names (never through a
link, never over a file that was there), read only when they are regular files (never through a
link, never a FIFO that would block a read for ever), folders checked to hold nothing else."""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from pathlib import Path

from mbmarl.support import npz
from mbmarl.support.errors import InputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def identity(path) -> tuple[int, int]:
    """``(device, inode)`` of ``path`` itself (a link is not followed)."""
    st = os.lstat(path)
    return st.st_dev, st.st_ino


def open_regular(path):
    """``path`` opened for reading (binary) if it is a regular file: never through a symbolic
    link, never a FIFO, device or socket (opening or reading one can block for ever)."""
    path = Path(path)
    try:
        return npz.open_regular(path, follow=False)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except ValueError as exc:
        raise InputError(f"{path}: unreadable ({exc})") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise InputError(f"{path}: unreadable (a symbolic link, not followed)") from None
        raise InputError(f"{path}: unreadable ({exc.strerror})") from None


def check_regular(path) -> None:
    """Refuse ``path`` unless :func:`open_regular` would read it (for readers given a path)."""
    open_regular(path).close()


def plain_tree(root, owned: bool = False) -> None:
    """Refuse a folder that holds anything but regular files and folders (a symbolic link, a
    FIFO, a device, a socket), naming the first; ``owned``: every folder must also belong to
    this user (what we write in it must stay ours)."""
    root = Path(root)
    stack = [root]
    while stack:
        folder = stack.pop()
        st = os.lstat(folder)
        if not stat.S_ISDIR(st.st_mode):
            raise InputError(f"{folder}: is {npz.file_kind(st.st_mode)}, not a folder")
        if owned and st.st_uid != os.geteuid():
            raise InputError(f"{folder}: belongs to another user")
        with os.scandir(folder) as entries:
            for e in entries:
                mode = e.stat(follow_symlinks=False).st_mode
                if stat.S_ISDIR(mode):
                    stack.append(Path(e.path))
                elif not stat.S_ISREG(mode):
                    raise InputError(f"{e.path}: is {npz.file_kind(mode)}; a folder of ours holds "
                                      "regular files and folders only")


def plain_dir(path) -> Path:
    """The folder ``path``, made where missing (its parents too); one that exists must be a
    folder, not a link to one (writes under it would land wherever the link points)."""
    path = Path(path)
    try:
        os.mkdir(path, 0o777)
    except FileNotFoundError:
        plain_dir(path.parent)
        return plain_dir(path)
    except FileExistsError:
        mode = os.lstat(path).st_mode
        if not stat.S_ISDIR(mode):
            raise InputError(f"{path}: is {npz.file_kind(mode)}, not a folder; nothing written "
                              "through it") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot be made ({exc.strerror})") from None
    return path


def make_parents(path) -> list[Path]:
    """Make the missing folders above ``path``; returns those made, outermost first (so that
    a failure can remove exactly them: :func:`remove_made`)."""
    made = []
    probe = Path(path).absolute().parent
    while not probe.exists() and probe != probe.parent:
        made.append(probe)
        probe = probe.parent
    made.reverse()
    try:
        for p in made:
            p.mkdir(exist_ok=True)
    except OSError as exc:
        remove_made(made)
        raise InputError(f"{p}: cannot be made ({exc.strerror})") from None
    return made


def remove_made(made: list[Path]) -> None:
    """Remove the folders :func:`make_parents` made, innermost first, where still empty."""
    for p in reversed(made):
        with contextlib.suppress(OSError):
            p.rmdir()


def write_file(path, write, verify=None) -> Path:
    """Write the file ``path`` through ``write(binary file)``: into a new temporary file beside
    it, created exclusively under a unique name (never through a link, never a file that was
    there), renamed into place when ``write`` (and ``verify(temporary path)``, if given, which
    raises to refuse it) succeeded: a kill leaves the old file or the new one. An error names
    ``path`` and leaves no temporary file."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.part-", dir=path.parent)
    except OSError as exc:
        raise InputError(f"{path}: cannot be written ({exc.strerror})") from None
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes it private; the file is not
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        if verify is not None:
            verify(Path(tmp))
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        why = exc.strerror or exc.__class__.__name__
        raise InputError(f"{path}: cannot be written ({why})") from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path
