"""An ``.npz``'s members as its zip directory and npy headers declare them, read without
inflating anything: what every loader checks before ``np.load`` allocates. Standard library
and numpy only (the robot runtime reads its bundles with it)."""

from __future__ import annotations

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
    much before reading). Raises ``ValueError`` for more than ``max_members`` members or a bad
    header, and whatever ``zipfile`` raises for a bad zip (many types)."""
    import numpy as np
    from numpy.lib import format as npy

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
