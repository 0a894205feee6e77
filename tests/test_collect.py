"""Phase 1: the DQN collector's dataset (layout, episode bookkeeping, determinism) and its files."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.algos.dqn import DQNConfig, collect, epsilon
from mbmarl.artifacts.data import EPISODE_KEYS, ROW_KEYS, Dataset, load_dataset, save_dataset
from mbmarl.core import loop
from mbmarl.core.nets import init_mlp, mlp_sizes
from mbmarl.envs.grid import GridEnv
from mbmarl.support.errors import InputError

EPISODES, AGENTS, MAX_STEPS = 3, 2, 30
BASE = dict(hidden=(16,), batch_size=8, learning_starts=16, buffer_size=500)


@pytest.fixture(scope="module")
def env():
    return GridEnv(num_agents=AGENTS, size=8, max_steps=MAX_STEPS)


@pytest.fixture(scope="module")
def collected(env):
    """Two compiled chunks (2 + 1 episodes), so chunk boundaries are exercised too."""
    return collect(env, DQNConfig(episodes=EPISODES, chunk=2, **BASE))


@pytest.fixture(scope="module")
def ds(collected) -> Dataset:
    return collected[0]


@pytest.fixture(scope="module")
def one_chunk_runs(env):
    """Seed 0 twice and seed 1, each as one compiled chunk of all episodes."""
    runs = {}
    for name, seed in (("a", 0), ("b", 0), ("other", 1)):
        runs[name] = collect(env, DQNConfig(episodes=EPISODES, chunk=EPISODES, **BASE), seed=seed)
    return runs


@pytest.fixture(scope="module")
def short_random():
    """Uniform random actions with a 4-step limit: many agent-episodes are truncated."""
    env = GridEnv(num_agents=AGENTS, size=8, max_steps=4)
    cfg = DQNConfig(episodes=8, policy="random", chunk=8, **BASE)
    return env, cfg, *collect(env, cfg)


def _init_q(env, seed=0):
    """The collector's initial Q-network (its init key is the first of its stream's keys)."""
    k_init, _ = loop.run_keys(loop.phase_key(seed, "collect"), 1)
    return init_mlp(k_init, mlp_sizes(env.obs_dim, BASE["hidden"], env.num_actions),
                    env.obs_scale())


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


# ---- layout ----------------------------------------------------------------------------------


def test_arrays_and_dtypes(ds, env):
    t = len(ds)
    assert t > 0
    for k in ROW_KEYS:
        assert len(ds[k]) == t, k
    assert ds["obs"].shape == (t, env.obs_dim) and ds["next_obs"].shape == (t, env.obs_dim)
    assert ds["obs"].dtype == np.float32 and ds["actions"].dtype == np.int32
    assert ds["terminals"].dtype == bool and ds["truncations"].dtype == bool
    assert ((ds["actions"] >= 0) & (ds["actions"] < env.num_actions)).all()
    assert ds.meta["num_actions"] == env.num_actions and ds.num_actions == env.num_actions
    assert ds.meta["agents"] == AGENTS and ds.meta["episodes"] == EPISODES
    np.testing.assert_allclose(ds.obs_scale, env.obs_scale())


def test_rows_sorted_by_episode_agent_step(ds):
    key = np.stack([ds["episode"], ds["agent"], ds["step"]], axis=1).astype(np.int64)
    order = np.lexsort((key[:, 2], key[:, 1], key[:, 0]))
    np.testing.assert_array_equal(order, np.arange(len(ds)))
    # and no (episode, agent, step) appears twice
    assert len({tuple(r) for r in key.tolist()}) == len(ds)


def test_agent_and_episode_in_range(ds):
    assert ds["agent"].min() >= 0 and ds["agent"].max() < AGENTS
    assert ds["episode"].min() >= 0 and ds["episode"].max() < EPISODES
    # the second compiled chunk continues the episode numbering
    assert EPISODES - 1 in set(ds["episode"].tolist())


def test_every_agent_episode_is_a_consecutive_chain(ds):
    seen = set()
    for ep, agent, sl in ds.trajectories():
        assert (ep, agent) not in seen  # one block per agent-episode
        seen.add((ep, agent))
        obs, nxt, step = ds["obs"][sl], ds["next_obs"][sl], ds["step"][sl]
        np.testing.assert_array_equal(nxt[:-1], obs[1:])
        np.testing.assert_array_equal(step, np.arange(len(step)))
        assert len(step) <= MAX_STEPS
    assert seen == {(e, a) for e in range(EPISODES) for a in range(AGENTS)}


def _check_episode_ends(ds, max_steps):
    for _, _, sl in ds.trajectories():
        end = ds["terminals"][sl] | ds["truncations"][sl]
        assert end[-1], "an agent-episode's last row must end it"
        assert not end[:-1].any(), "no row before the last may end the agent-episode"
        assert not (ds["terminals"][sl] & ds["truncations"][sl]).any()
        if ds["truncations"][sl][-1]:
            assert ds["step"][sl][-1] == max_steps - 1  # cut by the step limit


def test_every_agent_episode_ends_exactly_at_its_last_row(ds):
    _check_episode_ends(ds, MAX_STEPS)


def test_truncation_at_the_step_limit(short_random):
    env, _, ds, _ = short_random
    _check_episode_ends(ds, env.max_steps)
    assert ds["truncations"].any()  # 4 steps from the start cells: some agents survive
    assert ds["terminals"].any()


def test_episode_summaries_match_rows(ds):
    for k in EPISODE_KEYS:
        assert k in ds.arrays
    assert ds["episode_returns"].shape == (EPISODES, AGENTS)
    assert ds["episode_steps"].shape == (EPISODES, AGENTS)
    assert ds["episode_avg_reward"].shape == (EPISODES,)
    for ep, agent, sl in ds.trajectories():
        assert ds["episode_returns"][ep, agent] == pytest.approx(
            float(ds["rewards"][sl].sum()), abs=1e-4
        )
        assert ds["episode_steps"][ep, agent] == sl.stop - sl.start
    np.testing.assert_allclose(
        ds["episode_avg_reward"],
        ds["episode_returns"].sum(1) / ds["episode_steps"].sum(1),
        rtol=1e-5,
    )
    assert ds.meta["mean_return"] == pytest.approx(float(ds["episode_returns"].mean()), rel=1e-5)


def test_success_flags_match_terminal_rewards(ds, short_random):
    for d in (ds, short_random[2]):
        for ep, agent, sl in d.trajectories():
            # the goal gives reward 1, the wall -10: a terminal row is one or the other
            last_r = float(d["rewards"][sl][-1])
            if d["terminals"][sl][-1]:
                assert last_r in (1.0, -10.0)
                assert bool(d["episode_success"][ep, agent]) == (last_r == 1.0)
            else:
                assert not d["episode_success"][ep, agent]


# ---- determinism and learning ----------------------------------------------------------------


def test_same_seed_gives_identical_arrays(one_chunk_runs, ds):
    a, b = one_chunk_runs["a"][0], one_chunk_runs["b"][0]
    assert set(a.arrays) == set(b.arrays)
    for k in a.arrays:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for x, y in zip(_leaves(one_chunk_runs["a"][1]), _leaves(one_chunk_runs["b"][1]), strict=True):
        np.testing.assert_array_equal(x, y)
    # how the episodes are split into compiled chunks does not change the data
    for k in a.arrays:
        np.testing.assert_array_equal(a[k], ds[k], err_msg=k)


def test_different_seed_gives_different_data(one_chunk_runs):
    a, other = one_chunk_runs["a"][0], one_chunk_runs["other"][0]
    assert len(a) != len(other) or not np.array_equal(a["obs"], other["obs"])
    assert other.meta["seed"] == 1 and a.meta["seed"] == 0


def test_dqn_changes_its_q_params(collected, env):
    _, params = collected
    init = _init_q(env)
    assert [x.shape for x in _leaves(params)] == [x.shape for x in _leaves(init)]
    changed = [not np.array_equal(x, y) for x, y in zip(_leaves(params), _leaves(init),
                                                          strict=True)]
    assert any(changed)


def test_random_policy_collects_without_learning(short_random):
    env, cfg, ds, params = short_random
    assert ds.meta["policy"] == "random"
    assert len(ds) > 0
    for x, y in zip(_leaves(params), _leaves(_init_q(env)), strict=True):
        np.testing.assert_array_equal(x, y)  # the Q-network is never trained
    # all four actions are used by a uniform policy
    assert set(ds["actions"].tolist()) == set(range(env.num_actions))


def test_invalid_config_is_rejected(env):
    for bad in (dict(policy="greedy"), dict(episodes=0), dict(batch_size=600),
                dict(eps_decay_frac=0.0), dict(hidden=())):
        with pytest.raises(InputError):
            collect(env, DQNConfig(**{**BASE, "episodes": 1, **bad}))


# ---- epsilon schedule ------------------------------------------------------------------------


@pytest.mark.parametrize("frac", [0.5, 0.2, 1.0])
def test_epsilon_schedule(frac):
    cfg = DQNConfig(eps_start=0.9, eps_end=0.1, eps_decay_frac=frac)
    total = 1000
    assert float(epsilon(cfg, 0, total)) == pytest.approx(0.9)
    end = int(frac * total)
    assert float(epsilon(cfg, end, total)) == pytest.approx(0.1, abs=1e-6)
    assert float(epsilon(cfg, total, total)) == pytest.approx(0.1, abs=1e-6)
    assert float(epsilon(cfg, end // 2, total)) == pytest.approx(0.5, abs=1e-6)  # linear
    eps = np.asarray(epsilon(cfg, jnp.arange(total + 1), total))
    assert (np.diff(eps) <= 1e-7).all()  # monotone non-increasing
    assert (eps[end:] == pytest.approx(0.1, abs=1e-6))
    assert (eps[:end] > 0.1).all()


# ---- files -----------------------------------------------------------------------------------


def test_save_load_round_trip_is_exact(ds, tmp_path):
    out = save_dataset(ds, tmp_path / "ds")
    assert sorted(p.name for p in out.iterdir()) == ["metadata.json", "transitions.npz"]
    assert not (tmp_path / "ds.part").exists()
    back = load_dataset(out)
    assert set(back.arrays) == set(ds.arrays)
    for k, v in ds.arrays.items():
        assert back[k].dtype == v.dtype, k
        np.testing.assert_array_equal(back[k], v, err_msg=k)
    expected_meta = json.loads(json.dumps(ds.meta))
    assert {k: back.meta[k] for k in expected_meta} == expected_meta
    assert back.meta["format"] == "mbmarl.dataset" and back.meta["transitions"] == len(ds)
    assert back.num_actions == ds.num_actions
    np.testing.assert_array_equal(back.obs_scale, ds.obs_scale)


def test_save_into_an_empty_existing_folder(ds, tmp_path):
    (tmp_path / "empty").mkdir()
    back = load_dataset(save_dataset(ds, tmp_path / "empty"))
    assert set(back.arrays) == set(ds.arrays)
    for k, v in ds.arrays.items():
        np.testing.assert_array_equal(back[k], v, err_msg=k)


def test_save_into_non_empty_folder_raises_and_leaves_it_alone(ds, tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(InputError):
        save_dataset(ds, out)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    assert (out / "keep.txt").read_text() == "mine"


@pytest.fixture
def saved(ds, tmp_path):
    return save_dataset(ds, tmp_path / "saved")


@pytest.mark.parametrize(
    "text", ["{not json", "", "\xff\xfe garbage", '{"format": "something.else", "version": 1}',
             '{"format": "mbmarl.dataset", "version": 99}']
)
def test_load_rejects_corrupt_metadata(saved, text):
    (saved / "metadata.json").write_bytes(text.encode("latin-1"))
    with pytest.raises(InputError):
        load_dataset(saved)


@pytest.mark.parametrize(
    "text", ["[1, 2]", "null", '"mbmarl.dataset"', '{"format": "mbmarl.dataset", "version": "1"}',
             '{"format": "mbmarl.dataset", "version": null}']
)
def test_load_rejects_metadata_of_the_wrong_json_type(saved, text):
    """Valid JSON of the wrong shape is still a corrupt file: InputError, not a crash."""
    (saved / "metadata.json").write_text(text)
    with pytest.raises(InputError):
        load_dataset(saved)


@pytest.mark.parametrize("missing", ["metadata.json", "transitions.npz"])
def test_load_rejects_missing_files(saved, missing):
    (saved / missing).unlink()
    with pytest.raises(InputError):
        load_dataset(saved)


def test_load_rejects_corrupt_npz_and_missing_folder(saved, tmp_path):
    with pytest.raises(InputError):
        load_dataset(tmp_path / "nowhere")
    (saved / "transitions.npz").write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(InputError):
        load_dataset(saved)


def test_load_rejects_npz_missing_an_array(ds, saved):
    arrays = {k: v for k, v in ds.arrays.items() if k != "next_obs"}
    np.savez(saved / "transitions.npz", **arrays)
    with pytest.raises(InputError, match="next_obs"):
        load_dataset(saved)
