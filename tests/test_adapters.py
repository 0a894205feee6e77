"""PettingZoo and Gymnasium views of the JAX environments: their own API tests, and identity
with the JAX episode under the same keys and actions."""

from __future__ import annotations

import gymnasium
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

import mbmarl.adapters.gymnasium  # noqa: F401  (registers the ids)
from mbmarl.adapters.gymnasium import IDS
from mbmarl.adapters.pettingzoo import parallel_env

SMALL = {"plume": {"agents": 3, "max_steps": 60}, "grid": {"agents": 3, "max_steps": 60},
         "two-region": {"max_steps": 60}}  # fmt: skip


@pytest.mark.parametrize("name", list(SMALL))
def test_pettingzoo_parallel_api(name):
    parallel_api_test(parallel_env(name, **SMALL[name]), num_cycles=1000)


@pytest.mark.parametrize("name", list(SMALL))
def test_pettingzoo_seed_determinism(name):
    parallel_seed_test(lambda: parallel_env(name, **SMALL[name]), num_cycles=200)


def test_observation_space_is_the_same_object_each_call():
    env = parallel_env("grid", agents=2)
    assert env.observation_space("agent_0") is env.observation_space("agent_0")


@pytest.mark.parametrize("env_id", list(IDS))
def test_gymnasium_env_checker(env_id):
    check_env(gymnasium.make(env_id, max_steps=50).unwrapped, skip_render_check=True)


def test_adapter_episode_equals_the_jax_episode():
    """Same seed, same actions: the PettingZoo episode is the JAX episode, step by step."""
    env = parallel_env("plume", agents=2, max_steps=40)
    jenv, params = env._s.env, env._s.env.default_params()
    rng = np.random.default_rng(0)
    actions = rng.integers(0, jenv.num_actions, (40, 2))
    obs, _ = env.reset(seed=7)
    key = jax.random.PRNGKey(7)
    key, sub = jax.random.split(key)
    jobs, state = jenv.reset(sub, params)
    np.testing.assert_array_equal(np.stack([obs["agent_0"], obs["agent_1"]]), jobs)
    for t in range(40):
        if not env.agents:
            break
        obs, rew, *_ = env.step({a: actions[t, i] for i, a in enumerate(env.possible_agents)})
        key, sub = jax.random.split(key)
        jobs, state, jrew, _, _ = jenv.step(sub, state, actions[t], params)
        for i, a in enumerate(env.possible_agents):
            if a in obs:
                np.testing.assert_array_equal(obs[a], np.asarray(jobs[i]))
                assert rew[a] == float(jrew[i])


def test_vector_env_copies_are_the_single_envs_and_autoreset_in_the_same_step():
    from mbmarl.adapters.gymnasium import MbmarlEnv, MbmarlVectorEnv

    venv = MbmarlVectorEnv(3, "grid", max_steps=6)
    obs, _ = venv.reset(seed=10)
    assert obs.shape == (3, 3) and venv.observation_space.contains(obs)
    singles = [MbmarlEnv("grid", max_steps=6) for _ in range(3)]
    sobs = np.stack([e.reset(seed=10 + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(obs, sobs)
    actions = np.random.default_rng(1).integers(0, 4, (6, 3))
    for t in range(6):
        obs, rew, term, trunc, infos = venv.step(actions[t])
        for i, e in enumerate(singles):
            o, r, te, tr, _ = e.step(actions[t, i])
            assert r == rew[i] and te == term[i] and tr == trunc[i]
            if te or tr:  # same-step autoreset: the last observation moves to infos
                np.testing.assert_array_equal(infos["final_obs"][i], o)
                assert infos["_final_obs"][i]
            else:
                np.testing.assert_array_equal(obs[i], o)
        if (term | trunc).any():  # the single envs would need a reset of their own from here
            break
    assert venv.metadata["autoreset_mode"].name == "SAME_STEP"


# ---- adapters that check and report (issue 24) -----------------------------------------------


@pytest.mark.parametrize("bad", [99, -1, 1.5, "a", np.nan, [0, 1]])
def test_gymnasium_refuses_an_action_outside_the_space(bad):
    from mbmarl.support.errors import InputError

    env = gymnasium.make("mbmarl/Grid-v0", max_steps=20)
    env.reset(seed=0)
    with pytest.raises(InputError, match="action must"):
        env.step(bad)


def test_gymnasium_reports_success_and_gives_writable_observations():
    env = gymnasium.make("mbmarl/Grid-v0", max_steps=20)
    obs, _ = env.reset(seed=0)
    obs[0] = 1.0  # a writable copy, as torch wants
    found = False
    for t in range(20):
        obs, _, term, trunc, info = env.step(t % 4)
        assert set(info) >= {"is_success", "found_source"}
        assert obs.flags.writeable
        found |= info["is_success"]
        if term or trunc:
            break
    assert isinstance(found, bool)


def test_gymnasium_ids_are_single_agent_and_render_only_to_arrays():
    from mbmarl.support.errors import InputError

    with pytest.raises(InputError, match="single-agent"):
        gymnasium.make("mbmarl/Plume-v0", agents=2)
    from mbmarl.adapters.gymnasium import MbmarlEnv

    # (gymnasium.make turns "human" into rgb_array frames shown by its HumanRendering)
    with pytest.raises(InputError, match="'human' is not offered"):
        MbmarlEnv("grid", render_mode="human")
    with pytest.raises(InputError, match="unknown render_mode 'ansi'"):
        gymnasium.make("mbmarl/Grid-v0", render_mode="ansi")


def test_make_vec_reaches_the_jax_vector_env():
    from mbmarl.adapters.gymnasium import MbmarlVectorEnv
    from mbmarl.support.errors import InputError

    v = gymnasium.make_vec("mbmarl/Grid-v0", num_envs=3, vectorization_mode="vector_entry_point",
                           max_steps=20)
    assert isinstance(v, MbmarlVectorEnv) and v.num_envs == 3
    obs, _ = v.reset(seed=0)
    assert obs.shape[0] == 3 and obs.flags.writeable
    _, _, _, _, infos = v.step(np.array([0, 1, 2]))
    assert infos["is_success"].shape == (3,)
    with pytest.raises(InputError, match="actions must be 3 integers"):
        v.step(np.array([0, 1, 9]))


@pytest.mark.parametrize("actions, why", [
    ({"agent_0": 0}, "no action for live agent"),
    ({"agent_0": 0, "agent_1": 17}, "must be in 0..3"),
    ({"agent_0": 0, "agent_1": 0, "agent_7": 1}, "unknown agent"),
])  # fmt: skip
def test_pettingzoo_refuses_bad_action_dicts_and_reports_success(actions, why):
    from mbmarl.support.errors import InputError

    env = parallel_env("grid", agents=2, max_steps=20)
    env.reset(seed=0)
    with pytest.raises(InputError, match=why):
        env.step(actions)
    *_, infos = env.step({"agent_0": 0, "agent_1": 1})
    assert infos["agent_0"]["is_success"] in (True, False)
