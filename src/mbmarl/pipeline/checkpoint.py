"""Checkpoints of online training, inside a run's temporary folder, so a killed run resumes
(``mbmarl run --resume NAME``) and computes exactly what an uninterrupted one does.

A checkpoint holds a learner's carries (parameters, optimizer states, buffers, counters: every
leaf, stacked over seeds), its per-episode metrics so far and the number of episodes done. The
random keys need no saving: every episode's key is derived from the seed's stream and the
episode index (:func:`mbmarl.core.loop.phase_key`).

``MBMARL_CRASH_AFTER_CHECKPOINT=<algorithm>:<episodes>`` kills the process with SIGKILL right
after that checkpoint is written: how the resume test crashes a run at a known point.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import jax
import numpy as np

from mbmarl.core import loop
from mbmarl.support.errors import MbmarlError

CRASH_VAR = "MBMARL_CRASH_AFTER_CHECKPOINT"


def save(path: Path, name: str, carries, parts, done: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree_util.tree_leaves(jax.device_get(carries))
    arrays = {f"carry_{i:05d}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays.update({f"metric_{k}": np.asarray(v) for k, v in loop.join(parts).items()})
    arrays["done"] = np.asarray(done)
    tmp = path.with_name(path.name + ".part.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    if os.environ.get(CRASH_VAR) == f"{name}:{done}":
        os.kill(os.getpid(), signal.SIGKILL)


def load(path: Path, like):
    """``(carries, [metrics so far], done)``; ``like``: the carries' structure and shapes."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # zip and npy errors come in many types
        raise MbmarlError(f"{path}: unreadable checkpoint ({exc.__class__.__name__})") from None
    wanted, treedef = jax.tree_util.tree_flatten(like)
    leaves = [arrays.get(f"carry_{i:05d}") for i in range(len(wanted))]
    for got, want in zip(leaves, wanted, strict=True):
        if got is None or got.shape != want.shape or got.dtype != want.dtype:
            raise MbmarlError(f"{path}: checkpoint does not fit this run's learner")
    metrics = {k[len("metric_") :]: v for k, v in arrays.items() if k.startswith("metric_")}
    carries = jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(x) for x in leaves])
    return carries, [metrics], int(arrays["done"])
