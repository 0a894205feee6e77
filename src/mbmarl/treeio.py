"""Pytrees of arrays (network parameters) to and from flat ``.npz`` files, numpy only.

Keys are slash-joined paths (``q/layers/0/w``); lists come back as lists. A robot runtime can
read these files without JAX.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.errors import MbmarlError
from mbmarl.runtime import listify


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


def unflatten(arrays: dict, prefix: str):
    tree: dict = {}
    for key, val in arrays.items():
        parts = key.split("/")
        if parts[0] != prefix:
            continue
        node = tree
        for p in parts[1:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = jnp.asarray(val)
    return listify(tree)


def save_trees(path, **trees) -> Path:
    """Write named pytrees of arrays to one ``.npz`` (atomically)."""
    path = Path(path)
    arrays: dict = {}
    for name, tree in trees.items():
        flatten(name, jax.device_get(tree), arrays)
    tmp = path.with_name(path.name + ".part.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    return path


def load_trees(path, *names):
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise MbmarlError(f"{path}: no such file") from None
    except Exception as exc:  # zip and npy errors come in many types
        raise MbmarlError(f"{path}: unreadable ({exc.__class__.__name__})") from None
    return tuple(unflatten(arrays, n) for n in names)
