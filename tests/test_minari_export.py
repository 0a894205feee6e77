"""Minari export: one self-contained Minari episode per agent-episode, exact round trip."""

from __future__ import annotations

import json
import os

import gymnasium as gym
import minari
import numpy as np
import pytest

from mbmarl.adapters.minari import default_dataset_id, export_minari, import_minari
from mbmarl.algos.registry import MBMARL
from mbmarl.artifacts.data import ROW_KEYS, Dataset
from mbmarl.support.errors import InputError

OBS_DIM, N_ACTIONS = 4, 6
# rows per (collection episode, agent), and how each agent-episode ends
LENGTHS = {(0, 0): 3, (0, 1): 7, (1, 0): 1, (1, 1): 5, (2, 0): 6, (2, 1): 2}
ENDS = {(0, 0): "term", (0, 1): "trunc", (1, 0): "term", (1, 1): "term", (2, 0): "trunc",
        (2, 1): "both"}
META = {"env": {"name": "plume", "num_agents": 2, "num_actions": N_ACTIONS, "obs_dim": OBS_DIM},
        "num_actions": N_ACTIONS, "obs_scale": [1.0, 2.0, 0.5, 1.0], "policy": "dqn",
        "seed": 7, "episodes": 3, "agents": 2, "collector": {"eps": 0.1, "chunk": 2}}


def _synthetic() -> Dataset:
    rng = np.random.default_rng(1234)
    cols = {k: [] for k in ROW_KEYS}
    for (ep, ag), t in LENGTHS.items():
        states = rng.normal(size=(t + 1, OBS_DIM)).astype(np.float32)
        cols["obs"].append(states[:-1])
        cols["next_obs"].append(states[1:])
        cols["actions"].append(rng.integers(0, N_ACTIONS, t))
        cols["rewards"].append(rng.normal(size=t).astype(np.float32))
        term, trunc = np.zeros(t, bool), np.zeros(t, bool)
        term[-1] = ENDS[(ep, ag)] in ("term", "both")
        trunc[-1] = ENDS[(ep, ag)] in ("trunc", "both")
        cols["terminals"].append(term)
        cols["truncations"].append(trunc)
        cols["agent"].append(np.full(t, ag))
        cols["episode"].append(np.full(t, ep))
        cols["step"].append(np.arange(t))
    arrays = {k: np.concatenate(v) for k, v in cols.items()}
    arrays["episode_returns"] = rng.normal(size=(3, 2)).astype(np.float32)
    arrays["episode_steps"] = np.array([[3, 7], [1, 5], [6, 2]], np.int32)
    arrays["episode_success"] = np.array([[True, False], [True, True], [False, True]])
    arrays["episode_avg_reward"] = rng.normal(size=3).astype(np.float32)
    return Dataset(arrays, json.loads(json.dumps(META)))


@pytest.fixture
def ds() -> Dataset:
    return _synthetic()


def test_synthetic_dataset_is_consistent(ds):
    trajs = list(ds.trajectories())
    assert [(e, a) for e, a, _ in trajs] == list(LENGTHS)
    for _, _, sl in trajs:
        assert np.array_equal(ds["next_obs"][sl][:-1], ds["obs"][sl][1:])


def test_default_id_is_valid():
    assert default_dataset_id(META) == "mbmarl/plume-dqn-v0"
    assert default_dataset_id({"env": {"name": "Plume 3D!"}, "policy": "mb.q"}) == \
        "mbmarl/plume-3d-mb-q-v0"
    assert default_dataset_id({}) == "mbmarl/dataset-v0"


def test_export_layout_and_alignment(ds, tmp_path, monkeypatch):
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    dataset_id = export_minari(ds, tmp_path)
    assert dataset_id == "mbmarl/plume-dqn-v0"
    assert "MINARI_DATASETS_PATH" not in os.environ  # restored after export
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # temp root removed

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    mds = minari.load_dataset(dataset_id)
    assert mds.observation_space == gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
    assert mds.action_space == gym.spaces.Discrete(N_ACTIONS)
    trajs = list(ds.trajectories())
    assert mds.total_episodes == len(trajs) == len(LENGTHS)
    assert mds.total_steps == len(ds)
    episodes = list(mds.iterate_episodes())
    assert len(episodes) == len(trajs)
    for mep, (ep, ag, sl) in zip(episodes, trajs, strict=True):
        t = sl.stop - sl.start
        assert len(mep) == t
        assert mep.observations.shape == (t + 1, OBS_DIM)
        assert mep.observations.dtype == np.float32
        assert np.array_equal(mep.observations[:-1], ds["obs"][sl])
        assert np.array_equal(mep.observations[1:], ds["next_obs"][sl])
        assert np.array_equal(mep.actions, ds["actions"][sl])
        assert np.array_equal(mep.rewards, ds["rewards"][sl])
        assert np.array_equal(mep.terminations, ds["terminals"][sl])
        assert np.array_equal(mep.truncations, ds["truncations"][sl])
        assert mep.terminations[-1] or mep.truncations[-1]
        assert np.array_equal(mep.infos["episode"], np.full(t + 1, ep))
        assert np.array_equal(mep.infos["agent"], np.full(t + 1, ag))
        assert np.array_equal(mep.infos["step"], np.arange(t + 1))
    ep_meta = list(mds.storage.get_episode_metadata(range(len(trajs))))
    assert [(m["collection_episode"], m["agent"]) for m in ep_meta] == list(LENGTHS)
    md = mds.storage.metadata
    assert json.loads(md["mbmarl_meta"]) == META
    assert "one Minari episode per (collection episode, agent)" in md["description"]


def test_round_trip_is_exact(ds, tmp_path, monkeypatch):
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    dataset_id = export_minari(ds, tmp_path / "root", "team/plume_test-v3")
    back = import_minari(dataset_id, tmp_path / "root")
    assert "MINARI_DATASETS_PATH" not in os.environ
    assert set(back.arrays) == set(ds.arrays)
    for k, v in ds.arrays.items():
        assert back[k].dtype == v.dtype, k
        assert back[k].shape == v.shape, k
        assert np.array_equal(back[k], v), k
    assert {k: back.meta[k] for k in ds.meta} == ds.meta
    assert back.num_actions == ds.num_actions


def test_env_var_is_restored(ds, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "elsewhere"))
    export_minari(ds, tmp_path / "root")
    import_minari("mbmarl/plume-dqn-v0", tmp_path / "root")
    assert os.environ["MINARI_DATASETS_PATH"] == str(tmp_path / "elsewhere")
    assert not (tmp_path / "elsewhere" / "mbmarl").exists()


def test_second_dataset_in_same_namespace(ds, tmp_path):
    export_minari(ds, tmp_path, "mbmarl/a-v0")
    export_minari(ds, tmp_path, "mbmarl/b-v0")
    for i in ("a", "b"):
        assert np.array_equal(import_minari(f"mbmarl/{i}-v0", tmp_path)["obs"], ds["obs"])


def test_export_twice_raises(ds, tmp_path):
    export_minari(ds, tmp_path)
    with pytest.raises(InputError, match="already exists"):
        export_minari(ds, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [MBMARL]


@pytest.mark.parametrize("bad", ["no-version", "a/x-v0", "mbmarl/with space-v0", "../up-v0",
                                 "mbmarl//x-v0", ""])
def test_bad_id_raises(ds, tmp_path, bad):
    with pytest.raises(InputError, match="bad Minari dataset id"):
        export_minari(ds, tmp_path, bad)
    assert list(tmp_path.iterdir()) == []


def test_failed_export_leaves_nothing(ds, tmp_path):
    ds.arrays["next_obs"][0] += 1.0  # breaks next_obs[t] == obs[t + 1] in the first episode
    with pytest.raises(InputError, match="next_obs"):
        export_minari(ds, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_import_missing_raises(tmp_path):
    with pytest.raises(InputError, match="no Minari dataset"):
        import_minari("mbmarl/missing-v0", tmp_path)


def _grid_dataset(tmp_path):
    from mbmarl import cli
    from mbmarl.artifacts.data import load_dataset

    out = tmp_path / "data"
    assert cli.main(["collect", "--env", "grid", "--agents", "2", "--max-steps", "10",
                     "--episodes", "2", "--hidden", "8", "--batch-size", "4",
                     "--learning-starts", "4", "--out", str(out)]) == 0
    return load_dataset(out)


def test_spaces_dtype_and_env_spec_are_the_adapters(tmp_path, monkeypatch):
    """Minari's spaces equal the Gymnasium adapter's, actions have the space's dtype, and
    recover_environment() gives the adapter's environment (issue 24)."""
    import mbmarl.adapters.gymnasium  # noqa: F401

    ds = _grid_dataset(tmp_path)
    dataset_id = export_minari(ds, tmp_path / "m")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "m"))
    data = minari.load_dataset(dataset_id)
    env = gym.make("mbmarl/Grid-v0", max_steps=10)
    assert data.observation_space == env.observation_space
    assert data.action_space == env.action_space
    ep = next(data.iterate_episodes())
    assert ep.actions.dtype == data.action_space.dtype == np.int64
    back = data.recover_environment()
    assert back.spec.id == "mbmarl/Grid-v0" and back.spec.kwargs["max_steps"] == 10
    obs, _ = back.reset(seed=0)
    assert back.observation_space.contains(obs)
    again = import_minari(dataset_id, tmp_path / "m")
    assert again.arrays["actions"].dtype == np.int32  # mbmarl's own dtype on the way back


def test_overwrite_replaces_only_an_mbmarl_export(ds, tmp_path):
    first = export_minari(ds, tmp_path)
    with pytest.raises(InputError, match="--overwrite"):
        export_minari(ds, tmp_path)
    assert export_minari(ds, tmp_path, overwrite=True) == first
    assert len(import_minari(first, tmp_path)) == len(ds)
    other = tmp_path / "someone" / "else-v0"
    (other / "data").mkdir(parents=True)
    (other / "data" / "metadata.json").write_text("{}")
    with pytest.raises(InputError, match="not a Minari dataset mbmarl wrote"):
        export_minari(ds, tmp_path, "someone/else-v0", overwrite=True)
    assert (other / "data" / "metadata.json").read_text() == "{}"
    assert not list(tmp_path.glob(".mbmarl-minari-*"))
