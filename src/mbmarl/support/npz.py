"""An ``.npz``'s members as its zip directory and npy headers declare them, read without
inflating anything: what every loader checks before ``np.load`` allocates. Standard library
and numpy only (the robot runtime reads its bundles with it)."""

from __future__ import annotations

import os
import stat
import zipfile
from typing import NamedTuple


class NpzMember(NamedTuple):
    """One member of an ``.npz`` as its zip directory and npy header declare it."""

    name: str
    file_size: int  # uncompressed bytes the zip declares
    shape: tuple | None  # the npy header's (None: not an npy array)
    nbytes: int  # bytes the array would take (shape x item size; file_size if not npy)


def npz_members(path, max_members: int = 1000) -> list[NpzMember]:
    """An ``.npz``'s members without decompressing them: each one's declared uncompressed size
    and, for an array, the shape and size its npy header declares (``np.load`` allocates that
    much before reading). ``path``: a path or a binary file. Raises ``ValueError`` for a path
    that is not a regular file (a FIFO would block the read for ever), more than
    ``max_members`` members or a bad header, and whatever ``zipfile`` raises for a bad zip
    (many types)."""
    import numpy as np
    from numpy.lib import format as npy

    if isinstance(path, str | os.PathLike):
        with open_regular(path) as fh:
            return npz_members(fh, max_members)
    out = []
    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
        if len(infos) > max_members:
            raise ValueError(f"{len(infos)} members, more than {max_members}")
        for info in infos:
            shape, nbytes = None, int(info.file_size)
            with zf.open(info) as fh:
                # np.load reads any member that starts with the npy magic as an array
                if fh.read(len(npy.MAGIC_PREFIX)) == npy.MAGIC_PREFIX:
                    version = tuple(fh.read(2))
                    if version == (1, 0):
                        shape, _, dtype = npy.read_array_header_1_0(fh)
                    elif version == (2, 0):
                        shape, _, dtype = npy.read_array_header_2_0(fh)
                    else:
                        shape, _, dtype = npy._read_array_header(fh, version)
            if shape is not None:
                count = 1
                for n in shape:
                    if int(n) < 0:
                        raise ValueError(f"negative dimension in {info.filename}")
                    count *= int(n)
                nbytes = count * np.dtype(dtype).itemsize
            out.append(NpzMember(info.filename, int(info.file_size), shape, nbytes))
    return out



def file_kind(mode: int) -> str:
    """What a file of ``st_mode`` ``mode`` is, in words (for an error line)."""
    for test, name in ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISDIR, "a folder"),
                       (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISCHR, "a device"), (stat.S_ISBLK, "a device")):
        if test(mode):
            return name
    return "a regular file" if stat.S_ISREG(mode) else "not a regular file"


def open_regular(path, follow: bool = True):
    """``path`` opened for reading (binary) if it is a regular file; ``follow=False``: never
    through a symbolic link (``OSError`` ELOOP). A FIFO, device, socket or folder raises
    ``ValueError`` saying what it is, before anything waits on it (``O_NONBLOCK``: a FIFO
    opens at once instead of waiting for a writer)."""
    flags = os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | (0 if follow else os.O_NOFOLLOW)
    fd = os.open(path, flags)
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        raise ValueError(f"{file_kind(mode)}, not a regular file")
    return os.fdopen(fd, "rb")
