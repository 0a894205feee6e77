"""Issue 39's adapter cases: seeds and sizes validated as the command line validates them,
and stepping before a reset refused, in the Gymnasium, vector and PettingZoo adapters."""

from __future__ import annotations

import pytest

from mbmarl import MbmarlError
from mbmarl.adapters.gymnasium import MbmarlEnv, MbmarlVectorEnv
from mbmarl.adapters.pettingzoo import parallel_env


@pytest.fixture(scope="module")
def grid():
    return MbmarlEnv("grid", max_steps=20)


@pytest.mark.parametrize("seed", [2**32, 2**40, 2**63, 1.7, -1, True, "3"])
def test_a_seed_that_would_wrap_truncate_or_overflow_is_refused(grid, seed):
    # 2**32 and 2**40 used to repeat seed 0's episode, 1.7 was truncated, 2**63 overflowed
    with pytest.raises(MbmarlError, match=r"seed must be None or an integer in 0\.\.2\*\*31-1"):
        grid.reset(seed=seed)


def test_pettingzoo_refuses_the_negative_seed_gymnasium_refuses():
    env = parallel_env("grid", agents=2, max_steps=20)
    with pytest.raises(MbmarlError, match="seed must be"):
        env.reset(seed=-1)
    obs, _ = env.reset(seed=2**31 - 1)  # the largest seed is a seed
    assert len(obs) == 2


def test_stepping_before_reset_is_refused_in_every_adapter():
    for step in (lambda: MbmarlEnv("grid", max_steps=20).step(0),
                 lambda: MbmarlVectorEnv(2, "grid", max_steps=20).step([0, 0]),
                 lambda: parallel_env("grid", agents=2, max_steps=20).step(
                     {"agent_0": 0, "agent_1": 0})):
        with pytest.raises(MbmarlError, match=r"step\(\) before reset\(\)"):
            step()


def test_sizes_are_estimated_before_anything_is_allocated():
    # 2**31 - 1 copies used to try to allocate 32 GiB of keys; 2**30 agents the same
    with pytest.raises(MbmarlError, match="copies of the environment needs about .* GiB"):
        MbmarlVectorEnv(2**31 - 1, "grid", max_steps=20)
    with pytest.raises(MbmarlError, match="with 1,073,741,824 agents needs about"):
        parallel_env("grid", agents=2**30, max_steps=20)
    for bad in (0, -3, 2**31, 2.0, True):
        with pytest.raises(MbmarlError, match="num_envs must be an integer"):
            MbmarlVectorEnv(bad, "grid", max_steps=20)


def test_vector_seeds_that_would_pass_2_31_are_refused():
    env = MbmarlVectorEnv(4, "grid", max_steps=20)
    with pytest.raises(MbmarlError, match="seed \\+ num_envs"):
        env.reset(seed=2**31 - 2)
    obs, _ = env.reset(seed=2**31 - 4)
    assert obs.shape[0] == 4
