"""A bundle folder read as a hostile file is read: plain members inside the folder only, each
checked against its sha256 in a hashed ``bundle.json``, sizes bounded before anything is read
or inflated, one :class:`BundleError` line for anything else.

Both bundle formats read through it (:mod:`mbmarl.deploy.runtime`'s MBMARL bundle and
:mod:`mbmarl.deploy.policy_bundle`'s searchers with memory). Like the runtime it imports only the
standard library, numpy and :mod:`mbmarl.support`, so a robot needs nothing else.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from mbmarl.support.errors import InputError


class BundleError(InputError, ValueError):
    """A bundle that cannot be used (missing file, mismatched hash, wrong format, a model that
    decides nonsense): one line, wherever it is raised (the CLI's exit 2)."""


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def bundle_hash(meta: dict) -> str:
    """The bundle's identity: one hash over bundle.json's content (its ``hash`` key aside),
    which lists every file's sha256, so a change to any file or any setting shows."""
    content = {k: v for k, v in meta.items() if k != "hash"}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def unflatten(arrays: dict) -> dict:
    tree: dict = {}
    for key, val in arrays.items():
        node = tree
        *path, leaf = key.split("/")
        for part in path:
            node = node.setdefault(part, {})
        node[leaf] = val
    return listify(tree)


def listify(node):
    """Dicts keyed '0', '1', ... back to lists (the flat ``a/0/w`` keys of an ``.npz``; the
    rule of :func:`mbmarl.artifacts.treeio.listify`, kept here so that a robot needs numpy
    only; a test holds the two together)."""
    if not isinstance(node, dict):
        return node
    node = {k: listify(v) for k, v in node.items()}
    if node and all(k.isdigit() for k in node):
        return [node[str(i)] for i in range(len(node))]
    return node


MAX_META_BYTES = 16 << 20  # bundle.json: a few kB in practice
MAX_MEMBER_BYTES = 1 << 30  # any one file of a bundle, and weights.npz once inflated
MAX_DIGITS = 100  # of one integer in bundle.json, as mbmarl.settings.bounded's (a test holds
# the two together; that parser's module is not the robot's)
MAX_AGENTS = 4096  # far above any team; bounds the per-agent work a bundle.json can ask for
_HEX = frozenset("0123456789abcdef")


def whole_numbers(v: np.ndarray, lo: int, hi: int, what: str) -> np.ndarray:
    """``v`` as int64 when every entry is a whole number in ``[lo, hi]`` (a bundle stores its
    indices and sizes as floats); a :class:`BundleError` naming ``what`` otherwise."""
    if (v != np.round(v)).any() or (v < lo).any() or (v > hi).any():
        raise BundleError(f"{what} must hold whole numbers in [{lo}, {hi}]")
    return v.astype(np.int64)


def shown(name) -> str:
    """A name from bundle.json as an error shows it: quoted, escaped, at most 80 characters."""
    text = repr(name)
    return text if len(text) <= 80 else text[:77] + "..."


def _illegal(meta_path: Path, name) -> BundleError:
    # one message whatever lies (or does not lie) at that path: it reveals nothing outside
    return BundleError(f"{meta_path}: {shown(name)} is not a file of this bundle (a bundle "
                       "names only plain files inside its own folder)")


def member_path(root, name) -> Path:
    """The path of a bundle member: ``name`` must be a single plain file name (no folder, no
    ``..``, not absolute) whose resolved path stays in the bundle folder (no link out of it);
    anything else is a :class:`BundleError` that does not look at what lies there."""
    root = Path(root)
    meta_path = root / "bundle.json"
    if (not isinstance(name, str) or name in ("", ".", "..") or "/" in name or "\\" in name
            or len(name) > 255 or any(ord(c) < 32 or ord(c) == 127 for c in name)
            or name != name.strip() or Path(name).is_absolute()):
        raise _illegal(meta_path, name)
    try:
        inside = (root / name).resolve().parent == root.resolve()
    except (OSError, RuntimeError, ValueError):  # a link loop, an unreadable folder
        inside = False
    if not inside:
        raise _illegal(meta_path, name)
    return root / name


def _file_list(meta_path: Path, meta: dict) -> dict:
    files = meta.get("files")
    if not isinstance(files, dict) or "weights.npz" not in files:
        raise BundleError(f"{meta_path}: no file list with weights.npz")
    for name, digest in files.items():
        member_path(meta_path.parent, name)
        if not (isinstance(digest, str) and len(digest) == 64 and set(digest) <= _HEX):
            raise BundleError(f"{meta_path}: {name}: not a sha256 digest in the file list")
    return files


def read_listed(root: Path, files: dict, name: str, check_hash: bool = True) -> bytes:
    """The bytes of a member the file list names, checked against its hash there."""
    if name not in files:
        raise BundleError(f"{root / 'bundle.json'}: {shown(name)} is not in the bundle's "
                          "verified file list")
    data = _read_member(member_path(root, name), name)
    if check_hash and hashlib.sha256(data).hexdigest() != files[name]:
        raise BundleError(f"{root}: {name} does not match its hash in bundle.json")
    return data


def read_meta_checked(root: Path, fmt: str, version: int, verify: bool):
    """``(meta_path, meta, files)`` of a bundle folder of ``fmt``: a plain bundle.json inside
    it, of that format and version, matching its hash (``verify``), with a file list of plain
    names inside the folder."""
    meta_path = root / "bundle.json"
    if not meta_path.is_file():
        raise BundleError(f"{root}: not a bundle (no bundle.json)")
    member_path(root, "bundle.json")  # not a link out of the folder
    meta = read_meta(meta_path)
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise BundleError(f"{meta_path}: not an {fmt} file")
    if meta.get("version") != version:
        raise BundleError(f"{meta_path}: bundle version {shown(meta.get('version'))}, this "
                          f"runtime reads version {version}")
    if verify and meta.get("hash") != bundle_hash(meta):
        raise BundleError(f"{root}: bundle.json does not match its hash (edited?)")
    return meta_path, meta, _file_list(meta_path, meta)


def read_weights_checked(root: Path, meta: dict, verify: bool):
    """weights.npz as a tree of arrays, every listed file verified first (``verify``)."""
    if verify:
        verify_files(root, meta)
    weights_path = root / "weights.npz"
    data = read_listed(root, meta["files"], "weights.npz", verify)
    arrays = _read_weights(weights_path, data)
    try:
        return unflatten(arrays)
    except (AttributeError, KeyError, IndexError, TypeError, ValueError) as exc:
        raise BundleError(f"{weights_path}: malformed array names ({exc})") from None


def read_meta(meta_path: Path):
    try:
        if meta_path.stat().st_size > MAX_META_BYTES:
            raise BundleError(f"{meta_path}: larger than {MAX_META_BYTES >> 20} MiB; not a "
                              "bundle.json")
        return json.loads(meta_path.read_text(encoding="utf-8"), parse_int=_whole)
    except RecursionError:  # json's scanner refuses deep nesting itself, before the stack ends
        raise BundleError(f"{meta_path}: refused: nested too deep") from None
    except _Digits as exc:
        raise BundleError(f"{meta_path}: refused: {exc}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(f"{meta_path}: unreadable ({exc.__class__.__name__})") from None


class _Digits(ValueError):
    pass


def _whole(text: str) -> int:
    # Python refuses to convert 4300 digits with a ValueError of its own; ours have 10
    if len(text.lstrip("-")) > MAX_DIGITS:
        raise _Digits(f"an integer of {len(text.lstrip('-')):,} digits, more than {MAX_DIGITS}")
    return int(text)


def _read_member(path: Path, name: str) -> bytes:
    if not path.is_file():  # also no FIFO or device that would block or never end
        raise BundleError(f"{path.parent}: {name} is missing")
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_MEMBER_BYTES + 1)
    except OSError as exc:
        raise BundleError(f"{path}: unreadable ({exc.strerror or exc.__class__.__name__})"
                          ) from None
    if len(data) > MAX_MEMBER_BYTES:
        raise BundleError(f"{path}: larger than {MAX_MEMBER_BYTES >> 20} MiB, the most a "
                          "bundle file may be")
    return data


def _read_weights(path: Path, data: bytes) -> dict:
    """weights.npz's arrays, refused before inflating when it declares more than a bundle may
    hold (a small file can hide a huge member)."""
    import io

    from mbmarl.support.npz import npz_members

    try:
        members = npz_members(io.BytesIO(data))
        total = sum(max(m.file_size, m.nbytes) for m in members)
        if total > MAX_MEMBER_BYTES:
            raise BundleError(f"{path}: declares {total:,} bytes uncompressed, more than the "
                              f"{MAX_MEMBER_BYTES:,} a bundle's weights may take")
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            return {k: _real(path, k, npz[k]) for k in npz.files}
    except BundleError:
        raise
    except Exception as exc:  # zip and npy errors come in many types
        raise BundleError(f"{path}: unreadable ({exc.__class__.__name__})") from None


def _real(path: Path, key: str, array) -> np.ndarray:
    """An array of the bundle as float32: real floats (a complex, integer or text array is not
    what the exporter writes), every one finite in float32."""
    if array.dtype.kind != "f":
        raise BundleError(f"{path}: {shown(key)} holds {array.dtype} values, not real floats")
    with np.errstate(over="ignore"):  # beyond float32's range: inf, refused just below
        out = np.asarray(array, np.float32)
    if not np.isfinite(out).all():
        raise BundleError(f"{path}: {shown(key)} holds NaN or inf (or numbers beyond float32)")
    return out


def verify_files(root: Path, meta: dict) -> None:
    """Every listed file against its sha256 (``meta`` already checked: its hash, and every
    name a plain file inside the bundle, by ``read_meta_checked``)."""
    for name, digest in meta["files"].items():
        path = member_path(root, name)
        if not path.is_file():
            raise BundleError(f"{root}: {name} is missing")
        try:
            if path.stat().st_size > MAX_MEMBER_BYTES:
                raise BundleError(f"{path}: larger than {MAX_MEMBER_BYTES >> 20} MiB, the most "
                                  "a bundle file may be")
            ok = sha256_file(path) == digest
        except OSError as exc:
            raise BundleError(f"{path}: unreadable ({exc.strerror or exc.__class__.__name__})"
                              ) from None
        if not ok:
            raise BundleError(f"{root}: {name} does not match its hash in bundle.json")
