"""Checkpoints of online training, inside a run's temporary folder, so a killed run resumes
(``mbmarl run --resume NAME``) and computes exactly what an uninterrupted one does.

A checkpoint holds a learner's carries (parameters, optimizer states, buffers, counters: every
leaf, stacked over seeds), its per-episode metrics so far and the number of episodes done. The
random keys need no saving: every episode's key is derived from the seed's stream and the
episode index (:func:`mbmarl.core.loop.phase_key`). A checkpoint is replaced only by a newer
one that was written whole and read back (:func:`save`); one that is read is checked against
the run's learner, its episode count and its metrics' shapes (:func:`load`).

``MBMARL_CRASH_AFTER_CHECKPOINT=<algorithm>:<episodes>`` kills the process with SIGKILL right
after that checkpoint is written: how the resume test crashes a run at a known point.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import jax
import numpy as np

from mbmarl.artifacts.files import open_regular, plain_dir, write_file
from mbmarl.artifacts.treeio import read_npz
from mbmarl.core import loop
from mbmarl.support.errors import InputError
from mbmarl.support.npz import npz_members

CRASH_VAR = "MBMARL_CRASH_AFTER_CHECKPOINT"


def save(path: Path, name: str, carries, parts, done: int) -> None:
    """Write the checkpoint of ``done`` episodes over the one at ``path``, which must hold
    fewer (a resume never goes back); the new file is read back before it replaces the old."""
    plain_dir(path.parent)
    before = _stored_done(path) if path.is_file() else 0
    if done <= before:
        raise InputError(f"{path}: holds {before} episodes; not replaced by {done}")
    leaves = jax.tree_util.tree_leaves(jax.device_get(carries))
    arrays = {f"carry_{i:05d}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays.update({f"metric_{k}": np.asarray(v) for k, v in loop.join(parts).items()})
    arrays["done"] = np.asarray(done)
    shapes = {f"{k}.npy": v.shape for k, v in arrays.items()}

    def verify(tmp):  # its directory and headers (cheap: nothing else is read back)
        try:
            got = {m.name: m.shape for m in npz_members(tmp)}
        except Exception:  # zip and npy errors come in many types
            got = None
        if got != shapes or _stored_done(tmp) != done:
            raise InputError(f"{path}: the checkpoint read back is not the one written")

    write_file(path, lambda fh: np.savez(fh, **arrays), verify)
    if os.environ.get(CRASH_VAR) == f"{name}:{done}":
        os.kill(os.getpid(), signal.SIGKILL)


def _done(arrays: dict, path, episodes: int | None = None) -> int:
    """The checkpoint's episode count: one whole number, 1..``episodes``."""
    d = arrays.get("done")
    if d is None or d.shape != () or d.dtype.kind not in "iu" or not (
        1 <= int(d) <= (episodes if episodes is not None else np.iinfo(np.int32).max)
    ):
        shown = "none" if d is None else np.array2string(d, threshold=4)[:40]
        most = episodes if episodes is not None else "2**31-1"
        raise InputError(f"{path}: damaged checkpoint (done {shown}, not one count of "
                          f"1..{most} episodes)")
    return int(d)


def _stored_done(path) -> int:
    """The episode count of the checkpoint at ``path``, read alone (not its arrays)."""
    with open_regular(path) as fh:
        try:
            with np.load(fh, allow_pickle=False) as z:
                arrays = {"done": z["done"]} if "done" in z.files else {}
        except Exception as exc:  # zip and npy errors come in many types
            raise InputError(f"{path}: unreadable checkpoint ({exc.__class__.__name__})") from None
    return _done(arrays, path)


def load(path: Path, like, episodes: int, metrics_like):
    """``(carries, [metrics so far], done)``; ``like``: the carries' structure and shapes;
    ``episodes``: the run's online episodes; ``metrics_like``: ``{metric: (shape, dtype)}``
    of one chunk's metrics, shapes ``[seeds, episodes of the chunk, ...]``."""
    arrays = read_npz(path, "checkpoint")
    done = _done(arrays, path, episodes)
    wanted, treedef = jax.tree_util.tree_flatten(like)
    leaves = [arrays.get(f"carry_{i:05d}") for i in range(len(wanted))]
    for got, want in zip(leaves, wanted, strict=True):
        if got is None or got.shape != want.shape or got.dtype != want.dtype:
            raise InputError(f"{path}: checkpoint does not fit this run's learner")
    metrics = {k[len("metric_") :]: v for k, v in arrays.items() if k.startswith("metric_")}
    if metrics.keys() != metrics_like.keys():
        raise InputError(f"{path}: damaged checkpoint (metrics {sorted(metrics)[:8]}, not "
                          f"{sorted(metrics_like)[:8]})")
    for k, (shape, dtype) in metrics_like.items():
        want = (shape[0], done, *shape[2:])
        if metrics[k].shape != want or metrics[k].dtype != dtype:
            raise InputError(f"{path}: damaged checkpoint (metric {k!r} is {metrics[k].dtype} "
                              f"{list(metrics[k].shape)}, not {np.dtype(dtype)} {list(want)})")
    carries = jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(x) for x in leaves])
    return carries, [metrics], done


def kept(path: Path, compute, kind: str, fits=lambda got: True):
    """``compute()``, kept at ``path`` beside the checkpoints so that a resumed run (a killed
    ``mbmarl run``, a study's cell cut off by the end of a session) does not compute it again:
    a controller's episodes that train nothing (``kind`` "npz": a flat dict of arrays) or its
    evaluation rows ("json"). The work is deterministic (each episode's key comes from the
    seed's stream), so the copy is what a rerun would compute; a file that cannot be read as
    one, or that does not ``fits``, is computed again and replaced."""
    from mbmarl.artifacts.folders import dumps
    from mbmarl.settings.bounded import load_json_file

    if path.is_file() and not path.is_symlink():
        try:
            got = read_npz(path, "kept episodes") if kind == "npz" else load_json_file(path)
            if fits(got):
                return got
        except (InputError, ValueError):
            pass
    out = compute()
    plain_dir(path.parent)
    if kind == "npz":
        arrays = {k: np.asarray(v) for k, v in out.items()}
        write_file(path, lambda fh: np.savez(fh, **arrays))
    else:
        text = dumps(out).encode()
        write_file(path, lambda fh: fh.write(text))
    return out
