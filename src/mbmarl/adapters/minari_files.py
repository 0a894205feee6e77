"""How an mbmarl data set lies under Minari's root (:mod:`mbmarl.adapters.minari` exports and
imports it): the dataset ids, the root for the duration of a call, the extra arrays beside the
rows, and moving a finished export into place without touching what mbmarl did not write."""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from minari.dataset.minari_dataset import parse_dataset_id

from mbmarl.artifacts.data import ROW_KEYS
from mbmarl.artifacts.files import plain_tree
from mbmarl.support.errors import InputError

ENV_VAR = "MINARI_DATASETS_PATH"
FORMAT = "mbmarl.minari"
LAYOUT = 1
_NAMESPACE_FILE = "namespace_metadata.json"
_VERSION_SUFFIX = re.compile(r"-v\d+$")


def default_dataset_id(meta: dict) -> str:
    """``mbmarl/<env name>-<policy>-v0`` from a dataset's meta, made Minari-safe."""
    env = meta.get("env")
    env_name = env.get("name") if isinstance(env, dict) else env
    parts = [str(p) for p in (env_name, meta.get("policy")) if p not in (None, "")]
    name = re.sub(r"[^A-Za-z0-9_]+", "-", "-".join(parts)).strip("-").lower() or "dataset"
    return f"mbmarl/{name}-v0"


def check_dataset_id(dataset_id) -> str:
    """Return ``dataset_id`` if Minari accepts it, else raise :class:`InputError`."""
    hint = "expected (namespace/)name-v<N>, e.g. mbmarl/plume-dqn-v0"
    if (
        not isinstance(dataset_id, str)
        or not _VERSION_SUFFIX.search(dataset_id)
        or "//" in dataset_id
    ):
        raise InputError(f"bad Minari dataset id {dataset_id!r}: {hint}")
    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):
        raise InputError(f"bad Minari dataset id {dataset_id!r}: {hint}") from None
    return dataset_id


@contextmanager
def _datasets_root(root: Path) -> Iterator[None]:
    """Point Minari at ``root`` for the duration of the block, then restore the variable."""
    old = os.environ.get(ENV_VAR)
    os.environ[ENV_VAR] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(ENV_VAR, None)
        else:
            os.environ[ENV_VAR] = old


def _encode_extra(arrays: dict) -> dict:
    out = {}
    for k, v in arrays.items():
        if k in ROW_KEYS:
            continue
        v = np.asarray(v)
        if v.dtype.kind not in "biuf":
            raise InputError(f"dataset array {k!r} has dtype {v.dtype}, cannot export it")
        out[k] = {"dtype": v.dtype.str, "shape": list(v.shape), "data": v.tolist()}
    return out


def _decode_extra(spec: dict) -> dict:
    return {
        k: np.asarray(s["data"], np.dtype(s["dtype"])).reshape(s["shape"]) for k, s in spec.items()
    }


def _check_ours(target: Path, dataset_id: str) -> None:
    """Refuse to replace anything but a Minari dataset that mbmarl wrote."""
    meta = target / "data" / "metadata.json"
    try:
        doc = json.loads(meta.read_text()) if meta.is_file() and not target.is_symlink() else {}
    except (OSError, ValueError):
        doc = {}
    if doc.get("mbmarl_format") != FORMAT:
        raise InputError(f"{target}: not a Minari dataset mbmarl wrote; --overwrite refused "
                          "(it is left as it was)")


def check_plain_path(root: Path, dataset_id: str) -> None:
    """Refuse a dataset id whose folders under ``root`` (its namespaces, the dataset itself) or
    namespace files are symbolic links, or whose dataset folder holds anything but regular
    files and folders: Minari would read and mbmarl write through them (and a FIFO would block
    a read for ever)."""
    parts = dataset_id.split("/")
    node = root
    for i, part in enumerate(parts):
        node = node / part
        for p in [node] + ([node / _NAMESPACE_FILE] if i < len(parts) - 1 else []):
            if p.is_symlink():
                raise InputError(f"{p}: is a symbolic link; Minari dataset {dataset_id} is "
                                  "not read or written through it")
        if not node.is_dir():
            return
    plain_tree(node)


def _move_into_place(tmp: Path, out: Path, dataset_id: str, replace: bool = False) -> None:
    """Create missing namespace folders (with Minari's metadata file), then rename the dataset."""
    namespace = parse_dataset_id(dataset_id)[0]
    parts = namespace.split("/") if namespace else []
    created = []
    check_plain_path(out, dataset_id)  # again: what is there may differ from the start
    try:
        for i in range(len(parts)):
            rel = Path(*parts[: i + 1])
            dst = out / rel
            if (dst / "data").exists():
                raise InputError(f"{dst}: is a Minari dataset, cannot be a namespace")
            if not dst.exists():
                dst.mkdir()
                created.append(dst)
            src_meta = tmp / rel / _NAMESPACE_FILE
            if not os.path.lexists(dst / _NAMESPACE_FILE) and src_meta.exists():
                shutil.copyfile(src_meta, dst / _NAMESPACE_FILE)
        target = out / dataset_id
        if target.exists() and not replace:
            raise InputError(f"{target}: Minari dataset {dataset_id} already exists")
        if target.exists():  # checked as ours before any work; swapped in, then the old removed
            old = Path(tempfile.mkdtemp(prefix=".mbmarl-minari-old-", dir=out))
            os.rename(target, old / "d")
            os.rename(tmp / dataset_id, target)
            shutil.rmtree(old, ignore_errors=True)
            return
        os.rename(tmp / dataset_id, target)
    except BaseException:
        for d in reversed(created):
            shutil.rmtree(d, ignore_errors=True)
        raise
