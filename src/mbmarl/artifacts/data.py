"""The offline dataset: a documented, versioned format loadable without the environment.

On disk a dataset is a folder:
- ``transitions.npz``: one row per agent-step, sorted by (episode, agent, step):
  ``obs [T, D] float32``, ``actions [T] int32``, ``rewards [T] float32``,
  ``next_obs [T, D] float32``, ``terminals [T] bool`` (the agent's episode ended by reaching
  the target or failing), ``truncations [T] bool`` (cut by the step limit), ``agent [T] int32``,
  ``episode [T] int32``, ``step [T] int32`` (time in the episode, from 0);
  and per collection episode ``episode_returns [E, n]``, ``episode_steps [E, n]``,
  ``episode_success [E, n]``, ``episode_avg_reward [E]`` (reward per agent per step: the
  paper's y-axis);
- ``metadata.json``: ``format`` ("mbmarl.dataset"), ``version``, environment and its parameters,
  field file and hash, collection policy and its config, seed, counts, ``obs_scale``.

Within one (episode, agent) the rows are consecutive and ``next_obs[t] == obs[t + 1]``.
A behavior acts on one agent's own state, so offline training pools all agents' rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mbmarl.artifacts.files import open_regular, write_file
from mbmarl.artifacts.folders import atomic_folder, read_json_dict, write_json
from mbmarl.settings.limits import check_memory, npz_members
from mbmarl.support.errors import INT_LIMIT, InputError

FORMAT = "mbmarl.dataset"
VERSION = 1
ROW_KEYS = (
    "obs",
    "actions",
    "rewards",
    "next_obs",
    "terminals",
    "truncations",
    "agent",
    "episode",
    "step",
)
EPISODE_KEYS = ("episode_returns", "episode_steps", "episode_success", "episode_avg_reward")
DTYPES = {
    "obs": np.float32,
    "actions": np.int32,
    "rewards": np.float32,
    "next_obs": np.float32,
    "terminals": bool,
    "truncations": bool,
    "agent": np.int32,
    "episode": np.int32,
    "step": np.int32,
}


@dataclass
class Dataset:
    arrays: dict
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        for k in ROW_KEYS:
            if k not in self.arrays:
                raise InputError(f"dataset is missing array {k!r}")
            _check_row_array(k, self.arrays[k])
            self.arrays[k] = np.asarray(self.arrays[k], DTYPES[k])
        _check_episode_arrays(self.arrays)
        t = len(self.arrays["actions"])
        bad = [k for k in ROW_KEYS if len(self.arrays[k]) != t]
        if bad:
            raise InputError(f"dataset arrays {bad} do not have {t} rows")
        for k in ("obs", "next_obs", "rewards"):
            if not np.isfinite(self.arrays[k]).all():
                raise InputError(f"dataset array {k!r} holds NaN or inf")
        a = self.arrays
        if a["obs"].ndim != 2 or a["next_obs"].shape != a["obs"].shape or t < 1:
            raise InputError("dataset obs and next_obs must be [rows, obs_dim] of the same shape")
        na = self.meta.get("num_actions")
        if na is not None and (not isinstance(na, int) or isinstance(na, bool) or na < 1):
            raise InputError(f"dataset num_actions must be a positive integer, got {na!r}")
        if ((a["actions"] < 0) | (a["actions"] >= self.num_actions)).any():
            raise InputError(f"dataset actions outside 0..{self.num_actions - 1}")
        scale = self.meta.get("obs_scale")
        if scale is not None:
            scale = np.asarray(scale, dtype=float) if _is_numbers(scale) else None
            if (
                scale is None
                or scale.shape != (self.obs_dim,)
                or not (np.isfinite(scale).all() and (scale > 0).all())
            ):
                raise InputError(
                    f"dataset obs_scale must be {self.obs_dim} positive finite numbers"
                )
        same = (a["episode"][1:] == a["episode"][:-1]) & (a["agent"][1:] == a["agent"][:-1])
        if not np.array_equal(a["obs"][1:][same], a["next_obs"][:-1][same]):
            raise InputError("dataset next_obs chain is broken (next_obs[t] != obs[t + 1])")

    def __len__(self) -> int:
        return len(self.arrays["actions"])

    def __getitem__(self, key):
        return self.arrays[key]

    @property
    def obs_dim(self) -> int:
        return int(self.arrays["obs"].shape[1])

    @property
    def num_actions(self) -> int:
        return int(self.meta.get("num_actions", int(self.arrays["actions"].max()) + 1))

    @property
    def obs_scale(self) -> np.ndarray:
        return np.asarray(self.meta.get("obs_scale", np.ones(self.obs_dim)), np.float32)

    def trajectories(self):
        """Yield (episode, agent, slice) per agent-episode, in stored order."""
        key = self.arrays["episode"].astype(np.int64) * 1_000_003 + self.arrays["agent"]
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        ends = np.r_[starts[1:], len(key)]
        for s, e in zip(starts, ends, strict=True):
            yield int(self.arrays["episode"][s]), int(self.arrays["agent"][s]), slice(s, e)


INT_KEYS = ("actions", "agent", "episode", "step")
FLAG_KEYS = ("terminals", "truncations")
EPISODE_NDIM = {"episode_returns": 2, "episode_steps": 2, "episode_success": 2,
                "episode_avg_reward": 1}


def _check_row_array(k: str, x) -> None:
    """Before conversion to its dtype: numbers, of the documented shape, integers whole and
    within int32 (indices not negative), flags 0 or 1."""
    x = np.asarray(x)
    if x.dtype.kind not in "biuf":
        raise InputError(f"dataset array {k!r} must hold numbers, got dtype {x.dtype}")
    ndim = 2 if k in ("obs", "next_obs") else 1
    if x.ndim != ndim:
        want = "[rows, obs_dim]" if ndim == 2 else "[rows]"
        raise InputError(f"dataset array {k!r} must be {want}, got shape {list(x.shape)}")
    if k not in INT_KEYS and k not in FLAG_KEYS or x.size == 0:
        return
    if x.dtype.kind == "f" and not (np.isfinite(x).all() and (x == np.round(x)).all()):
        raise InputError(f"dataset array {k!r} must hold whole numbers")
    lo, hi = (0, 1) if k in FLAG_KEYS else (-INT_LIMIT if k == "actions" else 0, INT_LIMIT - 1)
    if x.dtype.kind != "b" and (x.min() < lo or x.max() > hi):
        raise InputError(f"dataset array {k!r} holds values outside {lo}..{hi}")


def _check_episode_arrays(arrays: dict) -> None:
    """The per-episode arrays that are present: numbers, ``[E, n]`` (``episode_avg_reward``
    ``[E]``) with one E, finite."""
    shapes = {}
    for k, ndim in EPISODE_NDIM.items():
        if k not in arrays:
            continue
        x = np.asarray(arrays[k])
        if x.dtype.kind not in "biuf" or x.ndim != ndim:
            want = "[episodes, agents]" if ndim == 2 else "[episodes]"
            raise InputError(
                f"dataset array {k!r} must be numbers {want}, got {x.dtype} {list(x.shape)}"
            )
        if not np.isfinite(x).all():
            raise InputError(f"dataset array {k!r} holds NaN or inf")
        shapes[k] = x.shape
    if len({s[0] for s in shapes.values()}) > 1 or len({s for s in shapes.values()
                                                          if len(s) == 2}) > 1:
        raise InputError(f"dataset episode arrays disagree in shape: {shapes}")


def _is_numbers(x) -> bool:
    return isinstance(x, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in x
    )


def sort_rows(arrays: dict) -> dict:
    order = np.lexsort((arrays["step"], arrays["agent"], arrays["episode"]))
    return {k: (v[order] if k in ROW_KEYS else v) for k, v in arrays.items()}


def save_dataset(ds: Dataset, out) -> Path:
    """Write atomically: a half-written folder never appears under ``out``."""
    with atomic_folder(out) as tmp:
        write_file(tmp / "transitions.npz", lambda fh: np.savez_compressed(fh, **ds.arrays))
        write_json(
            tmp / "metadata.json",
            {"format": FORMAT, "version": VERSION, "transitions": len(ds), **ds.meta},
        )
    return Path(out)


MAX_ROW_BYTES = 4096  # far above any row of ours: obs and next_obs of a few numbers, flags


def _check_declared_size(data_file: Path, fh, meta: dict) -> None:
    """Refuse to decompress more than the metadata declares (a small file can hide a huge
    member); ``fh``: the data file, open."""
    declared = meta.get("transitions")
    if not _is_count(declared):
        raise InputError(f"{data_file.parent}: metadata declares no transition count")
    for k in ("episodes", "agents"):
        if k in meta and not _is_count(meta[k]):
            raise InputError(f"{data_file.parent}: metadata {k} must be a count, got "
                              f"{repr(meta[k])[:40]}")
    episodes = meta.get("episodes", 0)
    agents = meta.get("agents", 1)
    bound = (declared + episodes * agents + 1) * MAX_ROW_BYTES
    try:  # what the zip and the npy headers declare (np.load allocates that much)
        total = sum(max(m.file_size, m.nbytes) for m in npz_members(fh))
    except Exception as exc:  # zip and npy errors come in many types
        raise InputError(f"{data_file}: unreadable ({exc.__class__.__name__})") from None
    if total > bound:
        raise InputError(
            f"{data_file}: holds {total} bytes uncompressed, more than {declared} declared "
            "transitions can need"
        )
    check_memory(total, f"{data_file}")


def _is_count(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and 0 <= x < INT_LIMIT


def load_dataset(path) -> Dataset:
    path = Path(path)
    meta_file, data_file = path / "metadata.json", path / "transitions.npz"
    if not path.is_dir():
        raise InputError(f"{path}: not a dataset folder")
    if not meta_file.exists() or not data_file.exists():
        raise InputError(f"{path}: not a dataset folder (needs metadata.json, transitions.npz)")
    meta = read_json_dict(meta_file, FORMAT, "dataset")
    version = meta.get("version", 0)
    if not isinstance(version, int) or isinstance(version, bool):
        raise InputError(f"{path}: dataset version must be an integer, got {version!r}")
    if version > VERSION:
        raise InputError(f"{path}: dataset version {meta['version']} is newer than {VERSION}")
    with open_regular(data_file) as fh:  # never a link or a FIFO; read once, checked first
        _check_declared_size(data_file, fh, meta)
        try:
            fh.seek(0)
            with np.load(fh, allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        except Exception as exc:  # zip and npy errors come in many types
            raise InputError(f"{data_file}: unreadable ({exc.__class__.__name__})") from None
    try:
        ds = Dataset(arrays, meta)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    if len(ds) != meta["transitions"]:
        raise InputError(
            f"{path}: holds {len(ds)} transitions, metadata declares {meta['transitions']}"
        )
    return ds
