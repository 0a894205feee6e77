"""Pytrees of arrays (network parameters) to and from flat ``.npz`` files, numpy only.

Keys are slash-joined paths (``q/layers/0/w``); lists come back as lists. A robot runtime can
read these files without JAX.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.artifacts.files import open_regular, write_file
from mbmarl.support.errors import InputError


def flatten(prefix: str, tree, out: dict) -> dict:
    if isinstance(tree, dict):
        for k, v in tree.items():
            flatten(f"{prefix}/{k}", v, out)
    elif isinstance(tree, list | tuple):
        for i, v in enumerate(tree):
            flatten(f"{prefix}/{i}", v, out)
    else:
        out[prefix] = np.asarray(tree)
    return out


def listify(node):
    """Mappings keyed ``'0', '1', ...`` back to lists, bottom up."""
    if not isinstance(node, dict):
        return node
    node = {k: listify(v) for k, v in node.items()}
    digits = bool(node) and all(k.isdigit() for k in node)
    return [node[str(i)] for i in range(len(node))] if digits else node


def unflatten(arrays: dict, prefix: str, where=""):
    """The pytree under ``prefix``; keys that clash (``a/0`` and ``a/0/w``) or lists with a
    missing item (``layers/0``, ``layers/2``) are refused, naming ``where``."""
    tree: dict = {}
    for key, val in arrays.items():
        parts = key.split("/")
        if parts[0] != prefix:
            continue
        node = tree
        for p in parts[1:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise InputError(f"{where}: array {key!r} lies under another array")
        if not isinstance(node, dict) or parts[-1] in node:
            raise InputError(f"{where}: array {key!r} clashes with another")
        node[parts[-1]] = jnp.asarray(val)
    _check_lists(tree, prefix, where)
    return listify(tree)


def _check_lists(node, path: str, where) -> None:
    """A mapping keyed by digits is a list: its keys must be exactly 0, 1, ..., k - 1."""
    stack = [(node, path)]
    while stack:
        node, path = stack.pop()
        if not isinstance(node, dict):
            continue
        keys = list(node)
        if keys and all(k.isdigit() for k in keys):
            if sorted(keys) != [str(i) for i in range(len(keys))]:
                raise InputError(f"{where}: {path} is a list with items missing "
                                  f"(has {sorted(keys, key=lambda k: (len(k), k))[:10]})")
        stack.extend((v, f"{path}/{k}") for k, v in node.items())


def save_trees(path, **trees) -> Path:
    """Write named pytrees of arrays to one ``.npz`` (atomically, under a new name: never
    through a link)."""
    arrays: dict = {}
    for name, tree in trees.items():
        flatten(name, jax.device_get(tree), arrays)
    return write_file(path, lambda fh: np.savez(fh, **arrays))


def read_npz(path, what: str = "file") -> dict:
    """The arrays of the ``.npz`` at ``path``, a regular file (no link, no FIFO: checked before
    it is read): they must be numbers (no text or objects) and their size fit in memory, checked
    from the zip directory and npy headers before anything is decompressed."""
    from mbmarl.settings.limits import check_memory, npz_members

    path = Path(path)
    with open_regular(path) as fh:
        try:  # what the zip and the npy headers declare (np.load allocates that much)
            total = sum(max(m.file_size, m.nbytes) for m in npz_members(fh))
            check_memory(total, f"{path}")
            fh.seek(0)
            with np.load(fh, allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        except InputError:
            raise
        except Exception as exc:  # zip and npy errors come in many types
            raise InputError(f"{path}: unreadable {what} ({exc.__class__.__name__})") from None
    for k, v in arrays.items():
        if v.dtype.kind not in "biuf":
            raise InputError(f"{path}: array {k!r} must hold numbers, got dtype {v.dtype}")
    return arrays


def load_trees(path, *names):
    """The named pytrees of the ``.npz`` at ``path`` (:func:`read_npz`)."""
    arrays = read_npz(path)
    return tuple(unflatten(arrays, n, path) for n in names)
