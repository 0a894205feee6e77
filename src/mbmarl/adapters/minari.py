"""Export an mbmarl offline dataset to Minari (HDF5) and read it back.

Minari's schema is single-agent, so a multi-agent collection is stored flattened:

- **One Minari episode per (collection episode, agent) pair**, in the dataset's stored order
  (sorted by collection episode, then agent). Minari episode ``i`` is the ``i``-th item of
  :meth:`mbmarl.artifacts.data.Dataset.trajectories`. Every Minari episode is self-contained: its
  observations are that agent's own states only, so nothing is shifted across episode
  boundaries (the obs/action misalignment some loaders show after the first episode
  cannot come from the data).
- For an agent-episode of ``T`` rows (``T >= 1``):

  ============================  ===========  ====================================================
  Minari field                  shape        content
  ============================  ===========  ====================================================
  ``observations``              [T+1, D] f4  ``obs`` rows, then the last row's ``next_obs``;
                                             so ``observations[:-1] == obs`` and
                                             ``observations[1:] == next_obs``
  ``actions``                   [T] i4       ``actions`` (``actions[t]`` is taken in
                                             ``observations[t]``)
  ``rewards``                   [T] f4       ``rewards``
  ``terminations``              [T] bool     ``terminals``
  ``truncations``               [T] bool     ``truncations``
  ``infos["episode"]``          [T+1] i4     the collection episode id (constant)
  ``infos["agent"]``            [T+1] i4     the agent index (constant)
  ``infos["step"]``             [T+1] i4     time of ``observations[k]`` in the collection
                                             episode: ``step`` rows, then last ``step + 1``
  ============================  ===========  ====================================================

  ``infos`` have ``T + 1`` entries like the infos Minari's own ``DataCollector`` writes (one per
  observation, the reset info first). Each Minari episode's metadata (HDF5 attributes, read with
  ``MinariDataset.storage.get_episode_metadata``) also holds ``collection_episode`` and
  ``agent``, so episodes can be selected without reading their data.
- Terminal and truncation flags are stored unchanged. Minari 0.5 does not require the last step
  of an episode to be terminal or truncated (``create_dataset_from_buffers`` does not check), so
  an agent-episode that ends with neither flag (which mbmarl collection never writes) is stored
  as it is rather than marked truncated; the round trip stays exact.
- Spaces: the Gymnasium adapter's (:mod:`mbmarl.adapters.gymnasium`):
  ``observation_space = Box(0, obs_scale, (D,), float32)`` (``Box(-inf, inf)`` for a dataset
  without ``obs_scale`` or with observations outside it), ``action_space =
  Discrete(ds.num_actions)``; actions are stored as int64, the space's dtype, and come back
  as mbmarl's int32 on import. The environment spec is the adapter's single-agent id
  (``mbmarl/Plume-v0``, ``mbmarl/Grid-v0``, ``mbmarl/TwoRegion-v0``) with the dataset's field,
  step limit and sizes as kwargs, so ``dataset.recover_environment()`` gives one agent's view
  of the environment the data came from (each Minari episode is one agent's). A dataset whose
  environment spec is unknown is stored without one.
- Dataset metadata (the ``metadata.json`` next to ``main_data.hdf5``): ``description`` is a
  human-readable summary; ``algorithm_name`` is ``meta["policy"]`` when present;
  ``mbmarl_format`` is ``"mbmarl.minari"`` and ``mbmarl_layout`` is ``1``; ``mbmarl_meta`` holds
  ``ds.meta`` as a JSON string; ``mbmarl_arrays`` holds every non-row array of the dataset
  (the per-episode ``episode_returns``, ``episode_steps``, ``episode_success``,
  ``episode_avg_reward``) as ``{"dtype", "shape", "data"}`` so they come back bit-exact.
- The dataset id defaults to ``mbmarl/<env name>-<policy>-v0`` (for example
  ``mbmarl/plume-dqn-v0``). Minari's syntax is ``(namespace/)name-v<version>``: letters,
  digits, ``_`` and ``-``; a namespace has at least two characters; the ``-v<N>`` suffix is
  required (Minari 0.5 fails on ids without it).

Writing is atomic: the dataset is built in a hidden temporary root inside ``out_dir``
(``.mbmarl-minari-*``, which Minari's listing skips) and moved into place; on any failure the
temporary root is deleted. ``MINARI_DATASETS_PATH`` is set only while Minari runs and restored
afterwards (Minari reads the dataset root from that variable, falling back to
``~/.minari/datasets``). Because it is a process-wide variable, do not export or import from
several threads at once.

Loading elsewhere::

    import os, minari
    os.environ["MINARI_DATASETS_PATH"] = "out_dir"
    data = minari.load_dataset("mbmarl/plume-dqn-v0")
    for ep in data.iterate_episodes():  # ep.infos["episode"][0], ep.infos["agent"][0]
        ...

:func:`import_minari` rebuilds the :class:`~mbmarl.artifacts.data.Dataset`: the row arrays equal the
exported ones exactly (same values and dtypes), the meta is the exported meta after a JSON round
trip (plus ``num_actions`` from the action space when the meta lacked it). A Minari dataset
not written by mbmarl imports too when its observations are a 1-D ``Box`` and its actions a
``Discrete``: each Minari episode becomes collection episode ``id`` with agent 0.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import warnings
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
from minari.data_collector import EpisodeBuffer

from mbmarl.adapters.minari_files import (  # noqa: F401 (the names, here too)
    ENV_VAR,
    FORMAT,
    LAYOUT,
    _check_ours,
    _datasets_root,
    _decode_extra,
    _encode_extra,
    _move_into_place,
    check_dataset_id,
    check_plain_path,
    default_dataset_id,
)
from mbmarl.artifacts.data import ROW_KEYS, Dataset
from mbmarl.artifacts.files import make_parents, remove_made
from mbmarl.artifacts.folders import check_writable
from mbmarl.artifacts.folders import jsonable as _jsonable
from mbmarl.settings.defaults import MAX_STEPS
from mbmarl.support.errors import InputError


def _episode_buffers(ds: Dataset) -> tuple[list[EpisodeBuffer], list[dict]]:
    a = ds.arrays
    buffers, ep_meta = [], []
    for episode, agent, sl in ds.trajectories():
        obs, nxt = a["obs"][sl], a["next_obs"][sl]
        if not np.array_equal(obs[1:], nxt[:-1]):
            raise InputError(
                f"episode {episode} agent {agent}: next_obs[t] != obs[t + 1], "
                "cannot be stored as one Minari episode"
            )
        t = len(obs)
        steps = np.append(a["step"][sl], a["step"][sl][-1] + 1).astype(np.int32)
        buffers.append(
            EpisodeBuffer(
                observations=np.concatenate([obs, nxt[-1:]]),
                actions=a["actions"][sl].astype(np.int64),  # Discrete's dtype
                rewards=a["rewards"][sl].copy(),
                terminations=a["terminals"][sl].copy(),
                truncations=a["truncations"][sl].copy(),
                infos={
                    "episode": np.full(t + 1, episode, np.int32),
                    "agent": np.full(t + 1, agent, np.int32),
                    "step": steps,
                },
            )
        )
        ep_meta.append({"collection_episode": episode, "agent": agent})
    return buffers, ep_meta


def _description(ds: Dataset) -> str:
    env = ds.meta.get("env")
    env_name = env.get("name") if isinstance(env, dict) else env
    return (
        f"mbmarl multi-agent offline dataset (env {env_name or '?'}, policy "
        f"{ds.meta.get('policy', '?')}): one Minari episode per (collection episode, agent); "
        "infos 'episode', 'agent', 'step' give the origin of each observation; "
        "metadata 'mbmarl_meta' holds the mbmarl meta as JSON. See mbmarl.adapters.minari."
    )


def _spaces(ds: Dataset):
    obs = ds.arrays["obs"]
    scale = ds.meta.get("obs_scale")
    low, high = np.full(ds.obs_dim, -np.inf, np.float32), np.full(ds.obs_dim, np.inf, np.float32)
    if scale is not None:
        s = np.asarray(scale, np.float32)
        both = np.concatenate([obs, ds.arrays["next_obs"]])
        if (both >= 0).all() and (both <= s).all():
            low, high = np.zeros(ds.obs_dim, np.float32), s
    return gym.spaces.Box(low, high, (ds.obs_dim,), np.float32), gym.spaces.Discrete(
        ds.num_actions)


def _env_spec(ds: Dataset):
    """The Gymnasium adapter's spec for the dataset's environment (``None``: unknown)."""
    import dataclasses

    from mbmarl.adapters.gymnasium import IDS  # importing it registers the ids

    spec = ds.meta.get("env_spec")
    if not isinstance(spec, dict) or not isinstance(spec.get("env"), str):
        return None
    name = spec["env"]
    kwargs = {"max_steps": spec.get("max_steps", MAX_STEPS)}
    for k in ("field", "step_size", "detection_range"):
        if spec.get(k) is not None:
            kwargs[k] = spec[k]
    if name.startswith("two-region-"):
        name, kwargs["scenario"] = "two-region", name.removeprefix("two-region-")
    gym_id = {env: i for i, env in IDS.items()}.get(name)
    if gym_id is None:
        return None
    base = gym.spec(gym_id)
    return dataclasses.replace(base, kwargs={**base.kwargs, **kwargs})


def export_minari(ds: Dataset, out_dir, dataset_id: str | None = None,
                  overwrite: bool = False) -> str:
    """Write ``ds`` as Minari dataset ``dataset_id`` under the root folder ``out_dir``.

    Returns the dataset id; load it with ``minari.load_dataset(id)`` when
    ``MINARI_DATASETS_PATH=out_dir``. See the module docstring for the layout. With
    ``overwrite`` an existing mbmarl export of the same id is replaced (only once the new one
    is complete); a Minari dataset that mbmarl did not write is never replaced.
    """
    dataset_id = check_dataset_id(default_dataset_id(ds.meta) if dataset_id is None else dataset_id)
    if len(ds) == 0:
        raise InputError("dataset is empty: nothing to export")
    a = ds.arrays
    if a["obs"].ndim != 2:
        raise InputError(f"obs must be [T, D], got shape {a['obs'].shape}")
    n_actions = ds.num_actions
    if a["actions"].min() < 0 or a["actions"].max() >= n_actions:
        raise InputError(f"actions outside 0..{n_actions - 1}")
    out = Path(out_dir).absolute()  # Minari joins a relative root onto paths under it again
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: not a folder")
    target = out / dataset_id
    check_plain_path(out, dataset_id)
    if target.exists() and not overwrite:
        raise InputError(f"{target}: Minari dataset {dataset_id} already exists (--overwrite "
                          "replaces an mbmarl export)")
    if target.exists() or target.is_symlink():
        _check_ours(target, dataset_id)
    meta_json = json.dumps(ds.meta, default=_jsonable)
    extra = _encode_extra(a)
    buffers, ep_meta = _episode_buffers(ds)

    check_writable(out / dataset_id)
    made = make_parents(out / dataset_id.split("/")[0])  # out and the folders above it
    try:
        tmp = Path(tempfile.mkdtemp(prefix=".mbmarl-minari-", dir=out))
    except OSError as exc:
        remove_made(made)
        raise InputError(f"{target}: Minari export failed ({exc.strerror})") from None
    try:
        with _datasets_root(tmp), warnings.catch_warnings():
            # Minari warns for every unset optional field (author, code_permalink, ...).
            warnings.filterwarnings("ignore", category=UserWarning, module=r"minari(\.|$)")
            obs_space, act_space = _spaces(ds)
            mds = minari.create_dataset_from_buffers(
                dataset_id,
                buffers,
                env=_env_spec(ds),
                observation_space=obs_space,
                action_space=act_space,
                algorithm_name=str(ds.meta.get("policy", "unknown")),
                description=_description(ds),
                jpeg_encoding=False,
            )
            mds.storage.update_episode_metadata(ep_meta)
            mds.storage.update_metadata(
                {
                    "mbmarl_format": FORMAT,
                    "mbmarl_layout": LAYOUT,
                    "mbmarl_meta": meta_json,
                    "mbmarl_arrays": extra,
                }
            )
        _move_into_place(tmp, out, dataset_id, replace=overwrite)
    except InputError:
        raise
    except Exception as exc:  # h5py, OS and Minari errors come in many types
        raise InputError(
            f"{target}: Minari export failed ({exc.__class__.__name__}: "
            f"{str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        remove_made(made)  # the empty ones: a failed export leaves no folder it made behind
    return dataset_id


def import_minari(dataset_id: str, root) -> Dataset:
    """Read Minari dataset ``dataset_id`` from the root folder ``root`` into a :class:`Dataset`."""
    check_dataset_id(dataset_id)
    root = Path(root).absolute()
    if not root.is_dir():
        raise InputError(f"{root}: not a folder")
    check_plain_path(root, dataset_id)
    try:
        with _datasets_root(root):
            mds = minari.load_dataset(dataset_id)
        md = mds.storage.metadata
        episodes = list(mds.iterate_episodes())
    except FileNotFoundError:
        raise InputError(f"no Minari dataset {dataset_id} under {root}") from None
    except Exception as exc:  # h5py, JSON and Minari errors come in many types
        raise InputError(
            f"{root / dataset_id}: unreadable Minari dataset ({exc.__class__.__name__})"
        ) from None
    obs_space, act_space = mds.observation_space, mds.action_space
    if not (
        isinstance(obs_space, gym.spaces.Box)
        and len(obs_space.shape) == 1
        and isinstance(act_space, gym.spaces.Discrete)
    ):
        raise InputError(
            f"{dataset_id}: needs a 1-D Box observation space and a Discrete "
            f"action space, got {obs_space} and {act_space}"
        )
    if not episodes:
        raise InputError(f"{dataset_id}: has no episodes")
    ours = md.get("mbmarl_format") == FORMAT
    if ours and md.get("mbmarl_layout", 0) > LAYOUT:
        raise InputError(f"{dataset_id}: layout {md['mbmarl_layout']} is newer than {LAYOUT}")

    parts: dict[str, list] = {k: [] for k in ROW_KEYS}
    for ep in episodes:
        t = len(ep.rewards)
        o = np.asarray(ep.observations)
        if o.shape[0] != t + 1:
            raise InputError(
                f"{dataset_id}: episode {ep.id} has {o.shape[0]} observations for {t} steps"
            )
        infos = ep.infos or {}
        parts["obs"].append(o[:-1])
        parts["next_obs"].append(o[1:])
        parts["actions"].append(np.asarray(ep.actions).reshape(t))
        parts["rewards"].append(ep.rewards)
        parts["terminals"].append(ep.terminations)
        parts["truncations"].append(ep.truncations)
        defaults = {"episode": np.full(t, ep.id), "agent": np.zeros(t), "step": np.arange(t)}
        for k, d in defaults.items():
            v = np.asarray(infos[k])[:t] if ours and k in infos else d
            if len(v) != t:
                raise InputError(f"{dataset_id}: episode {ep.id} infos[{k!r}] is too short")
            parts[k].append(v)
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    meta: dict = {}
    if ours:
        try:
            meta = json.loads(md["mbmarl_meta"])
            arrays.update(_decode_extra(md.get("mbmarl_arrays", {})))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(
                f"{dataset_id}: malformed mbmarl metadata ({exc.__class__.__name__})"
            ) from None
    else:
        meta["minari_dataset_id"] = dataset_id
    meta.setdefault("num_actions", int(act_space.n))
    return Dataset(arrays, meta)
