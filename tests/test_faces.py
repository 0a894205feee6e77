"""The faces a new user reaches first (issue 38): ``mbmarl.make``, the Gymnasium ids after
``import mbmarl`` alone, the step limit in the spec, PettingZoo's ``state()``, and the async
vector env refused with the ways that work instead of a hang."""

from __future__ import annotations

import subprocess
import sys

import gymnasium
import numpy as np
import pytest

import mbmarl
from mbmarl import InputError
from mbmarl.adapters.pettingzoo import parallel_env


def test_the_ids_work_after_import_mbmarl_alone_which_imports_neither_jax_nor_gymnasium():
    code = ("import sys, mbmarl\n"
            "assert 'gymnasium' not in sys.modules and 'jax' not in sys.modules\n"
            "import gymnasium\n"
            "env = gymnasium.make('mbmarl/Grid-v0', max_steps=7)\n"
            "print(env.spec.max_episode_steps, env.reset(seed=0)[0].shape)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["7", "(3,)"]


def test_make_gives_the_jax_environment_and_the_spec_its_step_limit():
    env = mbmarl.make("grid", agents=3, max_steps=25)
    assert env.num_agents == 3 and env.max_steps == 25
    with pytest.raises(InputError, match="scenario"):
        mbmarl.make("two-region", scenario="red")
    assert gymnasium.make("mbmarl/Grid-v0").spec.max_episode_steps == 1000
    e = gymnasium.make("mbmarl/Grid-v0", max_steps=12)
    e.reset(seed=0)
    steps = 0
    while True:  # the environment truncates itself at the spec's limit: no TimeLimit beside it
        steps += 1
        if any(e.step(2)[2:4]):
            break
    assert e.spec.max_episode_steps == 12 and steps <= 12


def test_pettingzoo_state_is_every_agents_observation():
    env = parallel_env("grid", agents=3, max_steps=20)
    with pytest.raises(InputError, match=r"state\(\) before reset\(\)"):
        env.state()
    obs, _ = env.reset(seed=4)
    state = env.state()
    assert env.state_space.contains(state)
    np.testing.assert_array_equal(state, np.concatenate([obs[a] for a in env.possible_agents]))
    obs, *_ = env.step({a: 0 for a in env.agents})
    np.testing.assert_array_equal(env.state()[:3], obs["agent_0"])


def test_an_async_vector_env_that_would_fork_is_refused_before_it_forks():
    with pytest.raises(InputError, match=r"forked process .*'context': 'spawn'"):
        gymnasium.make_vec("mbmarl/Grid-v0", num_envs=2, vectorization_mode="async")
