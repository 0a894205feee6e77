"""Issue 39's adapter cases: seeds and sizes validated as the command line validates them,
and stepping before a reset refused, in the Gymnasium, vector and PettingZoo adapters."""

from __future__ import annotations

import numpy as np
import pytest

from mbmarl import InputError
from mbmarl.adapters.gymnasium import MbmarlEnv, MbmarlVectorEnv
from mbmarl.adapters.pettingzoo import parallel_env


@pytest.fixture(scope="module")
def grid():
    return MbmarlEnv("grid", max_steps=20)


@pytest.mark.parametrize("seed", [2**64, 1.7, -1, True, "3"])
def test_a_seed_that_would_be_truncated_or_overflow_is_refused(grid, seed):
    with pytest.raises(InputError, match=r"seed must be None or an integer in 0\.\.2\*\*64-1"):
        grid.reset(seed=seed)


def test_large_seeds_are_streams_of_their_own():
    # 2**32 and 2**40 used to wrap round to seed 0's stream, and 2**63 to overflow; below
    # 2**31 a seed's stream is PRNGKey(seed)'s, as the command line's
    import jax

    from mbmarl.adapters.common import seed_keys

    keys = np.asarray(seed_keys(2**32 - 2, 4))
    assert len({tuple(k) for k in keys}) == 4
    assert (np.asarray(seed_keys(7)[0]) == np.asarray(jax.random.PRNGKey(7))).all()
    env = MbmarlEnv("plume", max_steps=20)
    starts = {tuple(env.reset(seed=s)[0]) for s in (0, 2**32, 2**40, 2**63)}
    assert len(starts) == 4


def test_pettingzoo_refuses_the_negative_seed_gymnasium_refuses():
    env = parallel_env("grid", agents=2, max_steps=20)
    with pytest.raises(InputError, match="seed must be"):
        env.reset(seed=-1)
    obs, _ = env.reset(seed=2**31 - 1)  # the largest seed is a seed
    assert len(obs) == 2


def test_stepping_before_reset_is_refused_in_every_adapter():
    for step in (lambda: MbmarlEnv("grid", max_steps=20).step(0),
                 lambda: MbmarlVectorEnv(2, "grid", max_steps=20).step([0, 0]),
                 lambda: parallel_env("grid", agents=2, max_steps=20).step(
                     {"agent_0": 0, "agent_1": 0})):
        with pytest.raises(InputError, match=r"step\(\) before reset\(\)"):
            step()


def test_sizes_are_estimated_before_anything_is_allocated():
    # 2**31 - 1 copies used to try to allocate 32 GiB of keys; 2**30 agents the same
    with pytest.raises(InputError, match="copies of the environment needs about .* GiB"):
        MbmarlVectorEnv(2**31 - 1, "grid", max_steps=20)
    with pytest.raises(InputError, match="with 1,073,741,824 agents needs about"):
        parallel_env("grid", agents=2**30, max_steps=20)
    for bad in (0, -3, 2**31, 2.0, True):
        with pytest.raises(InputError, match="num_envs must be an integer"):
            MbmarlVectorEnv(bad, "grid", max_steps=20)


def test_vector_seeds_that_would_pass_2_64_are_refused():
    env = MbmarlVectorEnv(4, "grid", max_steps=20)
    with pytest.raises(InputError, match="seed \\+ num_envs"):
        env.reset(seed=2**64 - 2)
    obs, _ = env.reset(seed=2**64 - 4)
    assert obs.shape[0] == 4
