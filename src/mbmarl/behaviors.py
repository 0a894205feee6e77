"""The behavior-set artifact that the online phase loads.

A folder with
- ``behaviors.npz``: the n behavior Q-networks stacked on a leading axis (``q/...`` leaves), the
  shared generative model G (``g/...``) and the plain BCQ network (``bcq/...``, the ablation);
- ``behaviors.json``: ``format`` ("mbmarl.behaviors"), ``version``, ``tau``, the behaviors'
  pool indices, rewards, KLV and KL matrix, the whole pool's rewards and which models passed
  the reward filter, and provenance (dataset folder and hash, environment, configs, seed).
A behavior acts by eq. 1: argmax over the G-admitted actions of its Q-network.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mbmarl.algos.bcq import bcq_act
from mbmarl.errors import MbmarlError

FORMAT = "mbmarl.behaviors"
VERSION = 1


@dataclass
class BehaviorSet:
    q: dict  # stacked MLP params, leading axis n
    g: dict  # MLP params of G
    bcq: dict  # plain BCQ Q-network (no noise, no filter)
    info: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(jax.tree_util.tree_leaves(self.q)[0].shape[0])

    @property
    def tau(self) -> float:
        return float(self.info["tau"])

    def behavior(self, i: int) -> dict:
        return jax.tree_util.tree_map(lambda x: x[i], self.q)

    def act(self, i, obs):
        """Actions of behavior ``i`` (may be traced) for observations ``[..., D]``."""
        q_i = jax.tree_util.tree_map(lambda x: jnp.take(x, i, axis=0), self.q)
        return bcq_act(q_i, self.g, obs, self.tau)


def _flatten(prefix, tree, out):
    if isinstance(tree, dict):
        for k, v in tree.items():
            _flatten(f"{prefix}/{k}", v, out)
    elif isinstance(tree, list | tuple):
        for i, v in enumerate(tree):
            _flatten(f"{prefix}/{i}", v, out)
    else:
        out[prefix] = np.asarray(tree)
    return out


def _unflatten(arrays, prefix):
    tree: dict = {}
    for key, val in arrays.items():
        parts = key.split("/")
        if parts[0] != prefix:
            continue
        node = tree
        for p in parts[1:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = jnp.asarray(val)
    return _listify(tree)


def _listify(node):
    if not isinstance(node, dict):
        return node
    node = {k: _listify(v) for k, v in node.items()}
    if node and all(k.isdigit() for k in node):
        return [node[str(i)] for i in range(len(node))]
    return node


def save_behaviors(bs: BehaviorSet, out) -> Path:
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise MbmarlError(f"{out}: output folder exists and is not empty")
    tmp = out.with_name(out.name + ".part")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    arrays = {}
    for name in ("q", "g", "bcq"):
        _flatten(name, jax.device_get(getattr(bs, name)), arrays)
    np.savez(tmp / "behaviors.npz", **arrays)
    info = {"format": FORMAT, "version": VERSION, **bs.info}
    (tmp / "behaviors.json").write_text(json.dumps(info, indent=2, default=_jsonable))
    if out.exists():
        out.rmdir()
    os.replace(tmp, out)
    return out


def load_behaviors(path) -> BehaviorSet:
    path = Path(path)
    meta, data = path / "behaviors.json", path / "behaviors.npz"
    if not meta.exists() or not data.exists():
        raise MbmarlError(f"{path}: not a behavior set (needs behaviors.json, behaviors.npz)")
    try:
        info = json.loads(meta.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MbmarlError(f"{meta}: malformed JSON ({exc})") from None
    if info.get("format") != FORMAT:
        raise MbmarlError(f"{path}: not an mbmarl behavior set")
    try:
        with np.load(data, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except Exception as exc:  # zip and npy errors come in many types
        raise MbmarlError(f"{data}: unreadable ({exc.__class__.__name__})") from None
    return BehaviorSet(
        _unflatten(arrays, "q"), _unflatten(arrays, "g"), _unflatten(arrays, "bcq"), info
    )


def _jsonable(x):
    if isinstance(x, np.ndarray | jax.Array):
        return np.asarray(x).tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON-able: {type(x)}")
