"""The GRU policy trained by recurrent PPO (algos/recurrent.py): the replay is the acting, GAE's
limits, masked steps change nothing, it learns an easy grid, a seed gives the same run."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbmarl.algos.recurrent import (
    RecurrentConfig,
    controller,
    gae,
    gru_step,
    init_net,
    initial_memory,
    make_recurrent,
    ppo_loss,
    replay,
)
from mbmarl.algos.registry import RECURRENT
from mbmarl.core import loop
from mbmarl.core.rollout import rollout
from mbmarl.envs.grid import GridEnv
from mbmarl.support.errors import InputError

T, N, D, A = 7, 3, 3, 4


@pytest.fixture(scope="module")
def net():
    return init_net(jax.random.PRNGKey(0), D, A, 16, np.array([6.0, 6.0, 1.0], np.float32))


def _episode(seed=1):
    rng = np.random.default_rng(seed)
    obs = jnp.asarray(rng.uniform(0, 6, (T, N, D)), jnp.float32)
    actions = jnp.asarray(rng.integers(0, A, (T, N)), jnp.int32)
    prev = jnp.concatenate([jnp.full((1, N), A, jnp.int32), actions[:-1]])
    return obs, prev, actions


def test_the_replay_from_a_zero_state_is_the_acting_step_by_step(net):
    obs, prev, _ = _episode()
    h, _ = initial_memory(net, N)
    stepped = []
    for t in range(T):
        h, logits, value = gru_step(net, h, obs[t], prev[t])
        stepped.append((logits, value))
    logits, values = replay(net, obs, prev)
    np.testing.assert_allclose(logits, jnp.stack([s[0] for s in stepped]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(values, jnp.stack([s[1] for s in stepped]), rtol=1e-5, atol=1e-6)
    # memory: the same last observation after another history gives other outputs
    other = obs.at[:-1].set(obs[:-1][::-1])
    assert not np.allclose(replay(net, other, prev)[0][-1], logits[-1])


def test_gae_limits():
    r = jnp.asarray([[1.0], [2.0], [3.0]])
    v = jnp.asarray([[0.5], [0.25], [1.0]])
    m = jnp.ones_like(r)
    # lambda 1, gamma 1: returns to go minus the value
    np.testing.assert_allclose(gae(r, v, m, 1.0, 1.0)[:, 0], [6 - 0.5, 5 - 0.25, 3 - 1.0])
    # lambda 0: the one-step TD error
    np.testing.assert_allclose(gae(r, v, m, 0.9, 0.0)[:, 0],
                               [1 + 0.9 * 0.25 - 0.5, 2 + 0.9 * 1.0 - 0.25, 3 - 1.0])
    # an agent done after step 1: nothing flows back from the steps it was not active
    done = jnp.asarray([[1.0], [0.0], [0.0]])
    np.testing.assert_allclose(gae(r * done, v, done, 0.9, 0.95)[:, 0], [1 - 0.5, 0, 0])


def test_inactive_steps_change_neither_the_loss_nor_its_gradient(net):
    obs, prev, actions = _episode()
    rng = np.random.default_rng(2)
    old_logp = jnp.asarray(rng.normal(size=(T, N)) - 1.4, jnp.float32)
    adv = jnp.asarray(rng.normal(size=(T, N)), jnp.float32)
    ret = jnp.asarray(rng.normal(size=(T, N)), jnp.float32)
    m = jnp.ones((T, N)).at[4:, 0].set(0.0)
    cfg = RecurrentConfig(hidden=16)
    batch = (obs, prev, actions, old_logp, adv * m, ret, m)
    tail = lambda x, junk: jnp.concatenate([x, junk])
    junk = (obs[:3] * 7, prev[:3], (actions[:3] + 1) % A, old_logp[:3] + 3, adv[:3], ret[:3] * 9,
            jnp.zeros((3, N)))
    longer = tuple(tail(x, j) for x, j in zip(batch, junk, strict=True))
    (l1, _), g1 = jax.value_and_grad(ppo_loss, has_aux=True)(net, batch, cfg)
    (l2, _), g2 = jax.value_and_grad(ppo_loss, has_aux=True)(net, longer, cfg)
    np.testing.assert_allclose(l1, l2, rtol=1e-5)
    for a, b in zip(jax.tree_util.tree_leaves(g1), jax.tree_util.tree_leaves(g2), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.slow  # 200 episodes on two seeds, twice: about 20 s (make test-slow runs it)
def test_it_learns_an_easy_grid_and_a_seed_gives_the_same_run():
    """6 x 6 grid, goal bottom-right: the average reward of the last 50 of 200 episodes is above
    that of the first 50 by more than 0.5, on both seeds (trained at once with vmap; measured
    +0.99 and +0.81). The defaults but the reward scale: the grid pays about 1 a step, not the
    plume's 5 to 100, so its rewards are taken as they are."""
    env = GridEnv(num_agents=2, size=6, max_steps=20)
    init, run_chunk = make_recurrent(env, env.default_params(), RecurrentConfig(reward_scale=1.0))
    keys = jnp.stack([loop.phase_key(s, "online", RECURRENT) for s in (0, 1)])
    carry, m = loop.drive(init, run_chunk, keys, 200, 50)
    r = np.asarray(m["avg_reward"])
    first, last = r[:, :50].mean(1), r[:, -50:].mean(1)
    assert np.all(last > first + 0.5), (first, last)
    again, _ = loop.drive(init, run_chunk, keys[:1], 200, 50)
    for a, b in zip(jax.tree_util.tree_leaves(again.params),
                    jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[:1],
                                                                     carry.params)), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # the greedy controller carries its state and acts in the environment
    params = jax.tree_util.tree_map(lambda x: x[0], carry.params)
    res = rollout(env, env.default_params(), controller(params), jax.random.PRNGKey(3), 20)
    assert res.returns.shape == (2,)


def test_impossible_settings_are_one_line():
    with pytest.raises(InputError, match="epochs"):
        RecurrentConfig(epochs=0).validate()
    with pytest.raises(InputError, match="gae_lambda"):
        RecurrentConfig(gae_lambda=1.5).validate()
    with pytest.raises(InputError, match="reward_scale"):
        RecurrentConfig(reward_scale=0.0).validate()


def test_the_search_reward_is_the_time_to_the_source():
    from mbmarl.algos.recurrent import FOUND, STEP_COST, search_reward

    s = loop.Step(obs=None, actions=None, rewards=jnp.asarray([5.0, -5.0, 0.0]), next_obs=None,
                  info={"reached": jnp.asarray([True, False, False])},
                  active=jnp.asarray([True, True, False]))
    np.testing.assert_allclose(search_reward(s), [FOUND - STEP_COST, -STEP_COST, 0.0])
    with pytest.raises(InputError, match="reward"):
        RecurrentConfig(reward="gradient").validate()
